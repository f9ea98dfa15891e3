"""Receding-horizon runs with ideal obedience: every vehicle applies its planned first
step for one 0.1 s tick.  Used by the solver benchmark and by the closed-loop tests that
guard the formulation against the deadlock of the paper's literal reading.

Conflict check: a pair co-occupies a conflict zone when both vehicles are inside its
(widened) interval by more than ``tol_m`` — the same depth the planner's constraint
measures, so the 1 m zone margin stays in reserve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from clients.scenario import Scenario
from solver.geometry import IntersectionMap
from solver.planning import Plan, Planner, VehicleSnapshot

__all__ = ["ClosedLoopResult", "run_ideal"]


@dataclass(frozen=True)
class ClosedLoopResult:
    seed: int
    cleared: bool
    time_s: float  # when the last vehicle left the junction box (or the time limit)
    zone_conflicts: int  # pairs that co-occupied a zone deeper than tol_m
    max_depth_m: float
    tick_ms: list[float] = field(default_factory=list)
    mean_delay_s: float = float("nan")
    max_violation: float = 0.0


def _zone_pairs(imap: IntersectionMap, path: np.ndarray) -> tuple[np.ndarray, ...]:
    ct = imap.conflicts
    rows_i, rows_j, rows = [], [], []
    n = path.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            for r in ct.zones_for(int(path[i]), int(path[j])):
                rows_i.append(i)
                rows_j.append(j)
                rows.append(int(r))
    r = np.array(rows, dtype=np.intp)
    return (
        np.array(rows_i, dtype=np.intp),
        np.array(rows_j, dtype=np.intp),
        ct.zone_a_in[r],
        ct.zone_a_out[r],
        ct.zone_b_in[r],
        ct.zone_b_out[r],
    )


def run_ideal(
    imap: IntersectionMap,
    scenario: Scenario,
    planner: Planner,
    *,
    dt_s: float = 0.1,
    time_limit_s: float = 40.0,
    v_desired_mps: float = 10.0,
    tol_m: float = 0.05,
    on_plan: Callable[[Plan], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> ClosedLoopResult:
    """Run ``scenario`` until every vehicle has left the junction box, the time limit, or
    ``stop()`` says so (the run is then reported as not cleared)."""
    planner.reset()
    veh = scenario.vehicles
    n = len(veh)
    ids = [v.vehicle_id for v in veh]
    path = np.array([v.path_index for v in veh], dtype=np.intp)
    s = np.array([v.s_m for v in veh], dtype=float)
    v = np.array([v.v_mps for v in veh], dtype=float)
    a_cmd = np.zeros(n)
    box_exit = np.array([imap.paths[p].box_exit_s for p in path])
    # keep a vehicle in the plan until it leaves the cooperation zone
    leave = np.array([imap.cooperation_zone_m(int(p))[1] for p in path])
    s_start = s.copy()
    zi, zj, ain, aout, bin_, bout = _zone_pairs(imap, path)
    conflicted = np.zeros(zi.shape[0], dtype=bool)
    max_depth = 0.0
    exit_time = np.full(n, np.nan)
    tick_ms: list[float] = []
    max_viol = 0.0
    t = 0.0
    steps = round(time_limit_s / dt_s)
    for _ in range(steps):
        active = np.flatnonzero(s < leave)
        snap = [
            VehicleSnapshot(ids[k], "cav", int(path[k]), float(s[k]), float(v[k]), float(a_cmd[k]))
            for k in active
        ]
        if snap:
            plan = planner.plan(snap, t)
            tick_ms.append(plan.elapsed_s * 1e3)
            max_viol = max(max_viol, plan.result.max_violation)
            if on_plan is not None:
                on_plan(plan)
            a_cmd[active] = plan.first_accel
        # exact kinematics over the tick, speed kept >= 0
        a_eff = np.where(v + a_cmd * dt_s < 0, -v / dt_s, a_cmd)
        s = s + v * dt_s + 0.5 * a_eff * dt_s**2
        v = v + a_eff * dt_s
        t += dt_s
        newly = np.isnan(exit_time) & (s >= box_exit)
        exit_time[newly] = t
        if zi.size:
            depth = np.minimum(
                np.minimum(s[zi] - ain, aout - s[zi]), np.minimum(s[zj] - bin_, bout - s[zj])
            )
            max_depth = max(max_depth, float(depth.max()))
            conflicted |= depth > tol_m
        if not np.any(np.isnan(exit_time)) or (stop is not None and stop()):
            break
    cleared = bool(not np.any(np.isnan(exit_time)))
    free_time = (box_exit - s_start) / v_desired_mps
    delay = float(np.mean(exit_time - free_time)) if cleared else float("nan")
    return ClosedLoopResult(
        seed=scenario.seed,
        cleared=cleared,
        time_s=float(np.nanmax(exit_time)) if cleared else time_limit_s,
        zone_conflicts=int(conflicted.sum()),
        max_depth_m=max(max_depth, 0.0),
        tick_ms=tick_ms,
        mean_delay_s=delay,
        max_violation=max_viol,
    )
