"""The one decision step: a tick's snapshot and its plan (or none) -> the advisories the
connected vehicles receive.

The RSU's ticker and the simulator's closed loop both call :func:`decide`, so that the
experiments measure what a vehicle is actually told:

* a plan is **feasible** when its numbers are finite and no zone or follow constraint
  is violated by more than ``max_violation`` (:func:`feasible`); then every connected
  vehicle (CAV or connected HDV) gets its row of the plan: the first step's
  acceleration, the planned arc length and speed at the end of each of the plan's steps
  of ``plan.dt_s``, mode ``optimal``;
* with no plan (the solve overran, the planner was busy or failed: the caller names the
  cause) or an infeasible one, every connected vehicle gets the braking fallback
  (:func:`solver.fallback.stop_before_next_zone`: stop before the next conflict zone
  unless committed to it), held constant over ``fallback_steps`` steps of
  ``fallback_dt_s``, mode ``fallback``.

Every advice carries its own time step ``dt_s``: an optimal one's steps are the plan's
(0.5 s by default), a fallback's are 0.1 s.  Human drivers get none (the plan's rows for
them are the APG's estimate of what they will do, not a command).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from solver.fallback import stop_before_next_zone
from solver.geometry import IntersectionMap
from solver.planning import Plan, VehicleSnapshot

__all__ = ["Advice", "AdviceConfig", "Decision", "Mode", "constant_accel", "decide", "feasible"]

Mode = Literal["optimal", "fallback"]


@dataclass(frozen=True)
class AdviceConfig:
    """How a plan becomes advice: the largest constraint residual a plan may carry and
    still be sent, and the fallback's time base (``fallback_steps`` of ``fallback_dt_s``
    [s])."""

    max_violation: float = 0.25
    fallback_dt_s: float = 0.1
    fallback_steps: int = 8

    def __post_init__(self) -> None:
        if not (self.max_violation >= 0 and self.fallback_dt_s > 0 and self.fallback_steps >= 1):
            raise ValueError(f"invalid advice config: {self}")


@dataclass(frozen=True)
class Advice:
    """What one connected vehicle is told at a tick.

    ``accel_mps2`` is the command for now; ``planned_s_m`` / ``planned_v_mps`` the arc
    length [m] and speed [m/s] at the end of each step of ``dt_s`` [s];
    ``target_speed_mps`` the first of them.  ``row`` is the vehicle's row in the
    snapshot, ``state_seq`` the seq of the state it was made from (None in the
    simulator)."""

    vehicle_id: str
    row: int
    accel_mps2: float
    target_speed_mps: float
    planned_s_m: tuple[float, ...]
    planned_v_mps: tuple[float, ...]
    dt_s: float
    mode: Mode
    state_seq: int | None


@dataclass(frozen=True)
class Decision:
    """One tick's advice.  ``plan`` is the plan it came from (None: fallback, or nobody
    to advise); ``cause`` says why it is a fallback ("" when it is not): the caller's
    ("overrun", "busy", "error") or ``infeasible``."""

    advice: tuple[Advice, ...]
    plan: Plan | None
    mode: Mode
    cause: str

    def accel_by_row(self) -> dict[int, float]:
        """The command of each advised vehicle, by snapshot row."""
        return {a.row: a.accel_mps2 for a in self.advice}


def feasible(plan: Plan, max_violation: float) -> bool:
    """Finite numbers, and no constraint residual above ``max_violation``."""
    finite = bool(np.all(np.isfinite(plan.accel)) and np.all(np.isfinite(plan.v_mps)))
    return finite and plan.result.max_violation <= max_violation


def decide(
    imap: IntersectionMap,
    snapshot: Sequence[VehicleSnapshot],
    plan: Plan | None,
    *,
    config: AdviceConfig | None = None,
    cause: str = "",
) -> Decision:
    """The advice for the connected vehicles of ``snapshot`` (see the module's text).

    ``plan`` must be the plan of this very snapshot (rows in its order), or None, with
    ``cause`` saying why there is none."""
    cfg = config or AdviceConfig()
    if plan is not None:
        if plan.vehicle_ids != tuple(v.vehicle_id for v in snapshot):
            raise ValueError("the plan's vehicles are not the snapshot's")
        if feasible(plan, cfg.max_violation):
            return Decision(_optimal(snapshot, plan), plan, "optimal", "")
        cause = "infeasible"
    if not snapshot:
        return Decision((), None, "optimal", cause)
    return Decision(_fallback(imap, snapshot, cfg), None, "fallback", cause or "none")


def _optimal(snapshot: Sequence[VehicleSnapshot], plan: Plan) -> tuple[Advice, ...]:
    out = []
    for row, veh in enumerate(snapshot):
        if veh.kind == "hdv":
            continue
        s_plan = tuple(float(x) for x in plan.s_m[row])
        v_plan = tuple(max(float(x), 0.0) for x in plan.v_mps[row])
        accel = float(plan.accel[row, 0])
        out.append(Advice(veh.vehicle_id, row, accel, v_plan[0], s_plan, v_plan, plan.dt_s,
                          "optimal", veh.seq))  # fmt: skip
    return tuple(out)


def _fallback(
    imap: IntersectionMap, snapshot: Sequence[VehicleSnapshot], cfg: AdviceConfig
) -> tuple[Advice, ...]:
    fb = stop_before_next_zone(
        imap, [v.path_index for v in snapshot], [v.s_m for v in snapshot],
        [v.v_mps for v in snapshot],
    )  # fmt: skip
    out = []
    for row, veh in enumerate(snapshot):
        if veh.kind == "hdv":
            continue
        a = float(fb.accel[row])
        s_plan, v_plan = constant_accel(veh.s_m, veh.v_mps, a, cfg.fallback_dt_s,
                                        cfg.fallback_steps)  # fmt: skip
        out.append(Advice(veh.vehicle_id, row, a, v_plan[0], s_plan, v_plan, cfg.fallback_dt_s,
                          "fallback", veh.seq))  # fmt: skip
    return tuple(out)


def constant_accel(
    s_m: float, v_mps: float, a_mps2: float, dt_s: float, steps: int
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Arc length [m] and speed [m/s] at the ends of ``steps`` steps of ``dt_s`` [s] at
    ``a_mps2`` [m/s^2], no reversing."""
    s, v = s_m, v_mps
    out_s, out_v = [], []
    for _ in range(steps):
        t_move = min(dt_s, v / -a_mps2) if a_mps2 < 0 and v > 0 else (0.0 if a_mps2 < 0 else dt_s)
        s = s + v * t_move + 0.5 * a_mps2 * t_move * t_move
        v = max(v + a_mps2 * t_move, 0.0)
        out_s.append(s)
        out_v.append(v)
    return tuple(out_s), tuple(out_v)
