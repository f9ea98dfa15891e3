"""Multi-agent path finding over space-time reservations of conflict zones.

Source: Z. Yan, H. Zheng and C. Wu, "Multi-agent path finding for cooperative
autonomous driving", ICRA 2024 (the APG paper's MAPF baseline; it says nothing more of
the version it ran).  Yan et al. cast intersection crossing as MAPF on the lanes'
conflict subzones and compare their order search (OBS-KATS) with, among others,
prioritised planning (PP-KATS): vehicles are planned one at a time in a priority order,
each taking the earliest kinematically feasible passage the vehicles before it left
free, and then reserving it.

What this version keeps: prioritised planning over space-time reservations of the
map's conflict zones.  Priority (our choice; neither paper fixes one for this
comparison) is by distance to the junction box each tick (a vehicle inside it first,
deepest first; ties by id); humans, who will not yield, come before
every CAV and hold the windows of their constant-speed prediction, widened by a margin
(1 s).  Each CAV's low-level search is a Dijkstra over a time-expanded lattice of
(time, position, speed): 0.25 s steps, accelerations {+2, 0, -2, -4} m/s^2, speeds on
a 0.5 m/s grid up to 10 m/s, positions merged into 1 m bins (each bin keeps one exact
position).  The cost is the time to clear the vehicle's last open conflict zone; among
the fastest paths the one with the least sum of squared accelerations wins.  A state is
forbidden when its position lies in a zone another vehicle has reserved at that time
(windows widened by a 1 s safety gap and one lattice step, so that no occupancy between
two samples escapes), or within a follow gap of the track of its lane's leader.

What it simplifies: no conflict-based or order search above the priorities (PP, not
OBS); lattice rather than continuous arrival times; the search looks 30 s ahead, and a
CAV that finds no path in it brakes to stop before its next zone, or keeps its speed
when committed to it (:func:`solver.fallback.stop_before_next_zone`); a CAV whose
free-flow track already clears everything takes it without a search (it is the fastest
path).  The plan is re-made every tick from the measured states, so reservations last
one tick; a zone stays reserved for the safety gap after its holder has left it (the
exit dated from the holder's distance past it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from solver.baselines import plan_from_accel
from solver.baselines._reservations import (
    Profiles,
    ReservationTable,
    admits,
    constant_speed,
    free_flow,
    horizon_accel,
    stop_track,
)
from solver.geometry import IntersectionMap
from solver.model import Horizon
from solver.planning import Plan, VehicleSnapshot, snapshot_ids

__all__ = ["MapfConfig", "MapfPlanner"]


@dataclass(frozen=True)
class MapfConfig:
    """The lattice (step [s], speed grid [m/s], position bin [m], look-ahead [s]), the
    limits, the safety gap between reservations and the human margin [s], the follow
    gap [m]."""

    dt_s: float = 0.25
    speed_step_mps: float = 0.5  # = dt_s * 2 m/s^2: every action lands on the grid
    bin_m: float = 1.0
    lookahead_s: float = 30.0
    accel_steps: tuple[int, ...] = (1, 0, -1, -2)  # in speed steps per lattice step
    v_max_mps: float = 10.0
    a_max_mps2: float = 2.0
    a_min_mps2: float = -4.0
    buffer_s: float = 1.0
    hdv_margin_s: float = 1.0
    follow_gap_m: float = 6.0  # a car length and 2 m, as the APG's follow constraint


class MapfPlanner:
    """Prioritised planning on space-time reservations of conflict zones."""

    def __init__(
        self,
        imap: IntersectionMap,
        config: MapfConfig | None = None,
        horizon: Horizon | None = None,
    ) -> None:
        self.map = imap
        self.config = config or MapfConfig()
        self.horizon = horizon or Horizon()
        cfg = self.config
        if not math.isclose(cfg.speed_step_mps, 2.0 * cfg.dt_s):
            raise ValueError("speed_step_mps must be 2 m/s^2 times dt_s")
        self._tick = 0
        self.last_table: ReservationTable | None = None  # this tick's reservations
        self.last_order: tuple[str, ...] = ()  # the CAVs in priority order

    def reset(self) -> None:
        self._tick = 0
        self.last_table = None
        self.last_order = ()

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        """One tick; ``deadline_s`` is ignored (the searches are bounded by the lattice)."""
        t0 = time.perf_counter()
        ids = snapshot_ids(vehicles)
        cfg, h = self.config, self.horizon
        table = ReservationTable(self.map, vehicles, cfg.buffer_s + cfg.hdv_margin_s)
        accel = np.zeros((len(vehicles), h.steps))
        for k, v in enumerate(vehicles):  # humans first: they will not yield
            if v.kind != "cav":
                table.reserve(k, constant_speed(v.s_m, v.v_mps), cfg.hdv_margin_s)
        cavs = [k for k, v in enumerate(vehicles) if v.kind == "cav"]
        box = [self.map.paths[v.path_index].box_entry_s - v.s_m for v in vehicles]
        cavs.sort(key=lambda k: (box[k], ids[k]))
        for k in cavs:
            track = self._search(k, vehicles, table)
            table.reserve(k, track)
            accel[k] = horizon_accel(track, vehicles[k].v_mps, h)
        self.last_table, self.last_order = table, tuple(ids[k] for k in cavs)
        self._tick += 1
        return plan_from_accel(self.map, vehicles, t_s, accel, method="mapf", tick=self._tick,
                               started_s=t0, horizon=h)  # fmt: skip

    def _search(
        self, k: int, vehicles: Sequence[VehicleSnapshot], table: ReservationTable
    ) -> Profiles:
        """CAV ``k``'s fastest path through the space-time the others left free."""
        cfg = self.config
        v = vehicles[k]
        s0, v0 = v.s_m, max(v.v_mps, 0.0)
        outs = [own_out for _, _, own_out, _, _ in table.stretches(k)]
        zones = table.zones_against(k)
        own_in, own_out, o_in, o_out = zones
        n_layers = round(cfg.lookahead_s / cfg.dt_s)
        times = np.arange(n_layers + 1) * cfg.dt_s
        limit = table.follow_limit(k, s0, times, cfg.follow_gap_m)
        free = free_flow(s0, v0, cfg.a_max_mps2, cfg.v_max_mps)
        if not outs or admits(free, zones, cfg.buffer_s, times, limit):
            return free  # the unhindered path is the fastest: nothing to search
        pad = cfg.buffer_s + cfg.dt_s
        z_t0, z_t1 = o_in - pad, o_out + pad
        goal = max(outs)
        if limit.max() < goal or np.any((z_t0 <= 0.0) & (z_t1 >= cfg.lookahead_s)):
            # a leader, or a zone held throughout, bars the way past the look-ahead
            return stop_track(self.map, vehicles, k, cfg.a_min_mps2, float(limit.min()))
        acts, n = _lattice_search(
            s0, v0, goal, cfg.v_max_mps, cfg.a_max_mps2, cfg.a_min_mps2, cfg.dt_s,
            cfg.speed_step_mps, np.array(cfg.accel_steps, dtype=np.int64), n_layers,
            cfg.bin_m, own_in, own_out, z_t0, z_t1, limit,
        )  # fmt: skip
        if n < 0:
            return stop_track(self.map, vehicles, k, cfg.a_min_mps2, float(limit.min()))
        acc = np.append(acts[:n], cfg.a_max_mps2)
        dur = np.full(n + 1, cfg.dt_s)
        v_end = v0 + float(np.sum(acts[:n])) * cfg.dt_s
        dur[-1] = max(cfg.v_max_mps - v_end, 0.0) / cfg.a_max_mps2  # then on at full speed
        return Profiles(s0, v0, acc[None, :], dur[None, :])


