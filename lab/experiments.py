"""The paper's ablation study (Table 1): the APG with and without its Shapley update and
its preference (back-propagation) update, at the six penetration rates.

Every configuration runs the same cases: case ``t`` of a rate is
``sample_scenario(seed + t, penetration=rate)`` with drivers seeded by ``seed + t``, so
a cell differs from another only by the planner.  The solver stops on its iteration
cap alone (no wall clock), so a case replays exactly.  Cases run in worker processes.

Per cell: success (no collision, every vehicle out of the box within 40 s), collision
rate, mean delay over the cleared cases, the share of high-risk conflict events
(PET < 1 s, pooled), and the CAVs' RMS jerk.
"""

from __future__ import annotations

import csv
import json
import pathlib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np

from clients.drivers import DriverParams
from clients.scenario import sample_scenario
from clients.world import RunResult, drivers_for, run_closed_loop
from solver.apg import APGPlanner
from solver.geometry import IntersectionMap, default_map
from solver.planning import Planner

__all__ = [
    "CONFIGS",
    "PAPER_SUCCESS",
    "RATES",
    "ablation",
    "map_cases",
    "public",
    "run_case",
    "run_cell_case",
    "write_results",
]

T = TypeVar("T")
R = TypeVar("R")

RATES = (0.375, 0.5, 0.625, 0.75, 0.875, 1.0)
CONFIGS = ((False, False), (False, True), (True, False), (True, True))  # (shapley, bp)
# Table 1 of the paper, success rate per configuration and rate
PAPER_SUCCESS: dict[tuple[bool, bool], tuple[float, ...]] = {
    (False, False): (0.79, 0.87, 0.88, 0.90, 0.92, 0.96),
    (False, True): (0.89, 0.90, 0.86, 0.91, 0.95, 0.96),
    (True, False): (0.90, 0.91, 0.90, 0.93, 0.94, 0.97),
    (True, True): (0.93, 0.93, 0.97, 0.97, 0.99, 0.99),
}
PAPER_COLLISION_FULL = (0.01, 0.01, 0.0, 0.0, 0.0, 0.0)
CASE_COLUMNS = ("shapley", "bp", "penetration", "case_seed", "success", "collided", "cleared",
                "mean_delay_s", "min_pet_s", "pet_events", "cav_rms_jerk")  # fmt: skip


@dataclass(frozen=True)
class CaseResult:
    shapley: bool
    bp: bool
    penetration: float
    trial: int
    success: bool
    collided: bool
    cleared: bool
    mean_delay_s: float
    pet_s: tuple[float, ...]
    cav_rms_jerk: float


def run_case(
    rate: float,
    case_seed: int,
    make: Callable[[IntersectionMap], Planner],
    human: DriverParams | None = None,
) -> tuple[RunResult, float]:
    """Case ``case_seed`` at ``rate`` with the planner ``make(imap)`` builds (and the
    human model's numbers ``human``, default ``DriverParams()``): the run and the CAVs'
    RMS jerk (the unit of work of the ablation and of the comparison)."""
    imap = default_map()
    scenario = sample_scenario(imap, case_seed, penetration=rate)
    drivers = drivers_for(scenario, case_seed, human=human)
    res = run_closed_loop(imap, scenario, make(imap), drivers)
    cav = np.array([v.kind == "cav" for v in scenario.vehicles])
    jerk = np.diff(res.a_mps2[:, cav], axis=0) / np.diff(res.times)[:, None]
    return res, float(np.sqrt(np.mean(jerk**2))) if jerk.size else float("nan")


def map_cases(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    workers: int = 1,
    progress: Callable[[], None] | None = None,
    chunksize: int = 2,
) -> list[R]:
    """``[fn(t) for t in tasks]``, in ``workers`` processes when more than one, in
    order; ``progress()`` after each (the experiments' one loop over their cases)."""
    out: list[R] = []
    if workers <= 1:
        for task in tasks:
            out.append(fn(task))
            if progress is not None:
                progress()
        return out
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for res in pool.map(fn, tasks, chunksize=chunksize):
            out.append(res)
            if progress is not None:
                progress()
    return out


