"""The tables' statistics: Wilson's interval, the exact McNemar test, the paired mean,
the bootstrap intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats as sps

from lab.stats import (
    bootstrap_mean_ci,
    bootstrap_ratio_ci,
    mcnemar_exact,
    paired_mean_ci,
    wilcoxon_p,
    wilson,
)


@given(st.integers(1, 2000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_holds_the_rate_inside_zero_one(kn: tuple[int, int]) -> None:
    k, n = kn
    low, high = wilson(k, n)
    assert 0.0 <= low <= k / n <= high <= 1.0
    assert high - low > 0.0  # never a point, not even at 0 % or 100 %


@given(st.integers(1, 500), st.integers(2, 10))
def test_wilson_narrows_with_more_cases_at_one_rate(n: int, m: int) -> None:
    k = n // 2
    assert np.diff(wilson(k * m, n * m))[0] < np.diff(wilson(k, n))[0]


def test_wilson_matches_the_published_example() -> None:
    # Newcombe (1998), Statistics in Medicine 17, table I: 81/263 -> 0.2553 to 0.3662
    low, high = wilson(81, 263)
    assert (round(low, 4), round(high, 4)) == (0.2553, 0.3662)
    assert math.isnan(wilson(0, 0)[0])
    with pytest.raises(ValueError):
        wilson(3, 2)


@given(st.integers(0, 60), st.integers(0, 60))
def test_mcnemar_is_symmetric_and_a_probability(b: int, c: int) -> None:
    p = mcnemar_exact(b, c)
    assert p == mcnemar_exact(c, b)
    assert 0.0 < p <= 1.0
    if b == c:
        assert p == 1.0


def test_mcnemar_is_the_binomial_of_the_discordant_pairs() -> None:
    # 1 against 2 discordant cases: nowhere near significant (docs/results.md's ablation)
    assert mcnemar_exact(1, 2) == 1.0
    # 0 against 6: 2 * 0.5**6
    assert mcnemar_exact(0, 6) == pytest.approx(2 * 0.5**6)
    assert mcnemar_exact(0, 6) < 0.05 < mcnemar_exact(0, 5)


@given(st.lists(st.floats(-50, 50), min_size=2, max_size=60))
def test_the_paired_interval_holds_its_mean_and_agrees_with_scipy(d: list[float]) -> None:
    mean, low, high = paired_mean_ci(d)
    assert low <= mean + 1e-9 and mean - 1e-9 <= high
    if np.std(d) > 1e-6:
        want = sps.t.interval(0.95, len(d) - 1, loc=np.mean(d), scale=sps.sem(d))
        assert (low, high) == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_a_single_pair_has_no_interval() -> None:
    mean, low, high = paired_mean_ci([0.5])
    assert mean == 0.5 and math.isnan(low) and math.isnan(high)
    assert all(math.isnan(x) for x in paired_mean_ci([]))


def test_wilcoxon_drops_ties_and_agrees_with_scipy() -> None:
    d = [0.0, 0.4, 0.9, -0.1, 1.3, 0.7, 0.2, 0.0, 0.5]
    want = sps.wilcoxon([x for x in d if x != 0.0]).pvalue
    assert wilcoxon_p(d) == pytest.approx(want)
    assert wilcoxon_p([0.0, 0.0]) == 1.0 and math.isnan(wilcoxon_p([]))


@given(st.lists(st.floats(-50, 50), min_size=2, max_size=40))
def test_a_bootstrap_interval_holds_the_mean_and_replays(values: list[float]) -> None:
    mean, low, high = bootstrap_mean_ci(values)
    assert math.isclose(mean, float(np.mean(values)), abs_tol=1e-12)
    assert low <= mean + 1e-9 and mean - 1e-9 <= high
    assert min(values) - 1e-9 <= low and high <= max(values) + 1e-9
    assert bootstrap_mean_ci(values) == (mean, low, high)  # seeded


def test_a_bootstrap_interval_narrows_with_more_data_and_degenerates_honestly() -> None:
    rng = np.random.default_rng(1)
    few, many = rng.normal(10, 2, 20), rng.normal(10, 2, 500)
    assert np.diff(bootstrap_mean_ci(many)[1:])[0] < np.diff(bootstrap_mean_ci(few)[1:])[0]
    # 500 draws of sd 2: the interval is about +-1.96 * 2 / sqrt(500) = +-0.18
    _, low, high = bootstrap_mean_ci(many)
    assert 0.25 < high - low < 0.45
    assert bootstrap_mean_ci([3.0, 3.0, 3.0]) == (3.0, 3.0, 3.0)
    assert bootstrap_mean_ci([3.0])[0] == 3.0 and math.isnan(bootstrap_mean_ci([3.0])[1])
    assert all(math.isnan(x) for x in bootstrap_mean_ci([]))


def test_a_pooled_share_resamples_whole_cases() -> None:
    """Ten cases of 10 events: one case has all ten below 1 s, the rest none.  The
    pooled share is 10 %; resampling cases (not events) leaves it anywhere from 0 to
    about 30 % — far wider than 100 independent events would allow."""
    low = [10.0] + [0.0] * 9
    events = [10.0] * 10
    share, lo, hi = bootstrap_ratio_ci(low, events)
    assert share == 0.1 and lo == 0.0 and hi >= 0.2
    independent = wilson(10, 100)
    assert hi - lo > independent[1] - independent[0]
    assert bootstrap_ratio_ci([1.0, 2.0], [2.0, 4.0]) == (0.5, 0.5, 0.5)  # every case alike
    assert all(math.isnan(x) for x in bootstrap_ratio_ci([0.0], [0.0]))
    with pytest.raises(ValueError):
        bootstrap_ratio_ci([1.0], [1.0, 2.0])
