"""Space-time reservations of conflict zones, shared by the reservation baselines.

Both :mod:`solver.baselines.fcfs` and :mod:`solver.baselines.mapf` plan the vehicles
of a tick one after another and let each later one plan around the earlier ones.  What
an earlier vehicle holds is its *track*, a speed profile of piecewise-constant
accelerations (:class:`Profiles`); the windows it occupies a conflict zone in follow
from the track (centre inside the zone's widened stretch, as the APG's constraint and
the simulator's PET measure it).  A human driver's track is its constant-speed
prediction, and its windows are widened by a margin, since nobody can hold it to them.

Times are seconds from the tick; arc lengths are metres along each vehicle's own path.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.baselines import conflict_view
from solver.fallback import CLEAR_SPEED_MPS, stop_before_next_zone
from solver.geometry import IntersectionMap
from solver.model import Horizon
from solver.planning import VehicleSnapshot

__all__ = [
    "Follow",
    "Profiles",
    "ReservationTable",
    "admits",
    "clear_of",
    "constant_speed",
    "follow_pairs",
    "free_flow",
    "horizon_accel",
    "stop_track",
]


class Profiles:
    """K speed profiles from the same start ``(s0, v0)``: segment ``k`` of profile ``p``
    holds ``acc[p, k]`` [m/s^2] for ``dur[p, k]`` [s]; after the last segment each
    profile cruises at the speed it ended with.  Arrays are (K, S); the caller keeps
    every speed non-negative (a segment never brakes past a standstill)."""

    def __init__(self, s0_m: float, v0_mps: float, acc: np.ndarray, dur: np.ndarray) -> None:
        acc = np.atleast_2d(np.asarray(acc, dtype=float))
        dur = np.maximum(np.atleast_2d(np.asarray(dur, dtype=float)), 0.0)
        k = acc.shape[0]
        zero = np.zeros((k, 1))
        self.acc = np.concatenate([acc, zero], axis=1)  # (K, S+1): the final cruise's is 0
        self.tau = np.concatenate([zero, np.cumsum(dur, axis=1)], axis=1)  # starts (K, S+1)
        self.v = np.maximum(v0_mps + np.concatenate([zero, np.cumsum(acc * dur, axis=1)], 1), 0)
        step = self.v[:, :-1] * dur + 0.5 * acc * dur**2
        self.x = s0_m + np.concatenate([zero, np.cumsum(step, axis=1)], axis=1)
        self.s0_m = float(s0_m)

    def __len__(self) -> int:
        return int(self.acc.shape[0])

    def take(self, rows: int | np.ndarray) -> Profiles:
        """The profiles ``rows`` (an index, or an index array) alone."""
        pick = np.atleast_1d(np.asarray(rows, dtype=np.intp))
        out = object.__new__(Profiles)
        out.acc, out.tau, out.v, out.x = (a[pick] for a in (self.acc, self.tau, self.v, self.x))
        out.s0_m = self.s0_m
        return out

    def _at(self, seg: np.ndarray) -> tuple[np.ndarray, ...]:
        """(acceleration, start time, start speed, start position) of segments (K, M)."""
        rows = np.arange(len(self))[:, None]
        return self.acc[rows, seg], self.tau[rows, seg], self.v[rows, seg], self.x[rows, seg]

    def _in_time(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per time (M,) >= 0: the segment's acceleration, speed and position at its start,
        and the time since its start, each (K, M); the final cruise is segment S."""
        t = np.asarray(t_s, dtype=float)
        seg = np.sum(t[None, :, None] >= self.tau[:, None, 1:], axis=2)
        a, tau, v, x = self._at(seg)
        return a, v, x, t[None, :] - tau

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """Arc length [m] (K, M) at times ``t_s`` (M,) >= 0."""
        a, v, x, dt = self._in_time(t_s)
        return x + v * dt + 0.5 * a * dt**2

    def speed(self, t_s: np.ndarray) -> np.ndarray:
        """Speed [m/s] (K, M) at times ``t_s`` (M,) >= 0."""
        a, v, _, dt = self._in_time(t_s)
        return np.maximum(v + a * dt, 0.0)

    def time_at(self, x_m: np.ndarray) -> np.ndarray:
        """First time [s] (K, R) each profile reaches each arc length ``x_m`` (R,):
        -inf for a point already behind the start, inf for one never reached."""
        x = np.asarray(x_m, dtype=float)
        # the first segment that ends at or beyond x (a standstill ends where it began);
        # the final cruise never ends
        seg = np.sum(x[None, :, None] > self.x[:, None, 1:], axis=2)
        a, tau, v, x0 = self._at(seg)
        dx = x[None, :] - x0
        # dx / v overflows to inf for a near-standstill: inf is the answer (never reached)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            root = np.sqrt(np.maximum(v * v + 2.0 * a * dx, 0.0))
            dt = np.where(np.abs(a) > 1e-12, (root - v) / np.where(a == 0, 1.0, a), dx / v)
        t = tau + np.where(dx <= 0, 0.0, dt)
        t = np.where(np.isnan(t), np.inf, t)  # a standstill that never moves on
        return np.where(x[None, :] < self.s0_m, -np.inf, t)


