"""Projected IDM (PIDM): every vehicle drives the intelligent driver model behind the
vehicles it conflicts with, projected onto one virtual lane.

Sources: the APG paper's section 5.3 baseline "Projected-IDM" (its reference
``albeaik2022limitations``: S. Albeaik et al., "Limitations and improvements of the
Intelligent Driver Model (IDM)", SIAM J. Applied Dynamical Systems 21(3), 2022) and the
authors' version as the project's issue 6 states it: vehicles of conflicting approaches
are projected onto one virtual lane by their distance to the conflict point, and each
follows its projected leader with the gap

    virtual gap = (d_follower - d_leader) - 14 m,     d = conflict point - s  [m],

with s0 = 2 m, T = 2 s, a = b = 2 m/s^2, v0 = 10 m/s and acceleration exponent 5.

What this version keeps: the IDM law and its parameters (:data:`PIDM_IDM`, the one IDM of
``solver.idm``), the projection and the 14 m offset, and, from Albeaik et al., the
well-posedness fix that a vehicle never reverses (the command is floored at -v / dt, so
the speed stops at zero).

What it decides where the sources are silent:

* **Several conflicts.**  Every conflict zone a vehicle shares with another (not yet
  left by either, :func:`solver.baselines.conflict_view`) is one virtual lane of two; in
  it the one nearer its conflict point leads (ties: the earlier row of the tick), and a
  vehicle still inside the zone past the point (d < 0) keeps leading until it leaves
  it.  A vehicle's command is the most restrictive of its IDM commands: free road, each
  projected leader and each real leader.  Projected leaders are re-read at every
  integration step, so a vehicle overtaken in projection (an HDV predicted faster)
  becomes its follower.  Distances to different conflict points can make the leaders
  a cycle (A ahead of B at one point, B of C at another, C of A at a third); PIDM has
  no rule that breaks one, and neither has this version: those vehicles wait for each
  other.
* **Real leaders** (same inbound lane until the paths diverge, same exit lane after a
  merge, same route: the map's follow rows) enter with their real bumper gap; who
  leads in a lane is read at the start of the tick (no overtaking in a lane).
* **HDVs** cannot be commanded: they are predicted at constant speed and still count as
  (projected or real) leaders of the others; their plan row is that prediction (0).
  Connected HDVs are advised like CAVs.
* **Horizon.**  The IDM is integrated forward on the horizon's 0.1 s sub-grid, all
  vehicles together, and each 0.5 s plan step carries the step's mean acceleration, so
  the plan reproduces the IDM's speeds at the step ends.
* **Bounds.**  IDM commands are clipped to the vehicles' limits [-4, 2] m/s^2; a gap at
  or below zero reads as 1 cm (the strongest braking, clipped).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from solver.baselines import conflict_view, plan_from_accel
from solver.baselines._occupancy import lane_links
from solver.geometry import IntersectionMap
from solver.idm import IdmParams
from solver.model import Horizon
from solver.planning import Plan, VehicleSnapshot, snapshot_ids
from solver.problem import Params

__all__ = ["PIDM_IDM", "VIRTUAL_OFFSET_M", "PidmPlanner"]


# the authors' IDM (module docstring); a gap at or below zero reads as 1 cm
PIDM_IDM = IdmParams(
    a_max_mps2=2.0,
    b_mps2=2.0,
    v0_mps=10.0,
    s0_m=2.0,
    headway_s=2.0,
    delta=5.0,
    min_gap_m=0.01,
    gap_floor="dynamic",
)
VIRTUAL_OFFSET_M = 14.0  # the projection's offset: the virtual gap's 14 m


class PidmPlanner:
    """Projected IDM behind the APG's ``Planner`` protocol; memoryless across ticks."""

    def __init__(
        self,
        imap: IntersectionMap,
        idm: IdmParams | None = None,
        *,
        virtual_offset_m: float = VIRTUAL_OFFSET_M,
        horizon: Horizon | None = None,
        params: Params | None = None,
    ) -> None:
        self.map = imap
        self.idm = idm or PIDM_IDM
        self.virtual_offset_m = virtual_offset_m
        self.horizon = horizon or Horizon()
        self.params = params or Params()
        self._tick = 0

    def reset(self) -> None:
        self._tick = 0

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        """Roll every vehicle's IDM forward over the horizon (``deadline_s`` is ignored:
        the rollout costs a few milliseconds)."""
        started = time.perf_counter()
        snapshot_ids(vehicles)  # refuses a repeated id
        accel = self.rollout(vehicles)
        plan = plan_from_accel(
            self.map,
            vehicles,
            t_s,
            accel,
            method="pidm",
            tick=self._tick,
            started_s=started,
            horizon=self.horizon,
            params=self.params,
        )
        self._tick += 1
        return plan

    def rollout(self, vehicles: Sequence[VehicleSnapshot]) -> np.ndarray:
        """Mean accelerations (N, steps) [m/s^2] of the joint IDM rollout per plan step."""
        h, prm, idm = self.horizon, self.params, self.idm
        n = len(vehicles)
        if n == 0:
            return np.zeros((0, h.steps))
        s = np.array([v.s_m for v in vehicles], dtype=float)
        v = np.maximum(np.array([v.v_mps for v in vehicles], dtype=float), 0.0)
        driven = np.array([veh.kind != "hdv" for veh in vehicles])
        pairs = conflict_view(self.map, vehicles)
        zi = np.array([p.i for p in pairs], dtype=np.intp)
        zj = np.array([p.j for p in pairs], dtype=np.intp)
        i_cp = np.array([p.i_cp for p in pairs], dtype=float)
        j_cp = np.array([p.j_cp for p in pairs], dtype=float)
        i_out = np.array([p.i_out for p in pairs], dtype=float)
        j_out = np.array([p.j_out for p in pairs], dtype=float)
        lanes = lane_links(self.map, vehicles)
        length = self.map.vehicle_length_m
        dt = h.dt_s / h.substeps
        v_step = np.empty((n, h.steps + 1))
        v_step[:, 0] = v
        for k in range(h.steps * h.substeps):
            # the virtual lanes: per open zone, the one nearer its conflict point leads
            open_ = (s[zi] < i_out) & (s[zj] < j_out)
            d_i, d_j = i_cp - s[zi], j_cp - s[zj]
            j_leads = d_j < d_i  # ties: the earlier row (i < j) leads
            fol = np.where(j_leads, zi, zj)[open_]
            lead = np.where(j_leads, zj, zi)[open_]
            gap = (np.abs(d_i - d_j) - self.virtual_offset_m)[open_]
            # the real lanes
            on = lanes.active(s[lanes.leader])
            fol = np.concatenate([fol, lanes.follower[on]])
            lead = np.concatenate([lead, lanes.leader[on]])
            real = lanes.gap_m(s[lanes.follower], s[lanes.leader], length)[on]
            gap = np.concatenate([gap, real])
            a = idm.free_accel(v)
            np.minimum.at(a, fol, idm.follow(v[fol], v[lead], gap))
            a = np.clip(a, prm.a_min_mps2, prm.a_max_mps2)
            a = np.maximum(a, -v / dt)  # never reverse (Albeaik et al.)
            a = np.where(driven, a, 0.0)
            s = s + v * dt + 0.5 * a * dt * dt
            v = np.maximum(v + a * dt, 0.0)
            if (k + 1) % h.substeps == 0:
                v_step[:, (k + 1) // h.substeps] = v
        return np.asarray(np.diff(v_step, axis=1) / h.dt_s)
