"""The stress study (``apg experiment stress``): the ablation of Table 1 in worlds that
can make the method fail — harder humans, field sensing under the deadline, CAVs with
the RSU's advice alone, denser traffic and flows — so that its configurations can
differ.

Each named cell (:data:`CELLS`) is a :class:`lab.trial.Conditions`; every cell runs the
four configurations of the ablation on the same cases (case ``seed + t`` of a rate), and
its report is an ablation's (``results/stress/<cell>/``: results.md, results.csv,
results.json, cases.csv, plots; ``apg experiment verify`` replays its rows).  The
study's own ``results.md`` sets the cells side by side: each configuration's failure
rate with its Wilson interval, and each ablated configuration against the full APG on
the same cases (exact McNemar; paired delay change and Wilcoxon), with a plot of the
failure rates.  All cells' cases go to one executor (:func:`lab.trial.map_cases`), so a
cluster runs the whole study as one sweep.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from lab import report
from lab.ablation import ABLATION, CONFIGS, apg_trial
from lab.stats import paired_outcomes, wilson
from lab.trial import Conditions, TrialResult, map_cases, run_trial

__all__ = ["CELLS", "DEFAULT_CELLS", "STRESS_RATES", "stress", "stress_markdown", "write_stress"]

# name -> conditions: what each cell changes against the committed tables' world
CELLS: dict[str, Conditions] = {
    "base": Conditions(),
    "paper": Conditions("paper"),
    "paper-field": Conditions("paper", "field"),
    "paper-field-rsu-only": Conditions("paper", "field", "rsu-only"),
    "paper-field-rsu-only-rss": Conditions("paper", "field", "rsu-only", follow="rss"),
    "violators-field": Conditions("violators", "field"),
    "heterogeneous-field": Conditions("heterogeneous", "field"),
    "aggressive-100-field": Conditions("aggressive-100", "field"),
    "switching-field": Conditions("switching", "field"),
    "dense-16-field": Conditions("lawful", "field", demand="16"),
    "dense-24-field": Conditions("lawful", "field", demand="24"),
    "flow-600-field": Conditions("lawful", "field", demand="600vph"),
}
DEFAULT_CELLS = ("paper", "paper-field", "paper-field-rsu-only", "violators-field",
                 "heterogeneous-field", "dense-16-field", "dense-24-field")  # fmt: skip
STRESS_RATES = (0.375, 0.625, 0.875)  # low, middle and high CAV shares of the paper's six
FULL = (True, True)  # the full APG: Shapley and BP on


def stress(
    cells: Sequence[str],
    trials: int,
    seed: int,
    workers: int = 1,
    rates: Sequence[float] = STRESS_RATES,
    progress: Callable[[], None] | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """Every (cell, configuration, rate, trial) case; the study's document, one
    ablation document per cell under ``"cells"``."""
    unknown = [c for c in cells if c not in CELLS]
    if unknown:
        raise ValueError(f"unknown stress cells {', '.join(unknown)}; known: {', '.join(CELLS)}")
    cases = [apg_trial(sh, bp, rate, seed + t, CELLS[name])
             for name in cells for sh, bp in CONFIGS for rate in rates
             for t in range(trials)]  # fmt: skip
    results = map_cases(run_trial, cases, workers, progress, scheduler=scheduler)
    per = len(CONFIGS) * len(rates) * trials
    docs = {}
    for k, name in enumerate(cells):
        mine = results[k * per : (k + 1) * per]
        docs[name] = report.document(ABLATION, mine, CONFIGS, rates, trials=trials, seed=seed,
                                     cell=name, **CELLS[name].header())  # fmt: skip
    return {"trials": trials, "seed": seed, "rates": list(rates), "cells": docs}


Group = dict[tuple[float, tuple[Any, ...]], list[TrialResult]]


def _groups(cases: Sequence[TrialResult]) -> Group:
    """A cell's cases by (rate, configuration), each group in case order, so that two
    groups of a rate pair case by case."""
    out: Group = {}
    for r in sorted(cases, key=lambda r: r.trial.case_seed):
        out.setdefault((r.penetration, ABLATION.key(r.trial)), []).append(r)
    return out


def _failure_pct(results: Sequence[TrialResult]) -> tuple[float, float, float]:
    """The failure rate [%] of ``results`` and its Wilson 95 % bounds."""
    k, n = sum(not r.success for r in results), len(results)
    low, high = wilson(k, n)
    return 100 * k / n, 100 * low, 100 * high


def _failures(results: Sequence[TrialResult]) -> str:
    return "{:.1f} [{:.1f}, {:.1f}]".format(*_failure_pct(results))


def _summary_rows(name: str, doc: dict[str, Any]) -> list[list[str]]:
    """One row per rate of a cell: each configuration's failure rate (%), the exact
    McNemar p of each ablated configuration against the full APG, throughput."""
    rows = []
    groups = _groups(doc["cases"])
    for rate in sorted({rate for rate, _ in groups}):
        at = {cfg: groups.get((rate, cfg), []) for cfg in CONFIGS}
        ps = []
        for cfg in CONFIGS:
            if cfg == FULL:
                continue
            a, b = at[FULL], at[cfg]
            test = paired_outcomes(
                [x.success for x in a],
                [x.success for x in b],
                [x.mean_delay_s for x in a],
                [x.mean_delay_s for x in b],
            )
            ps.append(f"{test['mcnemar_p']:.2g}")
        flow = np.nanmean([r.throughput_vph for r in at[FULL]])
        rows.append([name, f"{100 * rate:g}%", *(_failures(at[cfg]) for cfg in CONFIGS),
                     " / ".join(ps), f"{flow:.0f}"])  # fmt: skip
    return rows


def stress_markdown(doc: dict[str, Any]) -> str:
    """The study's results.md: the cells side by side, then each cell's paired table."""
    head = ["cell", "CAVs", *(f"fail % {ABLATION.label(c)}" for c in CONFIGS),
            "McNemar p vs full (3 ablated)", "throughput veh/h (full)"]  # fmt: skip
    rows = [row for name, d in doc["cells"].items() for row in _summary_rows(name, d)]
    lines = [
        f"Stress study: the ablation in {len(doc['cells'])} worlds, {doc['trials']} cases per "
        f"cell and rate, seed {doc['seed']}." + report.took(doc),
        "",
        "Failure rate (collision or not cleared in time) in %, Wilson 95 % interval in "
        "brackets; the exact McNemar p of each ablated configuration (in the order of the "
        "columns) against the full APG on the same cases.",
        "",
        *report.table(head, 2, rows),
    ]
    for name, d in doc["cells"].items():
        said = (report.world(d) or " The committed tables' world.").strip()
        lines += ["", f"## {name}", "", said, "", *report.paired_table(ABLATION, d, FULL)]
    return "\n".join(lines) + "\n"


def _failure_plot(doc: dict[str, Any], out: pathlib.Path) -> pathlib.Path:
    plt = report.pyplot()
    names = list(doc["cells"])
    rates = doc["rates"]
    fig, axes = plt.subplots(1, len(rates), figsize=(4 * len(rates), 0.5 * len(names) + 2),
                             sharey=True, squeeze=False)  # fmt: skip
    y = np.arange(len(names))
    groups = {name: _groups(doc["cells"][name]["cases"]) for name in names}
    for ax, rate in zip(axes[0], rates, strict=True):
        for j, cfg in enumerate(CONFIGS):
            got = [_failure_pct(groups[name][(rate, cfg)]) for name in names]
            mid = np.array([g[0] for g in got])
            err = np.array([[g[0] - g[1] for g in got], [g[2] - g[0] for g in got]])
            ax.errorbar(mid, y + (j - 1.5) * 0.18, xerr=err, fmt="o", ms=4, capsize=2,
                        label=ABLATION.label(cfg))  # fmt: skip
        ax.axvline(5.0, color="0.6", ls=":", lw=1)
        ax.set(title=f"{100 * rate:g} % CAVs", xlabel="failure rate [%] (95 % CI)")
    axes[0][0].set_yticks(y, names)
    axes[0][0].invert_yaxis()
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = out / "failures.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_stress(doc: dict[str, Any], out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """Each cell's ablation report into ``out_dir/<cell>/``; the study's results.md and
    failures.png into ``out_dir``."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, d in doc["cells"].items():
        for key in ("elapsed_s", "workers", "numerics", "source"):
            if key in doc:
                d.setdefault(key, doc[key])
        written += report.write_report(ABLATION, d, out / name)
    (out / "results.md").write_text(stress_markdown(doc))
    return [*written, out / "results.md", _failure_plot(doc, out)]