def constant_speed(s0_m: float, v0_mps: float) -> Profiles:
    """The prediction an RSU can make of a human driver: it keeps its speed."""
    return Profiles(s0_m, max(v0_mps, 0.0), np.zeros((1, 1)), np.zeros((1, 1)))


def free_flow(s0_m: float, v0_mps: float, a_max_mps2: float, v_max_mps: float) -> Profiles:
    """Unhindered: full acceleration to ``v_max_mps`` (a speeder slows to it as fast)."""
    a = a_max_mps2 if v0_mps <= v_max_mps else -a_max_mps2
    dur = abs(v_max_mps - v0_mps) / a_max_mps2
    return Profiles(s0_m, v0_mps, np.array([[a]]), np.array([[dur]]))


def stop_track(
    imap: IntersectionMap,
    vehicles: Sequence[VehicleSnapshot],
    row: int,
    a_min_mps2: float,
    hold_m: float = np.inf,
) -> Profiles:
    """The track of a CAV left without a grant: the RSU's fallback, brake to stop before
    the next zone or, committed to it, clear it (up to ``CLEAR_SPEED_MPS``, then at that
    speed: :func:`solver.fallback.stop_before_next_zone`), but stop by ``hold_m`` [m]
    when its lane's leader leaves it less room than that."""
    fb = stop_before_next_zone(
        imap,
        [v.path_index for v in vehicles],
        [v.s_m for v in vehicles],
        [v.v_mps for v in vehicles],
        a_min_mps2=a_min_mps2,
    )
    s0, v0 = vehicles[row].s_m, max(vehicles[row].v_mps, 0.0)
    a = float(fb.accel[row])
    if hold_m < float(fb.stop_at_m[row]):  # the leader stands before the zone's stop point
        room = hold_m - s0
        a = max(-(v0 * v0) / (2.0 * room), a_min_mps2) if room > 0.05 else a_min_mps2
    dur = v0 / -a if a < 0 else max(CLEAR_SPEED_MPS - v0, 0.0) / a if a > 0 else 0.0
    return Profiles(s0, v0, np.array([[a]]), np.array([[dur]]))


def horizon_accel(
    track: Profiles, v0_mps: float, horizon: Horizon, tick_s: float = 0.1
) -> np.ndarray:
    """The track as the plan's per-step accelerations (T,).  The first step carries the
    track's mean acceleration over the next tick (``tick_s``), which is all a vehicle
    executes of it before the next plan: a mean over the whole first step would let it
    run ahead of or behind the windows it was granted, by a little every tick.  The
    later steps bring the rolled-out speed back onto the track's at each step end.  All
    from the vehicle's measured speed, so a track planned from a clipped speed still
    tells a speeder to slow down."""
    v = track.speed(np.concatenate([[tick_s], horizon.tau_end]))[0]
    a0 = (v[0] - v0_mps) / tick_s
    v_first = max(v0_mps + a0 * horizon.dt_s, 0.0)  # where the first step leaves the plan
    return np.concatenate([[a0], np.diff(np.concatenate([[v_first], v[2:]])) / horizon.dt_s])


@dataclass(frozen=True)
class Follow:
    """``follower`` and ``leader`` (rows of the tick) share a lane: coordinate
    ``c = s - off`` is common to both; the relation holds while the leader's ``c`` lies in
    ``[lo, hi]`` (ConflictTable's follow rows)."""

    follower: int
    leader: int
    off_follower_m: float
    off_leader_m: float
    lo_m: float
    hi_m: float


def follow_pairs(imap: IntersectionMap, vehicles: Sequence[VehicleSnapshot]) -> list[Follow]:
    """Every pair on a shared lane, the one ahead on the shared coordinate leading
    (ties to the lower row)."""
    ct = imap.conflicts
    out: list[Follow] = []
    for i, vi in enumerate(vehicles):
        for j in range(i + 1, len(vehicles)):
            vj = vehicles[j]
            for f in ct.follows_for(vi.path_index, vj.path_index):
                oi, oj = float(ct.follow_a_off[f]), float(ct.follow_b_off[f])
                lo, hi = float(ct.follow_lo[f]), float(ct.follow_hi[f])
                if vi.s_m - oi >= vj.s_m - oj:
                    out.append(Follow(j, i, oj, oi, lo, hi))
                else:
                    out.append(Follow(i, j, oi, oj, lo, hi))
    return out