def run_cell_case(task: tuple[bool, bool, float, int]) -> CaseResult:
    """One case of one cell (a worker's unit of work)."""
    shapley, bp, rate, case_seed = task
    res, jerk = run_case(
        rate, case_seed, lambda imap: APGPlanner(imap, use_shapley=shapley, use_bp=bp)
    )
    return CaseResult(shapley, bp, rate, case_seed, res.success, res.collided, res.cleared,
                      res.mean_delay_s, tuple(e.pet_s for e in res.pet), jerk)  # fmt: skip


class _Case(Protocol):
    """What a cell's summary reads of a case (the ablation's and the comparison's)."""

    @property
    def penetration(self) -> float: ...
    @property
    def success(self) -> bool: ...
    @property
    def collided(self) -> bool: ...
    @property
    def cleared(self) -> bool: ...
    @property
    def mean_delay_s(self) -> float: ...
    @property
    def pet_s(self) -> tuple[float, ...]: ...
    @property
    def cav_rms_jerk(self) -> float: ...


def _cell(results: Sequence[_Case]) -> dict[str, Any]:
    pets = np.array([p for r in results for p in r.pet_s])
    delays = [r.mean_delay_s for r in results if r.cleared]
    return {
        "penetration": results[0].penetration,
        "trials": len(results),
        "success": float(np.mean([r.success for r in results])),
        "collision": float(np.mean([r.collided for r in results])),
        "delay_s": float(np.mean(delays)) if delays else float("nan"),
        "high_risk_pet": float(np.mean(pets < 1.0)) if pets.size else float("nan"),
        "cav_rms_jerk": float(np.nanmean([r.cav_rms_jerk for r in results])),
    }


