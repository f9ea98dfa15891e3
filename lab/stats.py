"""The statistics the tables quote: a proportion's 95 % interval, the exact paired test
of two success rates on the same cases, and a paired mean difference's interval.

Wilson's score interval (not the normal one, which leaves [0, 1] and collapses to a
point at 0 % or 100 %, where our cells sit); McNemar's test done exactly, as a
two-sided binomial test of the discordant pairs (the chi-square form is wrong for the
handful of discordant cases two of our methods have); a t interval of the paired
differences for a mean delay; percentile-bootstrap intervals of a mean and of a share
pooled over cases (resampling whole cases).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

__all__ = [
    "Z95",
    "bootstrap_mean_ci",
    "bootstrap_ratio_ci",
    "mcnemar_exact",
    "paired_mean_ci",
    "paired_outcomes",
    "wilcoxon_p",
    "wilson",
]

Z95 = 1.959963984540054  # the normal's 97.5 % quantile


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson's score interval of ``successes`` / ``n`` (``(nan, nan)`` when n == 0)."""
    if not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # at 0 and at n the bound is exactly 0 (1); the formula leaves a rounding error there
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def mcnemar_exact(only_first: int, only_second: int) -> float:
    """Two-sided exact McNemar p-value: ``only_first`` pairs where the first succeeded
    and the second failed, ``only_second`` the reverse (1.0 with no discordant pair)."""
    if only_first < 0 or only_second < 0:
        raise ValueError("counts of discordant pairs must be >= 0")
    n = only_first + only_second
    if n == 0:
        return 1.0
    return float(stats.binomtest(only_first, n, 0.5).pvalue)


def paired_mean_ci(diffs: Sequence[float]) -> tuple[float, float, float]:
    """Mean of paired differences and its 95 % t interval: ``(mean, low, high)``
    (NaN bounds with fewer than two pairs; the mean itself when all are equal)."""
    d = np.asarray(diffs, dtype=float)
    if d.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(d.mean())
    if d.size < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size))
    return mean, mean - half, mean + half


def wilcoxon_p(diffs: Sequence[float]) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired differences (zeros dropped, as
    Wilcoxon's own test does; 1.0 when none is left, NaN with none at all)."""
    d = np.asarray(diffs, dtype=float)
    if d.size == 0:
        return math.nan
    if not np.any(d != 0.0):
        return 1.0
    return float(stats.wilcoxon(d, zero_method="wilcox").pvalue)


def bootstrap_mean_ci(
    values: Sequence[float], resamples: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of ``values`` and its 95 % percentile-bootstrap interval
    (``scipy.stats.bootstrap``, seeded): ``(mean, low, high)``; NaN bounds with fewer
    than two values, the mean itself when all are equal."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if x.size < 2:
        return mean, math.nan, math.nan
    if np.all(x == x[0]):
        return mean, mean, mean
    res = stats.bootstrap((x,), np.mean, n_resamples=resamples, method="percentile",
                          random_state=np.random.default_rng(seed))  # fmt: skip
    return mean, float(res.confidence_interval.low), float(res.confidence_interval.high)


def bootstrap_ratio_ci(
    numerators: Sequence[float], denominators: Sequence[float], resamples: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """A pooled share ``sum(num) / sum(den)`` over clusters (cases, each with its own
    count of events) and its 95 % percentile-bootstrap interval, resampling whole
    clusters: events of one case are not independent.  NaN without any event."""
    num = np.asarray(numerators, dtype=float)
    den = np.asarray(denominators, dtype=float)
    if num.shape != den.shape:
        raise ValueError("one numerator per denominator")
    if den.sum() <= 0:
        return math.nan, math.nan, math.nan
    share = float(num.sum() / den.sum())
    if num.size < 2 or np.all(num * den.sum() == den * num.sum()):
        return share, share, share

    def ratio(n: np.ndarray, d: np.ndarray, axis: int = -1) -> np.ndarray:
        total = d.sum(axis=axis)
        return np.where(total > 0, n.sum(axis=axis) / np.maximum(total, 1e-300), np.nan)

    rng = np.random.default_rng(seed)
    res = stats.bootstrap((num, den), ratio, paired=True, vectorized=True,
                          n_resamples=resamples, method="percentile", random_state=rng)  # fmt: skip
    return share, float(res.confidence_interval.low), float(res.confidence_interval.high)


def paired_outcomes(
    first_ok: Sequence[bool],
    second_ok: Sequence[bool],
    first_delay_s: Sequence[float],
    second_delay_s: Sequence[float],
) -> dict[str, Any]:
    """Two configurations on the same cases (one entry per case, in one order): the
    discordant successes and their exact McNemar p, and the paired change of delay
    (second - first) over the cases both succeeded in, with its 95 % t interval and
    the Wilcoxon signed-rank p."""
    pairs = list(zip(first_ok, second_ok, first_delay_s, second_delay_s, strict=True))
    only_first = sum(a and not b for a, b, _, _ in pairs)
    only_second = sum(b and not a for a, b, _, _ in pairs)
    diffs = [db - da for a, b, da, db in pairs if a and b]
    return {
        "only_first": only_first,
        "only_second": only_second,
        "mcnemar_p": mcnemar_exact(only_first, only_second),
        "delay_pairs": len(diffs),
        "delay_change_s": list(paired_mean_ci(diffs)),
        "delay_wilcoxon_p": wilcoxon_p(diffs),
    }