def clear_of(
    t_in: np.ndarray, t_out: np.ndarray, o_in: np.ndarray, o_out: np.ndarray, buffer_s: float
) -> np.ndarray:
    """Whether windows ``[t_in, t_out]`` (..., R) keep ``buffer_s`` from the reserved
    ``[o_in, o_out]`` (R,) on every row: all over the last axis."""
    return np.all((t_out + buffer_s <= o_in) | (o_out + buffer_s <= t_in), axis=-1)


def admits(
    track: Profiles,
    zones: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    buffer_s: float,
    times_s: np.ndarray,
    limit_m: np.ndarray,
) -> bool:
    """Whether a single ``track`` keeps ``buffer_s`` from every reserved window of
    ``zones`` (:meth:`ReservationTable.zones_against`) and stays within ``limit_m`` at
    ``times_s`` (:meth:`ReservationTable.follow_limit`)."""
    own_in, own_out, o_in, o_out = zones
    if (
        own_in.size
        and not clear_of(track.time_at(own_in), track.time_at(own_out), o_in, o_out, buffer_s).all()
    ):
        return False
    return bool(np.all(track.position(times_s)[0] <= limit_m + 1e-9))


class ReservationTable:
    """What the vehicles planned so far this tick hold: a track per row of the tick and
    the margin [s] its zone windows are widened by (0 for a controlled vehicle).

    Built per tick from the snapshot: the zone pairs whose reservations still hold
    (:func:`solver.baselines.conflict_view` with ``keep_s``: kept that long after the
    first of two has left) and the lane relations (:func:`follow_pairs`)."""

    def __init__(
        self, imap: IntersectionMap, vehicles: Sequence[VehicleSnapshot], keep_s: float
    ) -> None:
        self.pairs = tuple(conflict_view(imap, vehicles, keep_s))
        self.follows = tuple(follow_pairs(imap, vehicles))
        self._s = [v.s_m for v in vehicles]
        self._tracks: dict[int, tuple[Profiles, float]] = {}

    def reserve(self, row: int, track: Profiles, margin_s: float = 0.0) -> None:
        self._tracks[row] = (track, float(margin_s))

    def track(self, row: int) -> Profiles:
        return self._tracks[row][0]

    def window(self, row: int, in_m: float, out_m: float) -> tuple[float, float]:
        """When ``row``'s track has its centre in ``[in_m, out_m]`` of its own path [s],
        widened by its margin: (-inf, .) already inside, (inf, inf) never there; a zone
        already left ends when it was left, dated at the present speed (no earlier than
        it was, for a vehicle that has been speeding up)."""
        track, margin = self._tracks[row]
        t_in, t_out = (float(t) for t in track.time_at(np.array([in_m, out_m]))[0])
        if t_out == -np.inf:
            t_out = -(track.s0_m - out_m) / max(float(track.v[0, 0]), 0.5)
        return t_in - margin, t_out + margin

    def stretches(self, row: int) -> list[tuple[int, float, float, float, float]]:
        """The zones ``row`` has still to clear: (other row, own in, own out, other's
        in, other's out) [m]."""
        out = []
        for p in self.pairs:
            if p.i == row and self._s[row] < p.i_out:
                out.append((p.j, p.i_in, p.i_out, p.j_in, p.j_out))
            elif p.j == row and self._s[row] < p.j_out:
                out.append((p.i, p.j_in, p.j_out, p.i_in, p.i_out))
        return out

    def zones_against(self, row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``row``'s open zones shared with a vehicle already holding a track: its own
        stretch ``[in, out]`` [m] and the holder's window ``[t_in, t_out]`` [s], each (R,)."""
        rows = [
            (own_in, own_out, *self.window(other, o_in, o_out))
            for other, own_in, own_out, o_in, o_out in self.stretches(row)
            if other in self._tracks
        ]
        arr = np.array(rows, dtype=float).reshape(-1, 4)
        return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]

    def follow_limit(self, row: int, s_m: float, times_s: np.ndarray, gap_m: float) -> np.ndarray:
        """The farthest ``row`` may be [m of its path] at each of ``times_s`` (M,) behind
        the leaders already holding a track: ``gap_m`` behind each leader's track while the
        shared lane holds (inf elsewhere).  A follower already closer keeps at least the gap
        it has (a merge can leave it short; that is no reason to find no plan)."""
        limit = np.full(np.shape(times_s), np.inf)
        for f in self.follows:
            if f.follower != row or f.leader not in self._tracks:
                continue
            leader = self.track(f.leader)
            c_lead = leader.position(np.asarray(times_s))[0] - f.off_leader_m
            gap_now = leader.s0_m - f.off_leader_m - (s_m - f.off_follower_m)
            gap = max(min(gap_m, gap_now), 0.0)
            held = (c_lead >= f.lo_m) & (c_lead <= f.hi_m)
            limit = np.minimum(limit, np.where(held, c_lead - gap + f.off_follower_m, np.inf))
        return limit
