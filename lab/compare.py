"""The paper's comparison (section 5.3): the APG against the baselines on the same cases.

Every method runs the same cases (:func:`lab.trial.run_trial`: case ``seed + t`` of a
rate, the ablation's cases), so a cell differs from another only by the planner.  Its
report (:mod:`lab.report`): the collision rates laid out as the paper's Table 2, the
paper's figure beside ours, the success rates, the cells per method and rate, and the
plots of success, delay, collisions and PET per method.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from clients.drivers import DriverParams
from lab import report
from lab.trial import RATES, Conditions, Trial, TrialResult, map_cases, run_trial
from solver.planning import METHODS

__all__ = ["COMPARISON", "NAMES", "PAPER_COLLISION", "compare", "compare_markdown"]

# Table 2 of the paper: collision rate per method and penetration rate
PAPER_COLLISION: dict[str, tuple[float, ...]] = {
    "pidm": (0.05, 0.04, 0.04, 0.02, 0.06, 0.0),
    "idfst": (0.05, 0.06, 0.08, 0.11, 0.01, 0.0),
    "cgame": (0.09, 0.11, 0.18, 0.10, 0.09, 0.0),
    "mcts": (0.09, 0.09, 0.07, 0.04, 0.03, 0.0),
    "tsc": (0.21, 0.15, 0.08, 0.04, 0.04, 0.0),
    "mapf": (0.23, 0.18, 0.19, 0.06, 0.05, 0.0),
    "apg": (0.01, 0.01, 0.0, 0.0, 0.0, 0.0),
}
NAMES = {"apg": "APG", "fcfs": "FCFS", "pidm": "PIDM", "idfst": "iDFST", "cgame": "CGame",
         "mcts": "MCTS", "tsc": "TSC", "mapf": "MAPF"}  # fmt: skip


def _trial_of(row: dict[str, str], human: DriverParams) -> Trial:
    """A cases.csv row's trial, with the human model the comparison ran."""
    return Trial(row["method"], float(row["penetration"]), int(row["case_seed"]), human=human)


def compare(
    trials: int,
    seed: int,
    workers: int = 1,
    rates: Sequence[float] = RATES,
    methods: Sequence[str] = METHODS,
    progress: Callable[[], None] | None = None,
    ticket_reach_m: float = math.inf,
    scheduler: str | None = None,
    conditions: Conditions | None = None,
) -> dict[str, Any]:
    """Run every (method, rate, trial) case; the document ``--json`` prints.
    ``ticket_reach_m``: the human model's all-way-stop reach (``DriverParams``);
    ``scheduler``: run them on dask.distributed (:func:`lab.trial.map_cases`);
    ``conditions``: the humans, the sensing, the CAVs' own layer
    (:class:`lab.trial.Conditions`)."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; the methods are {', '.join(METHODS)}")
    human = DriverParams(ticket_reach_m=ticket_reach_m)
    conditions = conditions or Conditions()
    cases = [conditions.apply(Trial(m, rate, seed + t, human=human))
             for m in methods for rate in rates for t in range(trials)]  # fmt: skip
    results = map_cases(run_trial, cases, workers, progress, scheduler=scheduler)
    reach = None if math.isinf(ticket_reach_m) else ticket_reach_m
    return report.document(COMPARISON, results, [(m,) for m in methods], rates,
                           trials=trials, seed=seed, ticket_reach_m=reach,
                           **conditions.header())  # fmt: skip


def _name(method: str) -> str:
    return NAMES.get(method, method)


def _header(doc: dict[str, Any]) -> str:
    human = ""
    if doc.get("ticket_reach_m") is not None:
        human = (f" Humans take their all-way-stop turn only within {doc['ticket_reach_m']:g} m"
                 " of their stop line (--ticket-reach-m).")  # fmt: skip
    human += report.world(doc)
    return (f"Collision rate, ours (paper's), {doc['trials']} trials per cell, seed "
            f"{doc['seed']}." + report.took(doc) + human)  # fmt: skip


def _collision_row(m: dict[str, Any]) -> list[str]:
    cells = []
    for c in m["rates"]:
        ref = report.paper_at(PAPER_COLLISION.get(m["name"]), c["penetration"])
        cells.append(report.pct(c["collision"]) + ("" if ref is None else f" ({report.pct(ref)})"))
    return [_name(m["name"]), *cells]


def compare_markdown(doc: dict[str, Any]) -> str:
    """Table 2 laid out as the paper's (ours, the paper's in brackets), then per cell."""
    rates = [c["penetration"] for c in doc["methods"][0]["rates"]]
    head = ["method", *(f"{100 * r:g}%" for r in rates)]
    success = ([_name(m["name"]), *(report.pct(c["success"]) for c in m["rates"])]
               for m in doc["methods"])  # fmt: skip
    cells = [([_name(m["name"])], c) for m in doc["methods"] for c in m["rates"]]
    columns = ["penetration", "success", "collision", "delay", "PET < 1 s", "jerk"]
    lines = [
        _header(doc),
        "",
        *report.table(head, 1, (_collision_row(m) for m in doc["methods"])),
        "",
        "Success rate:",
        "",
        *report.table(head, 1, success),
        "",
        "Per cell: success, collision, mean delay [s], PET < 1 s share (95 % intervals in "
        "brackets), CAV RMS jerk.",
        "",
        *report.cells_table(["method"], cells, columns),
    ]
    paired = report.paired_table(COMPARISON, doc, ("apg",))
    if paired:
        lines += ["", "Each method against the APG on the same cases, every rate:", "", *paired]
    return "\n".join(lines) + "\n"


def _pet_plot(
    cases: Sequence[TrialResult], methods: Sequence[str], out: pathlib.Path
) -> pathlib.Path:
    """One PET histogram per method, with its share below 1 s."""
    plt = report.pyplot()
    fig, axes = plt.subplots(1, len(methods), figsize=(2.2 * len(methods), 3.2), sharey=True)
    axes = np.atleast_1d(axes)
    bins = np.arange(-1.0, 8.01, 0.5)
    for ax, m in zip(axes, methods, strict=True):
        pooled = np.array([p for r in cases if r.trial.method == m for p in r.pet_s])
        if pooled.size:
            ax.hist(np.clip(pooled, bins[0], bins[-1]), bins=bins.tolist(), density=True)
            ax.set_title(f"{_name(m)}: {100 * np.mean(pooled < 1.0):.1f}% < 1 s", fontsize=9)
        ax.axvline(1.0, color="k", ls="--", lw=1)
        ax.set_xlabel("PET [s]")
    axes[0].set_ylabel("density")
    fig.tight_layout()
    fig.savefig(out / "pet.png", dpi=110)
    plt.close(fig)
    return out / "pet.png"


METRICS = (("success", "success rate", "success.png"), ("delay_s", "mean delay [s]", "delay.png"),
           ("collision", "collision rate", "collision.png"))  # fmt: skip


def _figures(doc: dict[str, Any], out: pathlib.Path) -> list[pathlib.Path]:
    methods = [m["name"] for m in doc["methods"]]
    pet = [_pet_plot(doc["cases"], methods, out)] if doc.get("cases") else []
    return pet + report.rate_plots(COMPARISON, doc, out, METRICS, legend_cols=2)


COMPARISON = report.Layout(
    name="compare",
    rows_key="methods",
    fields=("name",),
    columns=("method",),
    key=lambda trial: (trial.method,),
    trial_of=_trial_of,
    label=lambda key: _name(key[0]),
    style=lambda key: "o-" if key[0] == "apg" else "s--",
    markdown=compare_markdown,
    figures=_figures,
)
