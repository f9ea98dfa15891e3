"""``apg bench solver``: the paper's solver against scipy's SLSQP on the same problems.

Trials are consecutive ticks of receding-horizon runs of seeded scenarios (every vehicle
advanced by its planned first step, ideal obedience).  Per tick, both solvers get the
same problem and the same warm start (the previous plan shifted by one tick); ours adds
its free-flow start and races the two, as a tick does.  ``ours`` times the planner's
whole solve (all its starts); ``slsqp`` one solve from the warm start.  The window of
ticks starts at the first tick with an interacting pair, so trivial ticks do not flatter
either side.

Beside the times, each size gives the cost of one compiled objective-and-gradient
evaluation on the same problems (``solver.utility.objective``, the median of repeated
calls), and the whole solve in those evaluations (``solve_in_evals``): what the
arithmetic costs against what the solve around it does.

The document also carries a closed-loop check: 30 seeded all-CAV cases of 8 vehicles,
ideal obedience, every vehicle out of the junction box within 40 s and no zone
co-occupancy.

``--continuous`` adds ticks from the middle of long runs instead of fresh scenarios:
Poisson arrivals on every approach (``clients.scenario.sample_flow``, all CAVs) in the
project's closed loop (``clients.world.run_closed_loop``, the RSU's decision step),
kept from 30 s on when the cooperation zone holds exactly the size's vehicle count,
and timed as the fresh ones are (ours alone); the ratio of their p99 to the fresh
ticks' p99 is what issue 18 holds to 1.5.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.closed_loop import run_ideal
from clients.scenario import sample_flow, sample_scenario
from clients.world import drivers_for, run_closed_loop
from solver.apg import APGPlanner, PlannerConfig
from solver.geometry import IntersectionMap, default_map
from solver.optimize import minimize, solve_multistart
from solver.optimize._compiled import evaluate_repeatedly, objective_args
from solver.planning import Plan, VehicleSnapshot
from solver.problem import Problem
from solver.utility import objective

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


# the flow per approach [veh/h], per vehicle the zone is to hold (not yet measured to
# give 16 and 32: docs/performance.md)
FLOW_VPH_PER_VEHICLE = 50.0
WARM_UP_S = 30.0  # continuous ticks are taken from this time of a run on


def continuous_ticks(
    imap: IntersectionMap, n_vehicles: int, trials: int, seed: int, config: PlannerConfig,
    *, flow_vph: float | None = None, duration_s: float = 150.0, max_runs: int = 4,
) -> list[Tick]:  # fmt: skip
    """Up to ``trials`` ticks of long Poisson-flow runs (all CAVs, the closed loop with
    the RSU's decision step) from :data:`WARM_UP_S` on whose snapshot holds exactly
    ``n_vehicles`` vehicles; at most ``max_runs`` runs of ``duration_s``."""
    flow = flow_vph or FLOW_VPH_PER_VEHICLE * n_vehicles
    ticks: list[Tick] = []

    class Enough(Exception):
        """Raised out of the closed loop once the ticks are in: the rest is not needed."""

    class Grab(APGPlanner):
        def plan(self, vehicles: Sequence[VehicleSnapshot], t_s: float,
                 deadline_s: float | None = None) -> Plan:  # fmt: skip
            out = super().plan(vehicles, t_s, deadline_s)
            pr = self.last_problem
            if (t_s >= WARM_UP_S and len(vehicles) == n_vehicles and pr is not None
                    and pr.n_zone_rows and len(ticks) < trials):  # fmt: skip
                ticks.append(Tick(pr, dict(self.last_starts), dict(self.last_start_options)))
                if len(ticks) >= trials:
                    raise Enough
            return out

    for k in range(max_runs):
        if len(ticks) >= trials:
            break
        scenario = sample_flow(imap, seed + 1000 * k, flow, duration_s, penetration=1.0)
        with contextlib.suppress(Enough):
            run_closed_loop(imap, scenario, Grab(imap, config), drivers_for(scenario, seed + k),
                            time_limit_s=duration_s)  # fmt: skip
    return ticks


def eval_ms(ticks: Sequence[Tick], repeats: int = 50) -> float:
    """One compiled objective-and-gradient evaluation [ms]: the median over the ticks of
    each one's median of ``repeats`` calls at its warm start."""
    per = []
    for tk in ticks:
        a = tk.starts.get("shifted", tk.starts["free_flow"])
        objective(tk.problem, a)  # compiled and warm
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            objective(tk.problem, a)
            times.append(time.perf_counter() - t0)
        per.append(float(np.median(times)) * 1e3)
    return float(np.median(per))


def kernel_eval_ms(ticks: Sequence[Tick], repeats: int = 200) -> float:
    """One objective-and-gradient evaluation inside compiled code [ms], as the compiled
    Newton loop pays it: the median over the ticks of ``repeats`` calls at the warm
    start, timed around one compiled loop of them."""
    per = []
    for tk in ticks:
        pr = tk.problem
        a = np.ascontiguousarray(tk.starts.get("shifted", tk.starts["free_flow"]), dtype=float)
        args = (a.ravel(), pr.n_vehicles, pr.horizon.steps, objective_args(pr))
        evaluate_repeatedly(*args, 1)  # compiled and warm
        t0 = time.perf_counter()
        evaluate_repeatedly(*args, repeats)
        per.append((time.perf_counter() - t0) * 1e3 / repeats)
    return float(np.median(per))


def _stats(ms: list[float], objective: list[float], viol: list[float]) -> dict[str, float]:
    return {
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": float(np.percentile(ms, 99)),
        "objective": float(np.median(objective)),
        "max_violation": float(np.max(viol)),
    }


def _time_ours(
    ticks: Sequence[Tick], config: PlannerConfig, compiled: bool = True
) -> tuple[list[float], list[float], list[float]]:
    """Our whole solve per tick; ``compiled=False``: with the Python Newton loop (the
    compiled loop's reference, what the solve was before it)."""
    ms, obj, viol = [], [], []
    options = {**config.options, "compiled": compiled}
    for tk in ticks:
        t0 = time.perf_counter()
        best, _ = solve_multistart(tk.problem, tk.starts, "projected-newton", options,
                                   tk.start_options)  # fmt: skip
        ms.append((time.perf_counter() - t0) * 1e3)
        obj.append(best.objective)
        viol.append(best.max_violation)
    return ms, obj, viol


def bench_case(
    imap: IntersectionMap, n_vehicles: int, trials: int, seed: int, config: PlannerConfig,
    continuous: bool = False,
) -> dict[str, Any]:  # fmt: skip
    ticks = collect_ticks(imap, n_vehicles, trials, seed, config)
    ours_ms, ours_obj, ours_viol = _time_ours(ticks, config)
    py_ms, py_obj, py_viol = _time_ours(ticks, config, compiled=False)
    sl_ms, sl_obj, sl_viol, gaps = [], [], [], []
    for tk, best_obj in zip(ticks, ours_obj, strict=True):
        warm = tk.starts.get("shifted", tk.starts["free_flow"])
        t0 = time.perf_counter()
        sl = minimize(tk.problem, warm, "slsqp")
        sl_ms.append((time.perf_counter() - t0) * 1e3)
        sl_obj.append(sl.objective)
        sl_viol.append(sl.max_violation)
        gaps.append((sl.objective - best_obj) / max(1.0, abs(sl.objective)))
    ours = _stats(ours_ms, ours_obj, ours_viol)
    slsqp = _stats(sl_ms, sl_obj, sl_viol)
    one_eval = eval_ms(ticks)
    in_kernel = kernel_eval_ms(ticks)
    out = {
        "vehicles": n_vehicles,
        "horizon": config.horizon.steps,
        "trials": len(ticks),
        "ours": ours,
        "slsqp": slsqp,
        "python_loop": _stats(py_ms, py_obj, py_viol),
        "speedup": slsqp["median_ms"] / ours["median_ms"],
        "compiled_speedup": float(np.median(py_ms)) / ours["median_ms"],
        "objective_gap": float(np.median(gaps)),
        "zone_rows_median": float(np.median([t.problem.n_zone_rows for t in ticks])),
        "eval_ms": one_eval,
        "solve_in_evals": ours["median_ms"] / one_eval,
        "kernel_eval_ms": in_kernel,
        "solve_in_kernel_evals": ours["median_ms"] / in_kernel,
    }
    if continuous:
        cont = continuous_ticks(imap, n_vehicles, trials, seed, config)
        if cont:
            c_ms, c_obj, c_viol = _time_ours(cont, config)
            stats = _stats(c_ms, c_obj, c_viol)
            out["continuous"] = {"trials": len(cont), "ours": stats,
                                 "p99_vs_fresh": stats["p99_ms"] / ours["p99_ms"]}  # fmt: skip
        else:
            out["continuous"] = {"trials": 0}
    return out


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
    continuous: bool = False,
) -> dict[str, Any]:
    imap = default_map()
    config = config or PlannerConfig()
    cases = []
    for n in vehicles:
        cases.append(bench_case(imap, n, trials, seed, config, continuous))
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
        "| vehicles | trials | ours median ms | ours p90 ms | ours p99 ms | SLSQP median ms "
        "| SLSQP p90 ms | SLSQP p99 ms | speedup | objective gap | ours max viol "
        "| SLSQP max viol | one eval ms | solve in evals | one eval in kernel ms "
        "| solve in kernel evals | Python loop median / p99 ms | compiled speedup |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
        "---:|---:|",
    ]
    for c in doc["cases"]:
        o, s = c["ours"], c["slsqp"]
        lines.append(
            f"| {c['vehicles']} | {c['trials']} | {o['median_ms']:.1f} | {o['p90_ms']:.1f} "
            f"| {o['p99_ms']:.1f} | {s['median_ms']:.1f} | {s['p90_ms']:.1f} "
            f"| {s['p99_ms']:.1f} | {c['speedup']:.1f} | {c['objective_gap']:.2e} "
            f"| {o['max_violation']:.3f} | {s['max_violation']:.3f} | {c['eval_ms']:.3f} "
            f"| {c['solve_in_evals']:.0f} | {c['kernel_eval_ms']:.4f} "
            f"| {c['solve_in_kernel_evals']:.0f} | {c['python_loop']['median_ms']:.1f} / "
            f"{c['python_loop']['p99_ms']:.1f} | {c['compiled_speedup']:.2f} |"
        )
    cont = [c for c in doc["cases"] if "continuous" in c]
    if cont:
        lines += ["", "Continuous traffic (ticks from 30 s on of Poisson-flow runs, the zone "
                  "holding the size's count), ours:", "",
                  "| vehicles | trials | median ms | p90 ms | p99 ms | p99 / fresh p99 |",
                  "|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for c in cont:
            k = c["continuous"]
            if not k["trials"]:
                lines.append(f"| {c['vehicles']} | 0 | - | - | - | - |")
                continue
            o = k["ours"]
            lines.append(f"| {c['vehicles']} | {k['trials']} | {o['median_ms']:.1f} "
                         f"| {o['p90_ms']:.1f} | {o['p99_ms']:.1f} "
                         f"| {k['p99_vs_fresh']:.2f} |")  # fmt: skip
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
    and p90, log scale, the 100 ms tick marked; ours also with its Python Newton loop),
    and the objective gap per size."""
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
    if all("python_loop" in c for c in cases):  # the compiled loop's reference, same run
        ax_t.plot(n, [c["python_loop"]["median_ms"] for c in cases], "s-", color="C1",
                  alpha=0.8, label="ours, Python loop median")  # fmt: skip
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
