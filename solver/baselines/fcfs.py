"""First come, first served: reservations in order of arrival (Dresner and Stone's AIM).

Source: K. Dresner and P. Stone, "A multiagent approach to autonomous intersection
management", JAIR 31, 2008.  An intersection manager takes requests in the order they
come; each is granted the space-time it asks for if no earlier reservation holds it,
and a vehicle that is refused slows down and asks again for a later arrival.

What this version keeps: the order of arrival (fixed when a vehicle is first seen, by
its earliest estimated arrival at the junction box — free-flow time to the box entry —
ties by id, and kept by vehicle id; a vehicle never comes before the one ahead of it in
its lane); each vehicle in turn takes the earliest arrival time at its first open
conflict zone whose occupancy windows of every zone it shares keep a safety buffer
(default 1 s, the paper's high-risk PET threshold) from the windows already reserved,
within its limits (+2 / -4 m/s^2, 10 m/s); the plan is the speed profile that meets it.
A refused vehicle asks again, and its place becomes the time it does.  A grant being
used cannot be taken back: from the tick a CAV is inside one of its zones, or too close
and fast to stop before the next (or is in the box with none left), it is served before
every vehicle not yet committed, the committed in the order they committed (an AIM
vehicle in the box holds its reservation).

What it simplifies: the resources are the map's conflict zones, not a grid of tiles
(each zone is a pair of paths' shared stretch, widened by a car's half length and 1 m,
so a zone window covers the body); "asking again" is a search over candidate arrival
times on a 0.1 s grid, each arrival met by one of three speed profiles (change speed at
+2 or -2 m/s^2, -4 only where -2 cannot, and cruise to the zone; or cruise, brake to a
stop just before it and wait; then full acceleration through); the manager re-plans
every tick from the measured states in the kept order instead of holding last tick's
grants, and a zone stays reserved for the buffer after its holder has left it (the exit
dated from the holder's distance past it).  Human drivers cannot be given a
reservation: each holds the window it would take at its current speed, widened by a
margin (1 s), and is reserved before the CAVs, which plan around it.  Behind a leader in
its lane a CAV's profile must keep a gap to the leader's track.  A CAV left without any
feasible profile brakes to stop before its next zone, or keeps its speed when committed
to it (:func:`solver.fallback.stop_before_next_zone`), as an AIM vehicle without a
reservation must stop at the intersection; one already committed drives on along the
candidate that comes closest to clearing, and holds it (a re-plan of the vehicles before
it, say behind a human who did not keep to the prediction, can leave it no clean window).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.baselines import plan_from_accel
from solver.baselines._reservations import (
    Follow,
    Profiles,
    ReservationTable,
    admits,
    clear_of,
    constant_speed,
    free_flow,
    horizon_accel,
    stop_track,
)
from solver.geometry import IntersectionMap
from solver.model import Horizon
from solver.planning import Plan, VehicleSnapshot, snapshot_ids

__all__ = ["FcfsConfig", "FcfsPlanner"]

_STANDING_MPS = 0.05  # slower than this a vehicle counts as standing [m/s]


@dataclass(frozen=True)
class FcfsConfig:
    """Limits [m/s^2, m/s], the reservation buffer and human margin [s], the arrival
    grid [s] and how far it reaches, the follow gap [m] and where a stop ends [m]."""

    a_max_mps2: float = 2.0
    brake_mps2: float = 2.0  # comfortable braking, tried first
    brake_max_mps2: float = 4.0
    v_max_mps: float = 10.0
    buffer_s: float = 1.0
    hdv_margin_s: float = 1.0
    grid_s: float = 0.1
    span_s: float = 40.0
    follow_gap_m: float = 6.0  # a car length and 2 m, as the APG's follow constraint
    run_up_m: float = 2.0  # a stop ends this far before the zone, to roll in at speed
    stop_margin_m: float = 0.5
    forget_s: float = 10.0  # an id unseen this long loses its place in the order


class FcfsPlanner:
    """AIM-style first-come-first-served reservations of conflict zones."""

    def __init__(
        self,
        imap: IntersectionMap,
        config: FcfsConfig | None = None,
        horizon: Horizon | None = None,
    ) -> None:
        self.map = imap
        self.config = config or FcfsConfig()
        self.horizon = horizon or Horizon()
        self._arrival: dict[str, float] = {}  # vehicle id -> estimated arrival [s, absolute]
        self._committed_s: dict[str, float] = {}  # vehicle id -> when it committed [s]
        self._seen: dict[str, float] = {}
        self._tick = 0
        self.last_table: ReservationTable | None = None  # this tick's reservations
        self.last_order: tuple[str, ...] = ()  # the CAVs in the order they were served

    def reset(self) -> None:
        self._arrival.clear()
        self._committed_s.clear()
        self._seen.clear()
        self._tick = 0
        self.last_table = None
        self.last_order = ()

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        """One tick; ``deadline_s`` is ignored (a tick takes a few milliseconds)."""
        t0 = time.perf_counter()
        ids = snapshot_ids(vehicles)
        cfg, h = self.config, self.horizon
        table = ReservationTable(self.map, vehicles, cfg.buffer_s + cfg.hdv_margin_s)
        self._register(vehicles, t_s, table.follows)
        accel = np.zeros((len(vehicles), h.steps))
        for k, v in enumerate(vehicles):  # humans first: they hold what they will take
            if v.kind != "cav":
                table.reserve(k, constant_speed(v.s_m, v.v_mps), cfg.hdv_margin_s)
        cavs = [k for k, v in enumerate(vehicles) if v.kind == "cav"]
        for k in cavs:
            if ids[k] not in self._committed_s and self._commits(k, vehicles[k], table):
                self._committed_s[ids[k]] = t_s
        # the committed first, in the order they committed; then the order of arrival
        cavs.sort(key=lambda k: (self._committed_s.get(ids[k], np.inf), self._arrival[ids[k]],
                                 ids[k]))  # fmt: skip
        for k in cavs:
            committed = ids[k] in self._committed_s
            track, granted = self._serve(k, vehicles, table, committed)
            if not granted and not committed:
                # refused: it asks again, and its place is when it does
                self._arrival[ids[k]] = max(self._arrival[ids[k]], self._estimate(vehicles[k], t_s))
            table.reserve(k, track)
            accel[k] = horizon_accel(track, vehicles[k].v_mps, h)
        self.last_table, self.last_order = table, tuple(ids[k] for k in cavs)
        self._tick += 1
        return plan_from_accel(self.map, vehicles, t_s, accel, method="fcfs", tick=self._tick,
                               started_s=t0, horizon=h)  # fmt: skip

    # -- the order of arrival -------------------------------------------------------------
    def _register(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, follows: Sequence[Follow]
    ) -> None:
        """Give each newcomer its place: free-flow arrival at the box, never before the
        vehicle ahead of it in its lane; forget ids long gone."""
        cfg = self.config
        new = [k for k, v in enumerate(vehicles) if v.vehicle_id not in self._arrival]
        for k in new:
            self._arrival[vehicles[k].vehicle_id] = self._estimate(vehicles[k], t_s)
        for _ in range(len(new)):  # chains of followers settle in at most this many passes
            for f in follows:
                if f.follower in new:
                    fid, lid = vehicles[f.follower].vehicle_id, vehicles[f.leader].vehicle_id
                    self._arrival[fid] = max(self._arrival[fid], self._arrival[lid] + 1e-3)
        for v in vehicles:
            self._seen[v.vehicle_id] = t_s
        for vid in [vid for vid, seen in self._seen.items() if t_s - seen > cfg.forget_s]:
            del self._seen[vid], self._arrival[vid]
            self._committed_s.pop(vid, None)

    def _estimate(self, v: VehicleSnapshot, t_s: float) -> float:
        """Earliest arrival at the junction box [s, absolute]: free flow to its entry."""
        cfg = self.config
        d = max(self.map.paths[v.path_index].box_entry_s - v.s_m, 0.0)
        v0 = min(max(v.v_mps, 0.0), cfg.v_max_mps)
        return t_s + _free_flow_time(d, v0, cfg.a_max_mps2, cfg.v_max_mps)

    def _commits(self, k: int, v: VehicleSnapshot, table: ReservationTable) -> bool:
        """Inside one of its zones, or too close and fast to stop before the next: it is
        using its grant and cannot give it back (an AIM vehicle in the box holds its
        reservation), so from now on it is served before the order; so is one in the box
        with no zone left, whose track must be in the table before the others ask (the
        zones it has just left stay reserved for the buffer)."""
        ins = [own_in for _, own_in, _, _, _ in table.stretches(k)]
        if any(x <= v.s_m for x in ins):
            return True
        if not ins:  # nothing ahead: done with its zones once in the box, upstream alone
            return v.s_m >= self.map.paths[v.path_index].box_entry_s
        ahead = min(x - v.s_m for x in ins)
        return v.v_mps**2 / (2.0 * self.config.brake_max_mps2) > ahead - self.config.stop_margin_m

    # -- one request ----------------------------------------------------------------------
    def _serve(
        self,
        k: int,
        vehicles: Sequence[VehicleSnapshot],
        table: ReservationTable,
        committed: bool,
    ) -> tuple[Profiles, bool]:
        """The earliest-arriving profile of CAV ``k`` that clears every reservation and
        True; refused, False and, for a vehicle still free to stop, the fallback's
        track, for one committed the candidate that comes closest to clearing (it drives
        on, and holds what it will take)."""
        cfg = self.config
        v = vehicles[k]
        s0, v0 = v.s_m, min(max(v.v_mps, 0.0), cfg.v_max_mps)
        zones = table.zones_against(k)
        own_in, own_out, o_in, o_out = zones
        ahead = [own_in for _, own_in, _, _, _ in table.stretches(k) if own_in > s0]
        times = np.arange(1, round(cfg.span_s / 0.5) + 1) * 0.5
        limit = table.follow_limit(k, s0, times, cfg.follow_gap_m)
        free = free_flow(s0, v0, cfg.a_max_mps2, cfg.v_max_mps)
        if not ahead or admits(free, zones, cfg.buffer_s, times, limit):
            return free, True  # nothing left to reserve, or the earliest arrival is granted
        cands = _candidates(s0, v0, min(ahead) - s0, cfg)
        t_in, t_out = cands.time_at(own_in), cands.time_at(own_out)
        ok = clear_of(t_in, t_out, o_in, o_out, cfg.buffer_s)
        _drop_closing_in(cands, times, limit, ok)
        hits = np.flatnonzero(ok)
        if hits.size:
            return cands.take(int(hits[0])), True
        if committed and own_in.size:
            gap = np.maximum(o_in - t_out, t_in - o_out).min(axis=1)  # worst row's clearance
            return cands.take(int(np.argmax(gap))), False
        return stop_track(self.map, vehicles, k, -cfg.brake_max_mps2, float(limit.min())), False


def _drop_closing_in(cands: Profiles, times: np.ndarray, limit: np.ndarray, ok: np.ndarray) -> None:
    """Clear from ``ok`` (in place) the candidates that would pass ``limit`` [m] (a
    leader's track less the gap) at ``times``, in order and a chunk at a time, until
    the first one that does not."""
    held = np.isfinite(limit)
    if not held.any():
        return
    idx = np.flatnonzero(ok)
    for start in range(0, idx.size, 64):
        chunk = idx[start : start + 64]
        pos = cands.take(chunk).position(times[held])
        bad = np.any(pos > limit[held][None, :] + 1e-6, axis=1)
        ok[chunk[bad]] = False
        if not bad.all():
            return


def _free_flow_time(d_m: float, v0: float, a: float, v_max: float) -> float:
    """Time [s] to cover ``d_m`` accelerating at ``a`` up to ``v_max`` from ``v0``."""
    d_acc = (v_max**2 - v0**2) / (2.0 * a)
    if d_m <= d_acc:
        return (np.sqrt(v0**2 + 2.0 * a * d_m) - v0) / a
    return (v_max - v0) / a + (d_m - d_acc) / v_max


def _candidates(s0: float, v0: float, d: float, cfg: FcfsConfig) -> Profiles:
    """Every candidate profile reaching the first zone entry ``d`` [m] ahead at an arrival
    time of the grid, earliest first and, at equal times, in the families' order.

    Families (segments, each then full acceleration to ``v_max`` through the zones):
    * change speed to ``v_c`` (up at ``a_max``, or down at the comfortable braking, or
      else the hardest) and cruise to the entry, arriving at ``v_c``;
    * cruise, brake to a stop ``run_up_m`` before the entry (closer if it must), wait,
      and roll in from there; for a vehicle already standing this comes first: waiting
      where it stands and going at full acceleration arrives faster than creeping."""
    a, vm = cfg.a_max_mps2, cfg.v_max_mps
    tt = _free_flow_time(d, v0, a, vm) + np.arange(0.0, cfg.span_s, cfg.grid_s)
    v_floor = np.sqrt(2.0 * a * cfg.run_up_m)  # below it a stop and a roll-in arrives faster
    fams: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    with np.errstate(invalid="ignore", divide="ignore"):
        # speed up and cruise (arrivals sooner than at the present speed)
        q = v0 + a * tt
        # from the free-flow arrival on the root is real; at it, rounding may dip below 0
        v_up = q - np.sqrt(np.maximum(q * q - v0 * v0 - 2.0 * a * d, 0.0))
        t1 = (v_up - v0) / a
        ok = (v_up >= v0 - 1e-9) & (v_up <= vm + 1e-9) & (t1 <= tt + 1e-9)
        fams.append(_cruise_family(tt, v_up, a, t1, ok, a, vm))
        for b in (cfg.brake_mps2, cfg.brake_max_mps2):  # slow down and cruise
            q = b * tt - v0
            v_dn = -q + np.sqrt(q * q - v0 * v0 + 2.0 * b * d)
            t1 = (v0 - v_dn) / b
            ok = (v_dn >= v_floor) & (v_dn <= v0 + 1e-9) & (t1 <= tt + 1e-9)
            fams.append(_cruise_family(tt, v_dn, -b, t1, ok, a, vm))
    stop = _stop_family(tt, v0, d, cfg)
    fams = [stop, *fams] if v0 < _STANDING_MPS else [*fams, stop]
    acc = np.concatenate([f[0] for f in fams])
    dur = np.concatenate([f[1] for f in fams])
    ok = np.concatenate([f[2] for f in fams])
    order = np.lexsort((np.repeat(np.arange(len(fams)), tt.size), np.tile(tt, len(fams))))
    order = order[ok[order]]
    return Profiles(s0, v0, np.nan_to_num(acc[order]), np.nan_to_num(dur[order]))


def _cruise_family(
    tt: np.ndarray, v_c: np.ndarray, a1: float, t1: np.ndarray, ok: np.ndarray, a: float, vm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Change speed at ``a1`` for ``t1`` to ``v_c``, cruise until ``tt``, then ``a`` up to
    ``vm``: (accelerations, durations, valid)."""
    k = tt.size
    acc = np.column_stack([np.full(k, a1), np.zeros(k), np.full(k, a), np.zeros(k)])
    dur = np.column_stack([t1, tt - t1, (vm - v_c) / a, np.zeros(k)])
    return acc, dur, ok & np.all(np.isfinite(dur), axis=1)


def _stop_family(
    tt: np.ndarray, v0: float, d: float, cfg: FcfsConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cruise, brake to a stop before the entry ``d`` ahead, wait, roll in so as to
    arrive at ``tt``: (accelerations, durations, valid)."""
    a, vm, k = cfg.a_max_mps2, cfg.v_max_mps, tt.size
    if v0 < _STANDING_MPS:  # wait where it stands, then go
        run, t_cruise, b = d, 0.0, 0.0
    else:
        room = d - cfg.stop_margin_m  # the stop may end no closer to the entry than this
        if v0 * v0 / (2.0 * cfg.brake_max_mps2) > room:
            return np.zeros((k, 4)), np.zeros((k, 4)), np.zeros(k, dtype=bool)
        b = cfg.brake_mps2
        if v0 * v0 / (2.0 * b) <= room:
            run = min(cfg.run_up_m, d - v0 * v0 / (2.0 * b))
            t_cruise = (d - run - v0 * v0 / (2.0 * b)) / v0
        else:
            run, t_cruise = cfg.stop_margin_m, 0.0
            b = v0 * v0 / (2.0 * room)
    t_go = _free_flow_time(run, 0.0, a, vm)
    t_brake = v0 / b if b > 0 else 0.0
    wait = tt - t_cruise - t_brake - t_go
    acc = np.tile([0.0, -b, 0.0, a], (k, 1))
    dur = np.column_stack([np.full(k, t_cruise), np.full(k, t_brake), wait, np.full(k, vm / a)])
    return acc, dur, wait >= -1e-9