@njit(cache=True, nogil=True)
def _lattice_search(
    s0: float,
    v0: float,
    goal_m: float,
    v_max: float,
    a_max: float,
    a_min: float,
    dt: float,
    dv: float,
    steps: np.ndarray,
    n_layers: int,
    bin_m: float,
    z_lo: np.ndarray,
    z_hi: np.ndarray,
    z_t0: np.ndarray,
    z_t1: np.ndarray,
    limit: np.ndarray,
) -> tuple[np.ndarray, int]:
    """Dijkstra on (time, speed, position bin) layer by layer, cost (time, effort):
    the first layer that reaches ``goal_m`` is the fastest; within a layer a state keeps
    its cheapest way in (sum of squared accelerations).  A state is forbidden at time t
    and position s when some reserved zone ``z_lo <= s <= z_hi`` holds ``z_t0 <= t <=
    z_t1``, or beyond ``limit`` at that layer.  Returns the accelerations of the path and
    its length in steps (-1: none within ``n_layers``).  The first step may take any
    acceleration within the limits that lands on the speed grid; after it, a step's
    acceleration is the speed change between a state and its parent, so the parents
    alone are kept for every layer (positions and costs for two layers)."""
    n_v = math.ceil(max(v_max, v0) / dv - 1e-9) + 1
    j_top = round(v_max / dv)
    n_b = int((goal_m - s0) / bin_m) + 2
    n_s = n_v * n_b
    parent = np.empty((n_layers + 1, n_s), dtype=np.int32)  # read only where reached
    pos = np.empty(n_s)
    pos2 = np.empty(n_s)
    cost = np.full(n_s, np.inf)
    cost2 = np.full(n_s, np.inf)
    cur = np.empty(n_s, dtype=np.int64)
    nxt = np.empty(n_s, dtype=np.int64)
    n_cur = 0
    lo_any = z_lo.min() if z_lo.size else np.inf
    hi_any = z_hi.max() if z_hi.size else -np.inf
    best_goal = np.inf
    goal_from, goal_j = -1, 0
    for k in range(n_layers):
        t1 = (k + 1) * dt
        n_nxt = 0
        for q in range(1 if k == 0 else n_cur):
            if k == 0:
                src, j, s, v, c = -1, 0, s0, v0, 0.0
            else:
                src = cur[q]
                j = src // n_b
                s, v, c = pos[src], j * dv, cost[src]
            for r in range(n_v if k == 0 else steps.size):
                if k == 0:  # onto the grid from the measured speed
                    j2 = r
                    a = (j2 * dv - v0) / dt
                    if a > a_max + 1e-9 or a < a_min - 1e-9:
                        continue
                else:
                    j2 = j + steps[r]
                    a = steps[r] * dv / dt
                if j2 < 0 or j2 >= n_v or (a > 1e-9 and j2 > j_top):
                    continue
                v2 = j2 * dv
                s2 = s + 0.5 * (v + v2) * dt
                if s2 > limit[k + 1] + 1e-9:
                    continue
                if lo_any <= s2 <= hi_any:
                    hit = False
                    for m in range(z_lo.size):
                        if z_lo[m] <= s2 <= z_hi[m] and z_t0[m] <= t1 <= z_t1[m]:
                            hit = True
                            break
                    if hit:
                        continue
                c2 = c + a * a * dt
                if s2 >= goal_m:
                    if c2 < best_goal:
                        best_goal, goal_from, goal_j = c2, src, j2
                    continue
                dst = j2 * n_b + int((s2 - s0) / bin_m)
                if c2 < cost2[dst]:
                    if cost2[dst] == np.inf:
                        nxt[n_nxt] = dst
                        n_nxt += 1
                    parent[k + 1, dst] = src
                    pos2[dst] = s2
                    cost2[dst] = c2
        if best_goal < np.inf:
            out = np.zeros(k + 1)
            node, j_next = goal_from, goal_j
            for layer in range(k, 0, -1):  # the step into ``layer + 1`` left ``node``
                j = node // n_b
                out[layer] = (j_next - j) * dv / dt
                node, j_next = parent[layer, node], j
            out[0] = (j_next * dv - v0) / dt
            return out, k + 1
        for q in range(n_cur):  # the old layer's states become the next one's scratch
            cost[cur[q]] = np.inf
        pos, pos2 = pos2, pos
        cost, cost2 = cost2, cost
        cur, nxt = nxt, cur
        n_cur = n_nxt
        if n_cur == 0:
            break
    return np.zeros(0), -1
