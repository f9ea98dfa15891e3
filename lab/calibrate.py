"""The human populations on their own (``apg experiment calibrate``): all-human traffic,
no RSU, before any planner runs on them.

Each population (:mod:`clients.humans`) drives the same seeded cases at 0 % CAVs (case
``seed + t``, the tables' eight vehicles and distributions, :func:`lab.trial.run_trial`
with no planner).  Per population: the collision rate and the stall rate (a case not
cleared in 40 s with no collision) with Wilson 95 % intervals, the share of cases with
a conflict event below 1 s PET (Wilson), the share of all events below 1 s (pooled,
with a bootstrap interval over whole cases), and the mean delay of the cleared cases
(bootstrap).  Each row says what its figures are set against
(:attr:`clients.humans.Population.set_against`).  Writes results.md, results.csv,
results.json, cases.csv (``apg experiment verify`` replays it) and calibration.png.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from clients.drivers import DriverParams
from clients.humans import POPULATIONS, REAL_WORLD, population
from lab import report
from lab.stats import wilson
from lab.trial import NO_RSU, Trial, TrialResult, map_cases, run_trial

__all__ = ["ALL", "CALIBRATION", "calibrate", "calibration_markdown", "summary"]

PENETRATION = 0.0  # all human
ALL = tuple(POPULATIONS)  # every named population


def _trial_of(row: dict[str, str], human: DriverParams) -> Trial:
    return Trial(NO_RSU, float(row["penetration"]), int(row["case_seed"]), human=human,
                 humans=row["humans"])  # fmt: skip


def summary(results: Sequence[TrialResult]) -> dict[str, Any]:
    """One population's figures with their 95 % intervals: its table cell
    (:func:`lab.report.cell`) and what only the calibration reads, the stall rate and
    the share of cases with a PET below 1 s."""
    c = report.cell(results)
    n = len(results)
    stalled = sum(not r.cleared and not r.collided for r in results)
    risky = sum(any(p < 1.0 for p in r.pet_s) for r in results)
    return {
        "cases": n,
        "collision": c["collision"], "collision_ci": c["collision_ci"],
        "stall": stalled / n, "stall_ci": wilson(stalled, n),
        "cases_pet_below_1s": risky / n, "cases_pet_below_1s_ci": wilson(risky, n),
        "pet_events": sum(len(r.pet_s) for r in results),
        "high_risk_pet": c["high_risk_pet"], "high_risk_pet_ci": c["high_risk_pet_ci"],
        "delay_s": c["delay_s"], "delay_ci_s": c["delay_ci_s"],
    }  # fmt: skip


def calibrate(
    names: Sequence[str],
    trials: int,
    seed: int,
    workers: int = 1,
    progress: Callable[[], None] | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """Run every population on ``trials`` all-human cases; the document ``--json``
    prints (``"populations"``: per population its spec and its figures)."""
    pops = [population(n) for n in names]
    cases = [Trial(NO_RSU, PENETRATION, seed + t, humans=n) for n in names for t in range(trials)]
    results = map_cases(run_trial, cases, workers, progress, scheduler=scheduler)
    doc = report.document(CALIBRATION, results, [(n,) for n in names], (PENETRATION,),
                          trials=trials, seed=seed, vehicles=8)  # fmt: skip
    for row, name, pop in zip(doc["populations"], names, pops, strict=True):
        row["population"] = pop.describe()
        row["figures"] = summary([r for r in results if r.trial.humans == name])
    return doc


def _ci(value: float, ci: Sequence[float], fmt: Callable[[float], str]) -> str:
    if np.isnan(value):
        return "n/a"
    return f"{fmt(value)} [{fmt(ci[0])}, {fmt(ci[1])}]"


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def calibration_markdown(doc: dict[str, Any]) -> str:
    """The table, then what each population is and what its figures are set against."""
    head = ["population", "rule", "collision", "stalled", "cases with PET < 1 s",
            "events PET < 1 s", "mean delay [s]"]  # fmt: skip
    rows = []
    for row in doc["populations"]:
        f, pop = row["figures"], row["population"]
        rows.append([row["humans"], pop["rule"] + (f", {pop['violators']:.0%} violators"
                                                   if pop["violators"] else ""),
                     _ci(f["collision"], f["collision_ci"], _pct),
                     _ci(f["stall"], f["stall_ci"], _pct),
                     _ci(f["cases_pet_below_1s"], f["cases_pet_below_1s_ci"], _pct),
                     _ci(f["high_risk_pet"], f["high_risk_pet_ci"], _pct),
                     _ci(f["delay_s"], f["delay_ci_s"], lambda x: f"{x:.2f}")])  # fmt: skip
    lines = [
        f"All-human traffic, no RSU: {doc['trials']} cases per population of "
        f"{doc['vehicles']} vehicles, seed {doc['seed']}, 95 % intervals in brackets "
        "(Wilson for rates, bootstrap over cases for the pooled PET share and the mean "
        "delay of the cleared cases)." + report.took(doc),
        "",
        *report.table(head, 2, rows),
        "",
        f"Set against: {REAL_WORLD}",
        "",
    ]
    for row in doc["populations"]:
        pop = row["population"]
        lines += [f"- **{row['humans']}**: {pop['summary']}. {pop['set_against']}"]
    return "\n".join(lines) + "\n"


def _figures(doc: dict[str, Any], out: pathlib.Path) -> list[pathlib.Path]:
    plt = report.pyplot()
    names = [row["humans"] for row in doc["populations"]]
    panels = (("collision", "collision_ci", "collision rate"), ("stall", "stall_ci", "stall rate"),
              ("high_risk_pet", "high_risk_pet_ci", "events with PET < 1 s"),
              ("delay_s", "delay_ci_s", "mean delay [s]"))  # fmt: skip
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.6))
    x = np.arange(len(names))
    for ax, (key, ci, label) in zip(axes, panels, strict=True):
        vals = np.array([row["figures"][key] for row in doc["populations"]], dtype=float)
        bounds = np.array([row["figures"][ci] for row in doc["populations"]], dtype=float)
        err = np.abs(np.stack([vals - bounds[:, 0], bounds[:, 1] - vals]))
        ax.bar(x, np.nan_to_num(vals), yerr=np.nan_to_num(err), capsize=3, color="0.6")
        ax.set_xticks(x, names, rotation=45, ha="right", fontsize=8)
        ax.set_title(label, fontsize=9)
    fig.suptitle(f"All-human traffic, no RSU ({doc['trials']} cases each, 95 % intervals)",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(out / "calibration.png", dpi=110)
    plt.close(fig)
    return [out / "calibration.png"]


CALIBRATION = report.Layout(
    name="calibrate",
    rows_key="populations",
    fields=("humans",),
    columns=("humans",),
    key=lambda trial: (trial.humans,),
    trial_of=_trial_of,
    label=lambda key: str(key[0]),
    style=lambda key: "o-",
    markdown=calibration_markdown,
    figures=_figures,
)
