"""The paper's comparison (section 5.3): the APG against the baselines on the same cases.

Every method runs the same cases: case ``t`` of a rate is ``sample_scenario(seed + t,
penetration=rate)`` with drivers seeded by ``seed + t`` — the ablation's cases — so a
cell differs from another only by the planner.  Per cell as in the ablation: success,
collision rate, mean delay over the cleared cases, the high-risk PET share, CAV jerk.
``results.md`` lays the collision rates out as the paper's Table 2, the paper's figure
beside ours.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from clients.drivers import DriverParams
from lab.experiments import RATES, _cell, _pct, map_cases, public, run_case
from solver.planning import METHODS, make_planner

__all__ = ["PAPER_COLLISION", "compare", "compare_markdown", "run_method_case", "write_compare"]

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
CASE_COLUMNS = ("method", "penetration", "case_seed", "success", "collided", "cleared",
                "mean_delay_s", "min_pet_s", "pet_events", "cav_rms_jerk")  # fmt: skip


@dataclass(frozen=True)
class MethodCase:
    method: str
    penetration: float
    trial: int
    success: bool
    collided: bool
    cleared: bool
    mean_delay_s: float
    pet_s: tuple[float, ...]
    cav_rms_jerk: float


def run_method_case(task: tuple[str, float, int] | tuple[str, float, int, float]) -> MethodCase:
    """One case of one method (a worker's unit of work); a fourth element is the human
    model's ``ticket_reach_m`` (default: anywhere)."""
    method, rate, case_seed = task[:3]
    human = DriverParams(ticket_reach_m=task[3]) if len(task) > 3 else None
    res, jerk = run_case(rate, case_seed, lambda imap: make_planner(method, imap), human)
    return MethodCase(method, rate, case_seed, res.success, res.collided, res.cleared,
                      res.mean_delay_s, tuple(e.pet_s for e in res.pet), jerk)  # fmt: skip


def compare(
    trials: int,
    seed: int,
    workers: int = 1,
    rates: Sequence[float] = RATES,
    methods: Sequence[str] = METHODS,
    progress: Callable[[], None] | None = None,
    ticket_reach_m: float = math.inf,
) -> dict[str, Any]:
    """Run every (method, rate, trial) case; the document ``--json`` prints.
    ``ticket_reach_m``: the human model's all-way-stop reach (``DriverParams``)."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; the methods are {', '.join(METHODS)}")
    tasks: list[tuple[str, float, int] | tuple[str, float, int, float]] = [
        (m, rate, seed + t) if math.isinf(ticket_reach_m) else (m, rate, seed + t, ticket_reach_m)
        for m in methods
        for rate in rates
        for t in range(trials)
    ]
    out = map_cases(run_method_case, tasks, workers, progress)
    doc_methods = []
    for m in methods:
        cells = [
            _cell([r for r in out if (r.method, r.penetration) == (m, rate)]) for rate in rates
        ]
        doc_methods.append({"name": m, "rates": cells})
    reach = None if math.isinf(ticket_reach_m) else ticket_reach_m
    return {"trials": trials, "seed": seed, "ticket_reach_m": reach, "methods": doc_methods,
            "cases": out}  # fmt: skip


def _paper(method: str, rate: float) -> float | None:
    ref = PAPER_COLLISION.get(method)
    at = [k for k, r in enumerate(RATES) if abs(r - rate) < 1e-9]
    return ref[at[0]] if ref is not None and at else None


def compare_markdown(doc: dict[str, Any]) -> str:
    """Table 2 laid out as the paper's (ours, the paper's in brackets), then per cell."""
    rates = [c["penetration"] for c in doc["methods"][0]["rates"]]
    took = ""
    if "elapsed_s" in doc:
        took = f" Took {doc['elapsed_s'] / 60:.1f} min on {doc['workers']} worker processes."
    human = ""
    if doc.get("ticket_reach_m") is not None:
        human = (f" Humans take their all-way-stop turn only within {doc['ticket_reach_m']:g} m"
                 " of their stop line (--ticket-reach-m).")  # fmt: skip
    lines = [
        f"Collision rate, ours (paper's), {doc['trials']} trials per cell, seed {doc['seed']}."
        + took
        + human,
        "",
        "| method | " + " | ".join(f"{100 * r:g}%" for r in rates) + " |",
        "|---|" + "---:|" * len(rates),
    ]
    for m in doc["methods"]:
        cells = []
        for c in m["rates"]:
            ref = _paper(m["name"], c["penetration"])
            cells.append(_pct(c["collision"]) + (f" ({_pct(ref)})" if ref is not None else ""))
        lines.append(f"| {NAMES.get(m['name'], m['name'])} | " + " | ".join(cells) + " |")
    lines += ["", "Success rate:", "", lines[2], lines[3]]
    for m in doc["methods"]:
        cells = [_pct(c["success"]) for c in m["rates"]]
        lines.append(f"| {NAMES.get(m['name'], m['name'])} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Per cell: success, collision, mean delay [s], PET < 1 s share, CAV RMS jerk.",
        "",
    ]
    lines.append("| method | penetration | success | collision | delay | PET < 1 s | jerk |")
    lines.append("|---|---:|---:|---:|---:|---:|---:|")
    for m in doc["methods"]:
        for c in m["rates"]:
            lines.append(
                f"| {NAMES.get(m['name'], m['name'])} | {100 * c['penetration']:g}% "
                f"| {_pct(c['success'])} | {_pct(c['collision'])} | {c['delay_s']:.2f} "
                f"| {_pct(c['high_risk_pet'])} | {c['cav_rms_jerk']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def write_compare(doc: dict[str, Any], out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """``results.md``, ``results.csv``, ``results.json``, ``cases.csv`` and the plots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.md", out / "results.csv", out / "results.json"]
    written[0].write_text(compare_markdown(doc))
    keys = ["penetration", "trials", "success", "collision", "delay_s", "high_risk_pet",
            "cav_rms_jerk"]  # fmt: skip
    with written[1].open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", *keys])
        for m in doc["methods"]:
            for c in m["rates"]:
                w.writerow([m["name"], *[c[k] for k in keys]])
    written[2].write_text(json.dumps(public(doc), indent=2))
    cases: list[MethodCase] = doc.get("cases", [])
    if cases:
        written.append(out / "cases.csv")
        with written[-1].open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CASE_COLUMNS)
            for r in cases:
                w.writerow([r.method, r.penetration, r.trial, r.success, r.collided, r.cleared,
                            r.mean_delay_s, min(r.pet_s, default=float("nan")), len(r.pet_s),
                            r.cav_rms_jerk])  # fmt: skip
        methods = [m["name"] for m in doc["methods"]]
        fig, axes = plt.subplots(1, len(methods), figsize=(2.2 * len(methods), 3.2), sharey=True)
        axes = np.atleast_1d(axes)
        bins = np.arange(-1.0, 8.01, 0.5)
        for ax, m in zip(axes, methods, strict=True):
            pooled = np.array([p for r in cases if r.method == m for p in r.pet_s])
            if pooled.size:
                ax.hist(np.clip(pooled, bins[0], bins[-1]), bins=bins.tolist(), density=True)
                ax.set_title(f"{NAMES.get(m, m)}: {100 * np.mean(pooled < 1.0):.1f}% < 1 s",
                             fontsize=9)  # fmt: skip
            ax.axvline(1.0, color="k", ls="--", lw=1)
            ax.set_xlabel("PET [s]")
        axes[0].set_ylabel("density")
        fig.tight_layout()
        fig.savefig(out / "pet.png", dpi=110)
        plt.close(fig)
        written.append(out / "pet.png")
    for key, label, name in (
        ("success", "success rate", "success.png"),
        ("delay_s", "mean delay [s]", "delay.png"),
        ("collision", "collision rate", "collision.png"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        for m in doc["methods"]:
            rates = [100 * c["penetration"] for c in m["rates"]]
            style = "o-" if m["name"] == "apg" else "s--"
            ax.plot(rates, [c[key] for c in m["rates"]], style, label=NAMES.get(m["name"]))
        ax.set(xlabel="CAV penetration [%]", ylabel=label)
        ax.legend(fontsize=8, ncol=2)
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        written.append(out / name)
    return written
