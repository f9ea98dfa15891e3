"""``apg bench solver``: the paper's solver against scipy's SLSQP on the same problems.

Trials are consecutive ticks of receding-horizon runs of seeded scenarios (every vehicle
advanced by its planned first step, ideal obedience).  Per tick, both solvers get the
same problem and the same warm start (the previous plan shifted by one tick); ours adds
its free-flow start and races the two, as a tick does.  ``ours`` times the planner's
whole solve (all its starts); ``slsqp`` one solve from the warm start.  The window of
ticks starts at the first tick with an interacting pair, so trivial ticks do not flatter
either side.

The document also carries a closed-loop check: 30 seeded all-CAV cases of 8 vehicles,
ideal obedience, every vehicle out of the junction box within 40 s and no zone
co-occupancy.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.closed_loop import run_ideal
from clients.scenario import sample_scenario
from solver.apg import APGPlanner, PlannerConfig
from solver.geometry import IntersectionMap, default_map
from solver.optimize import minimize, solve_multistart
from solver.planning import Plan
from solver.problem import Problem

__all__ = ["bench_solver", "collect_ticks", "main_table", "plot_doc", "upstream_for"]


def upstream_for(n_vehicles: int) -> tuple[float, float]:
    """Spawn range upstream of the stop line [m]: the paper's 30-50 m up to 8 vehicles;
    denser cases use 20-70 m of the approach, so 32 vehicles fit with valid gaps and
    every vehicle can still stop before its first zone (12.5 m at 10 m/s, 4 m/s^2)."""
    return (30.0, 50.0) if n_vehicles <= 8 else (20.0, 70.0)


@dataclass(frozen=True)
class Tick:
    problem: Problem
    starts: dict[str, np.ndarray]
    start_options: dict[str, dict[str, Any]]


def collect_ticks(
    imap: IntersectionMap, n_vehicles: int, trials: int, seed: int, config: PlannerConfig
) -> list[Tick]:
    """``trials`` consecutive interacting ticks from closed-loop runs of seeded scenarios."""
    ticks: list[Tick] = []
    scen_seed = seed
    while len(ticks) < trials:
        planner = APGPlanner(imap, config)
        window: list[Tick] = []

        def grab(plan: Plan, planner: APGPlanner = planner, window: list[Tick] = window) -> None:
            pr = planner.last_problem
            if pr is None or (not window and pr.n_zone_rows == 0):
                return
            if len(window) < trials - len(ticks):
                window.append(Tick(pr, dict(planner.last_starts), dict(planner.last_start_options)))

        scenario = sample_scenario(imap, scen_seed, n_vehicles, upstream_m=upstream_for(n_vehicles))
        need = trials - len(ticks)

        def enough(window: list[Tick] = window, need: int = need) -> bool:
            return len(window) >= need

        run_ideal(imap, scenario, planner, on_plan=grab, time_limit_s=20.0, stop=enough)
        ticks.extend(window)
        scen_seed += 1000
    return ticks[:trials]


def _stats(ms: list[float], objective: list[float], viol: list[float]) -> dict[str, float]:
    return {
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "objective": float(np.median(objective)),
        "max_violation": float(np.max(viol)),
    }


def bench_case(
    imap: IntersectionMap, n_vehicles: int, trials: int, seed: int, config: PlannerConfig
) -> dict[str, Any]:
    ticks = collect_ticks(imap, n_vehicles, trials, seed, config)
    ours_ms, ours_obj, ours_viol = [], [], []
    sl_ms, sl_obj, sl_viol, gaps = [], [], [], []
    for tk in ticks:
        t0 = time.perf_counter()
        best, _ = solve_multistart(
            tk.problem, tk.starts, "projected-newton", config.options, tk.start_options
        )
        ours_ms.append((time.perf_counter() - t0) * 1e3)
        warm = tk.starts.get("shifted", tk.starts["free_flow"])
        t0 = time.perf_counter()
        sl = minimize(tk.problem, warm, "slsqp")
        sl_ms.append((time.perf_counter() - t0) * 1e3)
        ours_obj.append(best.objective)
        ours_viol.append(best.max_violation)
        sl_obj.append(sl.objective)
        sl_viol.append(sl.max_violation)
        gaps.append((sl.objective - best.objective) / max(1.0, abs(sl.objective)))
    ours = _stats(ours_ms, ours_obj, ours_viol)
    slsqp = _stats(sl_ms, sl_obj, sl_viol)
    return {
        "vehicles": n_vehicles,
        "horizon": config.horizon.steps,
        "trials": len(ticks),
        "ours": ours,
        "slsqp": slsqp,
        "speedup": slsqp["median_ms"] / ours["median_ms"],
        "objective_gap": float(np.median(gaps)),
        "zone_rows_median": float(np.median([t.problem.n_zone_rows for t in ticks])),
    }


def closed_loop(
    imap: IntersectionMap, cases: int, seed: int, config: PlannerConfig
) -> dict[str, Any]:
    results = [
        run_ideal(imap, sample_scenario(imap, seed + k), APGPlanner(imap, config))
        for k in range(cases)
    ]
    ticks = [ms for r in results for ms in r.tick_ms]
    return {
        "cases": cases,
        "cleared_all": sum(r.cleared for r in results),
        "zone_conflicts": sum(r.zone_conflicts for r in results),
        "median_tick_ms": float(np.median(ticks)),
        "p90_tick_ms": float(np.percentile(ticks, 90)),
        "mean_delay_s": float(np.nanmean([r.mean_delay_s for r in results])),
        "max_violation": float(max(r.max_violation for r in results)),
    }


def bench_solver(
    vehicles: Sequence[int],
    trials: int,
    seed: int,
    closed_loop_cases: int = 30,
    config: PlannerConfig | None = None,
    progress: Any = None,
) -> dict[str, Any]:
    imap = default_map()
    config = config or PlannerConfig()
    cases = []
    for n in vehicles:
        cases.append(bench_case(imap, n, trials, seed, config))
        if progress is not None:
            progress()
    doc: dict[str, Any] = {"cases": cases}
    if closed_loop_cases:
        doc["closed_loop"] = closed_loop(imap, closed_loop_cases, seed, config)
        if progress is not None:
            progress()
    return doc


def main_table(doc: dict[str, Any]) -> str:
    """The document as a Markdown table (what `apg bench solver` prints without --json)."""
    lines = [
        "| vehicles | trials | ours median ms | ours p90 ms | SLSQP median ms | SLSQP p90 ms "
        "| speedup | objective gap | ours max viol | SLSQP max viol |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in doc["cases"]:
        o, s = c["ours"], c["slsqp"]
        lines.append(
            f"| {c['vehicles']} | {c['trials']} | {o['median_ms']:.1f} | {o['p90_ms']:.1f} "
            f"| {s['median_ms']:.1f} | {s['p90_ms']:.1f} | {c['speedup']:.1f} "
            f"| {c['objective_gap']:.2e} | {o['max_violation']:.3f} | {s['max_violation']:.3f} |"
        )
    cl = doc.get("closed_loop")
    if cl:
        lines.append("")
        lines.append(
            f"closed loop: {cl['cleared_all']}/{cl['cases']} cleared, "
            f"{cl['zone_conflicts']} zone conflicts, median tick {cl['median_tick_ms']:.1f} ms "
            f"(p90 {cl['p90_tick_ms']:.1f}), mean delay {cl['mean_delay_s']:.2f} s"
        )
    return "\n".join(lines)


def plot_doc(doc: dict[str, Any], path: str) -> None:
    """The document as a PNG: solve time against vehicle count for both solvers (median
    and p90, log scale, the 100 ms tick marked), and the objective gap per size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = doc["cases"]
    n = [c["vehicles"] for c in cases]
    fig, (ax_t, ax_g) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label, colour in (("ours", "APG solver (ours)", "C0"), ("slsqp", "scipy SLSQP", "C3")):
        ax_t.plot(
            n, [c[key]["median_ms"] for c in cases], "o-", color=colour, label=f"{label} median"
        )
        ax_t.plot(n, [c[key]["p90_ms"] for c in cases], "o--", color=colour, alpha=0.6, label="p90")
    ax_t.axhline(100.0, color="grey", lw=1, ls=":", label="100 ms tick")
    ax_t.set_xscale("log", base=2)
    ax_t.set(yscale="log", xlabel="vehicles", ylabel="solve time per tick [ms]")
    ax_t.minorticks_off()
    ax_t.set_xticks(n, [str(v) for v in n])
    ax_t.legend(fontsize=8)
    ax_g.bar([str(v) for v in n], [c["objective_gap"] for c in cases], color="C0")
    ax_g.axhline(1e-3, color="grey", lw=1, ls=":", label="1e-3")
    ax_g.axhline(0.0, color="black", lw=0.8)
    ax_g.set(xlabel="vehicles", ylabel="(S_slsqp - S_ours) / |S_slsqp|", title="objective gap")
    ax_g.legend(fontsize=8)
    fig.suptitle(f"apg bench solver, {cases[0]['trials']} ticks per size")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":  # pragma: no cover - convenience
    print(json.dumps(bench_solver([8], 10, 0, closed_loop_cases=0), indent=2))