def ablation(
    trials: int,
    seed: int,
    workers: int = 1,
    rates: Sequence[float] = RATES,
    configs: Sequence[tuple[bool, bool]] = CONFIGS,
    progress: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Run every (configuration, rate, trial) case; the document ``--json`` prints."""
    tasks = [
        (sh, bp, rate, seed + t) for sh, bp in configs for rate in rates for t in range(trials)
    ]
    out = map_cases(run_cell_case, tasks, workers, progress, chunksize=4)
    doc_configs = []
    for sh, bp in configs:
        cells = [
            _cell([r for r in out if (r.shapley, r.bp, r.penetration) == (sh, bp, rate)])
            for rate in rates
        ]
        doc_configs.append({"shapley": sh, "bp": bp, "rates": cells})
    return {"trials": trials, "seed": seed, "configs": doc_configs, "cases": out}


def public(doc: dict[str, Any]) -> dict[str, Any]:
    """The document without its per-case records (what ``--json`` prints)."""
    return {k: v for k, v in doc.items() if k != "cases"}


def _pct(x: float) -> str:
    return "n/a" if np.isnan(x) else f"{100 * x:.0f}%"


def results_markdown(doc: dict[str, Any]) -> str:
    """Table 1 laid out as the paper's, ours beside the paper's success rates."""
    rates = [c["penetration"] for c in doc["configs"][0]["rates"]]
    head = "| Shapley | BP | " + " | ".join(f"{100 * r:g}%" for r in rates) + " |"
    took = ""
    if "elapsed_s" in doc:
        took = f" Took {doc['elapsed_s'] / 60:.1f} min on {doc['workers']} worker processes."
    lines = [
        f"Success rate, ours (paper's), {doc['trials']} trials per cell, seed {doc['seed']}."
        + took,
        "",
        head,
        "|---|---|" + "---:|" * len(rates),
    ]
    for cfg in doc["configs"]:
        paper = PAPER_SUCCESS.get((cfg["shapley"], cfg["bp"]))
        cells = []
        for c in cfg["rates"]:
            at = [k for k, r in enumerate(RATES) if abs(r - c["penetration"]) < 1e-9]
            ref = f" ({_pct(paper[at[0]])})" if paper is not None and at else ""
            cells.append(_pct(c["success"]) + ref)
        mark = ("yes" if cfg["shapley"] else "no", "yes" if cfg["bp"] else "no")
        lines.append(f"| {mark[0]} | {mark[1]} | " + " | ".join(cells) + " |")
    lines += ["", "Per cell: collision rate, mean delay [s], high-risk PET share, CAV RMS jerk."]
    lines.append("")
    lines.append("| Shapley | BP | penetration | collision | delay | PET < 1 s | jerk |")
    lines.append("|---|---|---:|---:|---:|---:|---:|")
    for cfg in doc["configs"]:
        for c in cfg["rates"]:
            lines.append(
                f"| {cfg['shapley']} | {cfg['bp']} | {100 * c['penetration']:g}% "
                f"| {_pct(c['collision'])} | {c['delay_s']:.2f} | {_pct(c['high_risk_pet'])} "
                f"| {c['cav_rms_jerk']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def write_results(doc: dict[str, Any], out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """``results.md``, ``results.csv``, ``results.json`` and the plots into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.md", out / "results.csv", out / "results.json"]
    written[0].write_text(results_markdown(doc))
    with written[1].open("w", newline="") as fh:
        w = csv.writer(fh)
        keys = ["penetration", "trials", "success", "collision", "delay_s", "high_risk_pet"]
        w.writerow(["shapley", "bp", *keys, "cav_rms_jerk"])
        for cfg in doc["configs"]:
            for c in cfg["rates"]:
                w.writerow([cfg["shapley"], cfg["bp"], *[c[k] for k in keys], c["cav_rms_jerk"]])
    written[2].write_text(json.dumps(public(doc), indent=2))
    cases: list[CaseResult] = doc.get("cases", [])
    if cases:
        written.append(out / "cases.csv")
        with written[-1].open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CASE_COLUMNS)
            for r in cases:
                pets = r.pet_s
                w.writerow(
                    [r.shapley, r.bp, r.penetration, r.trial, r.success, r.collided, r.cleared,
                     r.mean_delay_s, min(pets, default=float("nan")), len(pets), r.cav_rms_jerk]
                )  # fmt: skip
        fig, ax = plt.subplots(figsize=(6, 4))
        bins = np.arange(-1.0, 8.01, 0.25)
        for sh, bp in sorted({(r.shapley, r.bp) for r in cases}):
            pooled = [p for r in cases if (r.shapley, r.bp) == (sh, bp) for p in r.pet_s]
            tag = f"Shapley {'on' if sh else 'off'}, BP {'on' if bp else 'off'}"
            clipped = np.clip(pooled, bins[0], bins[-1])
            ax.hist(clipped, bins=bins.tolist(), histtype="step", density=True, label=tag)
        ax.axvline(1.0, color="k", ls="--", lw=1)
        ax.set(xlabel="PET [s] (clipped to [-1, 8]; < 0: both in the zone at once)",
               ylabel="density", title="Post-encroachment time, all conflict events")  # fmt: skip
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "pet.png", dpi=120)
        plt.close(fig)
        written.append(out / "pet.png")
    for key, label, name in (
        ("success", "success rate", "success.png"),
        ("delay_s", "mean delay [s]", "delay.png"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        for cfg in doc["configs"]:
            rates = [100 * c["penetration"] for c in cfg["rates"]]
            tag = f"Shapley {'on' if cfg['shapley'] else 'off'}, BP {'on' if cfg['bp'] else 'off'}"
            ax.plot(rates, [c[key] for c in cfg["rates"]], "o-", label=tag)
        if key == "success":
            full = PAPER_SUCCESS[(True, True)]
            ax.plot([100 * r for r in RATES], full, "k--", lw=1, label="paper, full APG")
        ax.set(xlabel="CAV penetration [%]", ylabel=label)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        written.append(out / name)
    return written
