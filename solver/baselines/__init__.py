"""The paper's baselines (section 5.3) behind the APG's ``Planner`` protocol.

Every baseline decides accelerations ``(N, T)`` over the APG's horizon for the vehicles
of a tick and returns them as a :class:`solver.apg.Plan` through :func:`plan_from_accel`,
which rolls them out and measures them against the same conflict zones and follow rows
as the APG's problem (so the RSU's feasibility check, ``result.max_violation``, means
the same for every method).  A baseline sees what the RSU sees — path, arc length,
speed, acceleration and kind of each vehicle — never a human's true driver type.

:func:`conflict_view` gives what most of them reason with: for every pair of vehicles
sharing a conflict zone not yet passed by either, the zone's stretch on each path.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.geometry import IntersectionMap
from solver.model import Horizon, rollout
from solver.optimize import OptimizeResult
from solver.planning import Plan, VehicleSnapshot
from solver.preferences import PreferenceConfig
from solver.problem import Params, build_problem
from solver.utility import evaluate

__all__ = ["ZonePair", "conflict_view", "plan_from_accel"]


@dataclass(frozen=True)
class ZonePair:
    """Vehicles ``i`` and ``j`` (rows of the tick) share a zone: ``[i_in, i_out]`` on
    ``i``'s path and ``[j_in, j_out]`` on ``j``'s [m of arc length, widened]; ``kind`` 0
    crossing, 1 merge; ``i_cp``/``j_cp`` the crossing or merge point."""

    i: int
    j: int
    kind: int
    i_in: float
    i_out: float
    j_in: float
    j_out: float
    i_cp: float
    j_cp: float


def conflict_view(
    imap: IntersectionMap, vehicles: Sequence[VehicleSnapshot], keep_s: float = 0.0
) -> list[ZonePair]:
    """Every zone shared by two of ``vehicles`` that neither has left yet (i < j) — or,
    with ``keep_s`` > 0, left less than ``keep_s`` ago (dated by its distance past the
    zone at its present speed, at least 0.5 m/s, which dates the exit no earlier than
    it was for a vehicle speeding up): a reservation holds its safety buffer after its
    holder is out, where the view alone would free the zone the moment the holder's
    centre leaves it."""
    ct = imap.conflicts
    out: list[ZonePair] = []

    def in_view(v: VehicleSnapshot, out_m: float) -> bool:
        return v.s_m < out_m or (v.s_m - out_m) / max(v.v_mps, 0.5) < keep_s

    for i, vi in enumerate(vehicles):
        for j in range(i + 1, len(vehicles)):
            vj = vehicles[j]
            for r in ct.zones_for(vi.path_index, vj.path_index):
                if not (in_view(vi, ct.zone_a_out[r]) and in_view(vj, ct.zone_b_out[r])):
                    continue
                pair = ZonePair(i, j, int(ct.zone_kind[r]),
                                float(ct.zone_a_in[r]), float(ct.zone_a_out[r]),
                                float(ct.zone_b_in[r]), float(ct.zone_b_out[r]),
                                float(ct.zone_a_cp[r]), float(ct.zone_b_cp[r]))  # fmt: skip
                out.append(pair)
    return out


def plan_from_accel(
    imap: IntersectionMap,
    vehicles: Sequence[VehicleSnapshot],
    t_s: float,
    accel: np.ndarray,
    *,
    method: str,
    tick: int,
    started_s: float,
    horizon: Horizon | None = None,
    params: Params | None = None,
) -> Plan:
    """A baseline's accelerations ``(N, T)`` as a ``Plan``: clipped to the vehicles'
    limits, rolled out, and measured on the APG's problem for the same vehicles
    (``objective`` is the APG's potential of this plan, ``max_violation`` its largest zone
    or follow residual).  ``started_s`` is the ``time.perf_counter()`` the tick began."""
    h = horizon or Horizon()
    prm = params or Params()
    n = len(vehicles)
    a = np.clip(np.asarray(accel, dtype=float).reshape(n, h.steps), prm.a_min_mps2,
                prm.a_max_mps2)  # fmt: skip
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{method}: non-finite accelerations")
    path = np.array([v.path_index for v in vehicles], dtype=np.intp)
    s0 = np.array([v.s_m for v in vehicles], dtype=float)
    v0 = np.array([v.v_mps for v in vehicles], dtype=float)
    a_prev = np.array([v.a_mps2 if np.isfinite(v.a_mps2) else 0.0 for v in vehicles])
    pref = PreferenceConfig()
    alpha = np.tile(np.asarray(pref.alpha0, dtype=float), (n, 1))
    beta = np.full(n, pref.beta0)
    if n:
        problem = build_problem(imap, path, s0, v0, a_prev, alpha=alpha, beta=beta,
                                horizon=h, params=prm)  # fmt: skip
        ev = evaluate(problem, a, grad=False)
        objective, penalised, violation = ev.potential, ev.objective, ev.max_violation
        n_zone, n_follow = problem.n_zone_rows, problem.n_follow_rows
    else:
        objective = penalised = violation = 0.0
        n_zone = n_follow = 0
    ro = rollout(s0, v0, a, h)
    elapsed = time.perf_counter() - started_s
    result = OptimizeResult(
        x=a, objective=float(objective), penalised=float(penalised),
        max_violation=float(violation), nit=0, nfev=0, converged=True, status=0,
        message=f"{method}: rule-based plan", elapsed_s=elapsed, method=method,
    )  # fmt: skip
    return Plan(
        tick=tick,
        t_s=t_s,
        vehicle_ids=tuple(v.vehicle_id for v in vehicles),
        kinds=tuple(v.kind for v in vehicles),
        accel=a,
        s_m=ro.s_end,
        v_mps=ro.v_end,
        phi=np.ones(n),
        shapley=np.zeros(n),
        weight=np.zeros(n),
        alpha=alpha,
        beta=beta,
        result=result,
        n_zone_pairs=n_zone,
        n_follow_pairs=n_follow,
        elapsed_s=elapsed,
        dt_s=h.dt_s,
    )
