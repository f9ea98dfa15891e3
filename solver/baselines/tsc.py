"""Temporal safety constraints (TSC) on conflict-zone occupancy.

Source: the APG paper's section 5.3 baseline "TSCs", its reference
``arfvidsson2024towards``: K. M. Arfvidsson, F. J. Jiang, K. H. Johansson and
J. Mårtensson, "Towards safe autonomous intersection management: temporal logic-based
safety filters for vehicle coordination" (2024, arXiv:2408.14870).  There the
intersection's rules are a temporal-logic specification (no two vehicles in a conflict
zone at once; yield to the vehicles of higher priority), reachability analysis turns it
into a safe time-state corridor per vehicle (when it may enter and must have left each
zone), and safe driving limits keep every vehicle inside its corridor.

What this version keeps: the specification — for every pair of vehicles sharing a
conflict zone, their occupancy intervals of that zone (the time the centre spends in
the zone's widened stretch of its path) must not overlap, with a margin ``margin_s`` —
a priority order per pair, and corridors computed vehicle after vehicle in that order,
each vehicle entering a zone only after the intervals before it there have ended; and
the safety filter's idea of a corridor: until its window opens a vehicle stays able to
stop before its next zone.

What it simplifies, and why:

* **Reachability.**  The vehicles are double integrators along their paths, so the
  corridor needs no Hamilton-Jacobi grid.  Each CAV's plan is the fastest profile of a
  one-parameter family that meets its constraints: drive free (``a_max`` up to
  ``v_max``) but no faster than lets it stop at ``hold_decel_mps2`` at a hold point
  (just before its next zone, or behind where its real leader will stand) until a
  release time ``t_r``, then drive free again.  A later release is pointwise behind an
  earlier one, so the earliest feasible release is the fastest profile; entry and exit
  times are in closed form and the release comes from a vectorised multisection.  When
  no release meets the constraints (a leader braking, a predecessor standing in the
  zone), the hold point moves to where the hardest braking (``a_min``) stops it now.
  The hold brakes at 2 m/s^2, not at ``a_min``: the vehicles re-plan every 0.1 s on
  predictions, and a corridor planned at the braking limit has no room for them to be
  wrong.
* **Priority.**  A CAV pair's order is fixed when the pair is first seen, by who is
  estimated to arrive first at the zone in free flow, and kept while both are in view,
  except that a vehicle inside a zone, or too close to stop before it at ``a_min``,
  goes before one that is neither.  CAVs are processed in that order, their same-lane
  leaders first; an order cycle is broken for the one that would arrive earliest.
* **HDVs** are not commanded.  The RSU predicts them at constant speed (a standing HDV
  never arrives; one standing inside a zone never leaves it) and widens their
  intervals for uncertainty by ``hdv_widen_s + hdv_widen_share * t`` at both ends.  An
  HDV keeps no order, so the pair is decided afresh every tick: the CAV goes first only
  if its own plan leaves the zone ``margin_s`` before the HDV's widened entry, and
  yields otherwise, or once the HDV is inside the zone or too close to stop.
* **Lanes.**  A CAV keeps the APG's following gap (car length + 2 m, or the present gap
  if smaller) behind its real leader's plan (a CAV) or prediction (an HDV).

Connected HDVs are advised like CAVs.  Plan rows carry each 0.5 s step's mean
acceleration of the profile; HDV rows are the constant-speed prediction (0).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.baselines import ZonePair, conflict_view, plan_from_accel
from solver.baselines._occupancy import LaneLinks, lane_links
from solver.geometry import IntersectionMap
from solver.model import Horizon
from solver.planning import Plan, VehicleSnapshot, snapshot_ids
from solver.problem import Params

__all__ = ["TscParams", "TscPlanner"]

_BIG_S = 1000.0  # a finite hold longer than any case [s]


@dataclass(frozen=True)
class TscParams:
    """The constraint's margin, the HDV prediction's widening and the hold profile."""

    margin_s: float = 0.5  # between two occupancy intervals of one zone [s]
    hdv_widen_s: float = 0.5  # fixed widening of an HDV's interval at both ends [s]
    hdv_widen_share: float = 0.2  # ... plus this share of the predicted time
    hold_decel_mps2: float = 2.0  # the braking a held vehicle keeps in hand [m/s^2]
    hold_margin_m: float = 0.5  # a held vehicle stops this far before its zone [m]
    follow_lookahead_s: float = 12.0  # the following gap is checked this far ahead [s]
    follow_dt_s: float = 0.1  # ... every this often [s]

    def __post_init__(self) -> None:
        if min(self.margin_s, self.hdv_widen_s, self.hdv_widen_share, self.hold_margin_m) < 0:
            raise ValueError("margins and widening must be non-negative")
        if min(self.hold_decel_mps2, self.follow_lookahead_s, self.follow_dt_s) <= 0:
            raise ValueError("hold deceleration, follow look-ahead and its step must be > 0")


def _ramp(v_start: np.ndarray, v_max: float, a_max: float, a_min: float) -> tuple[np.ndarray, ...]:
    """Driving free from ``v_start``: (rate [m/s^2], time [s] and distance [m] to v_max)."""
    rate = np.where(v_start <= v_max, a_max, a_min)
    t_ramp = (v_max - v_start) / rate
    return rate, t_ramp, 0.5 * (v_start + v_max) * t_ramp


def _ramp_at(
    v_start: np.ndarray, rate: np.ndarray, t_ramp: np.ndarray, v_max: float, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] and speed [m/s] ``tau`` [s] into a free drive."""
    tr = np.minimum(tau, t_ramp)
    return v_start * tr + 0.5 * rate * tr**2 + v_max * (tau - tr), v_start + rate * tr


def _ramp_time(
    v_start: np.ndarray,
    rate: np.ndarray,
    t_ramp: np.ndarray,
    d_ramp: np.ndarray,
    v_max: float,
    dx: np.ndarray,
) -> np.ndarray:
    """Time [s] a free drive takes to cover ``dx`` >= 0 [m]."""
    disc = np.maximum(v_start**2 + 2.0 * rate * dx, 0.0)
    return np.asarray(
        np.where(dx <= d_ramp, (np.sqrt(disc) - v_start) / rate, t_ramp + (dx - d_ramp) / v_max)
    )


class _Profiles:
    """Drive free but stay able to stop at ``hold_m`` until ``t_r`` [s], then free again:
    one profile per entry of ``t_r``.  The held part H brakes along the envelope
    v = sqrt(2 b (hold - s)) once it meets it (at once, and harder, up to ``-a_min``,
    when already past it) and stands at the hold point."""

    def __init__(
        self,
        s0: float,
        v0: float,
        hold_m: float,
        t_r: np.ndarray,
        prm: Params,
        hold_decel_mps2: float,
    ) -> None:
        self.s0, self.v_max = s0, prm.v_max_mps
        self.a_max, self.a_min = prm.a_max_mps2, prm.a_min_mps2
        v0 = max(v0, 0.0)
        self.v0 = np.array(v0)
        self.rate0, self.t0r, self.d0r = _ramp(self.v0, self.v_max, self.a_max, self.a_min)
        room = hold_m - s0
        b = hold_decel_mps2
        if not math.isfinite(hold_m):  # never held: free throughout
            self.t_m = self.s_m = self.t_p = self.s_p = math.inf
            self.v_m, self.b = 0.0, b
        elif room <= 0.0 or v0 * v0 > 2.0 * b * room:  # brake now, as hard as needed
            self.t_m, self.s_m, self.v_m = 0.0, s0, v0
            self.b = -self.a_min if room <= 0.0 else min(v0 * v0 / (2.0 * room), -self.a_min)
        else:  # meet the envelope while speeding up, or at top speed
            self.b = b
            s_meet = hold_m - self.v_max**2 / (2.0 * b)
            den = 2.0 * (float(self.rate0) + b)
            if den != 0.0:
                s_ramp = (2.0 * b * hold_m - v0 * v0 + 2.0 * float(self.rate0) * s0) / den
                if s0 <= s_ramp <= s0 + float(self.d0r):
                    s_meet = s_ramp
            self.s_m = max(s_meet, s0)
            self.t_m = float(self._free_time(np.array(self.s_m - s0)))
            self.v_m = math.sqrt(max(2.0 * b * (hold_m - self.s_m), 0.0))
        if math.isfinite(self.t_m):
            self.t_p = self.t_m + self.v_m / self.b
            self.s_p = self.s_m + self.v_m**2 / (2.0 * self.b)
        self.t_r = np.asarray(t_r, dtype=float)
        self.s_r, self.v_r = self._held(self.t_r)
        self.rate_r, self.t_rr, self.d_rr = _ramp(self.v_r, self.v_max, self.a_max, self.a_min)

    def _free_time(self, dx: np.ndarray) -> np.ndarray:
        return _ramp_time(self.v0, self.rate0, self.t0r, self.d0r, self.v_max, dx)

    def _held(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and speed [m/s] of the held trajectory H at times ``t``."""
        ds, v_free = _ramp_at(self.v0, self.rate0, self.t0r, self.v_max, t)
        if not math.isfinite(self.t_m):
            return self.s0 + ds, v_free
        tau = np.clip(t - self.t_m, 0.0, self.t_p - self.t_m)
        s_brake = self.s_m + self.v_m * tau - 0.5 * self.b * tau**2
        v_brake = self.v_m - self.b * tau
        early = t <= self.t_m
        return np.where(early, self.s0 + ds, s_brake), np.where(early, v_free, v_brake)

    def time_to(self, x_m: np.ndarray) -> np.ndarray:
        """When each profile's centre reaches each of ``x_m`` [m]: (profiles, points) [s],
        0 for a point already passed, inf for one never reached."""
        x = np.asarray(x_m, dtype=float).reshape(1, -1)
        dx = np.maximum(x - self.s0, 0.0)
        t_held = self._free_time(dx)
        if math.isfinite(self.t_m):
            disc = np.maximum(self.v_m**2 - 2.0 * self.b * (x - self.s_m), 0.0)
            t_brake = self.t_m + (self.v_m - np.sqrt(disc)) / self.b
            t_held = np.where(x <= self.s_m, t_held, np.where(x <= self.s_p, t_brake, math.inf))
        rest = np.maximum(x - self.s_r[:, None], 0.0)
        after = self.t_r[:, None] + _ramp_time(self.v_r[:, None], self.rate_r[:, None],
                                               self.t_rr[:, None], self.d_rr[:, None],
                                               self.v_max, rest)  # fmt: skip
        return np.asarray(np.where(x <= self.s_r[:, None], t_held, after))

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions [m] and speeds [m/s] of every profile (rows) at times ``t_s`` (columns)."""
        t = np.asarray(t_s, dtype=float)[None, :]
        tr = self.t_r[:, None]
        s_h, v_h = self._held(t)
        u = np.clip(t - tr, 0.0, None)  # time since the release
        ds, v_go = _ramp_at(self.v_r[:, None], self.rate_r[:, None], self.t_rr[:, None],
                            self.v_max, u)  # fmt: skip
        held = t <= tr
        return np.where(held, s_h, self.s_r[:, None] + ds), np.where(held, v_h, v_go)


@dataclass(frozen=True)
class _Leader:
    """A real leader's planned or predicted positions on the follow grid."""

    link: int  # row of the tick's LaneLinks
    s_m: np.ndarray  # (K,)
    min_gap_m: float


class TscPlanner:
    """Temporal safety constraints behind the APG's ``Planner`` protocol; remembers the
    order of every CAV pair across ticks, keyed by vehicle id (:attr:`orders`)."""

    def __init__(
        self,
        imap: IntersectionMap,
        tsc: TscParams | None = None,
        *,
        horizon: Horizon | None = None,
        params: Params | None = None,
    ) -> None:
        self.map = imap
        self.tsc = tsc or TscParams()
        self.horizon = horizon or Horizon()
        self.params = params or Params()
        self._first: dict[tuple[str, str], str] = {}
        self._tick = 0

    def reset(self) -> None:
        self._first.clear()
        self._tick = 0

    @property
    def orders(self) -> dict[tuple[str, str], str]:
        """For each CAV pair in view (ids sorted), the id of the one that goes first."""
        return dict(self._first)

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        """Corridors vehicle after vehicle in priority order (``deadline_s`` is ignored:
        a tick costs a few milliseconds)."""
        started = time.perf_counter()
        snapshot_ids(vehicles)  # refuses a repeated id
        accel = _Tick(self, vehicles).solve()
        plan = plan_from_accel(
            self.map,
            vehicles,
            t_s,
            accel,
            method="tsc",
            tick=self._tick,
            started_s=started,
            horizon=self.horizon,
            params=self.params,
        )
        self._tick += 1
        return plan


class _Tick:
    """One tick's corridors; fixes new pair orders in the planner's memory."""

    def __init__(self, planner: TscPlanner, vehicles: Sequence[VehicleSnapshot]) -> None:
        self.pl = planner
        self.prm, self.tsc = planner.params, planner.tsc
        self.n = len(vehicles)
        self.ids = [v.vehicle_id for v in vehicles]
        self.s = np.array([v.s_m for v in vehicles], dtype=float)
        self.v = np.maximum(np.array([v.v_mps for v in vehicles], dtype=float), 0.0)
        self.driven = [v.kind != "hdv" for v in vehicles]
        self.pairs: list[ZonePair] = conflict_view(planner.map, vehicles)
        self.lanes: LaneLinks = lane_links(planner.map, vehicles)
        steps = round(self.tsc.follow_lookahead_s / self.tsc.follow_dt_s)
        self.grid = np.arange(1, steps + 1) * self.tsc.follow_dt_s
        self._free = {k: self._profiles(k, math.inf, np.zeros(1))
                      for k in range(self.n) if self.driven[k]}  # fmt: skip
        self.chosen: dict[int, _Profiles] = {}  # the profile of each planned CAV
        # occupancy interval [s] of each side of each pair once planned: (pair, row)
        self.interval: dict[tuple[int, int], tuple[float, float]] = {}
        present = set(self.ids)
        planner._first = {
            k: f for k, f in planner._first.items() if k[0] in present and k[1] in present
        }

    # -- predictions ---------------------------------------------------------------
    def _profiles(self, k: int, hold_m: float, t_r: np.ndarray) -> _Profiles:
        return _Profiles(float(self.s[k]), float(self.v[k]), hold_m, t_r, self.prm,
                         self.tsc.hold_decel_mps2)  # fmt: skip

    def _free_eta(self, k: int, x_m: np.ndarray) -> list[float]:
        """When CAV ``k`` would reach each of ``x_m`` [s] in free flow; for one already
        passed, minus how far past [m] (the deeper one ranks first)."""
        if x_m.size == 0:
            return []
        t = self._free[k].time_to(x_m)[0]
        return np.where(x_m > self.s[k], t, x_m - self.s[k]).tolist()

    def _hdv_interval(self, k: int, x_in: float, x_out: float) -> tuple[float, float]:
        """An HDV's widened occupancy interval [s] of the stretch [x_in, x_out] at constant
        speed (a standing HDV never arrives, and one standing inside never leaves)."""
        v = float(self.v[k])

        def at_speed(x_m: float) -> float:
            d = x_m - float(self.s[k])
            return 0.0 if d <= 0.0 else (d / v if v > 0.0 else math.inf)

        t_in, t_out = at_speed(x_in), at_speed(x_out)
        w, share = self.tsc.hdv_widen_s, self.tsc.hdv_widen_share
        early = 0.0 if self.s[k] >= x_in else max(t_in - w - share * t_in, 0.0)
        return early, t_out + w + share * t_out

    def _committed(self, k: int, x_in: float) -> bool:
        """Inside the stretch already, or too fast to stop before it at ``a_min``."""
        room = x_in - float(self.s[k])
        return room <= 0.0 or float(self.v[k]) ** 2 > 2.0 * -self.prm.a_min_mps2 * room

    @staticmethod
    def _side(p: ZonePair, k: int) -> tuple[int, float, float]:
        """(other row, k's entry [m], k's exit [m]) of pair ``p`` seen from row ``k``."""
        return (p.j, p.i_in, p.i_out) if p.i == k else (p.i, p.j_in, p.j_out)

    # -- priority ------------------------------------------------------------------
    def _key(self, a: int, b: int) -> tuple[str, str]:
        x, y = self.ids[a], self.ids[b]
        return (x, y) if x < y else (y, x)

    def _orders(self) -> list[int]:
        """Fix the order of every CAV pair; the CAVs in processing order."""
        first = self.pl._first
        by_pair: dict[tuple[int, int], list[ZonePair]] = {}
        for p in self.pairs:
            if self.driven[p.i] and self.driven[p.j]:
                by_pair.setdefault((p.i, p.j), []).append(p)
        for (i, j), zones in by_pair.items():
            key = self._key(i, j)
            if key not in first:
                etas = zip(
                    self._free_eta(i, np.array([z.i_in for z in zones])),
                    self._free_eta(j, np.array([z.j_in for z in zones])),
                    strict=True,
                )
                e_i, e_j = min(etas, key=min)
                first[key] = self.ids[i] if (e_i, i) <= (e_j, j) else self.ids[j]
            lead = i if first[key] == self.ids[i] else j
            lag = j if lead == i else i
            for z in zones:
                if self._committed(lag, self._side(z, lag)[1]) and not self._committed(
                    lead, self._side(z, lead)[1]
                ):
                    first[key] = self.ids[lag]  # it can no longer wait: it goes first
                    break
        eta: dict[int, float] = {}  # each CAV's earliest free-flow arrival at a zone [s]
        for k in self._free:
            ahead = [self._side(p, k)[1] for p in self.pairs if k in (p.i, p.j)]
            eta[k] = min(self._free_eta(k, np.array(ahead)), default=math.inf)
        lane_pred: dict[int, set[int]] = {k: set() for k in range(self.n)}
        on = self.lanes.active(self.s[self.lanes.leader])
        for f, ld in zip(self.lanes.follower[on], self.lanes.leader[on], strict=True):
            if self.driven[int(f)] and self.driven[int(ld)]:
                lane_pred[int(f)].add(int(ld))
        partners: dict[int, set[int]] = {k: set() for k in range(self.n)}
        for i, j in by_pair:
            partners[i].add(j)
            partners[j].add(i)

        def waits_on(k: int) -> set[int]:
            return {o for o in partners[k] if first[self._key(k, o)] == self.ids[o]}

        remaining = {k for k in range(self.n) if self.driven[k]}
        order: list[int] = []
        while remaining:
            ready = [q for q in remaining if not (lane_pred[q] | waits_on(q)) & remaining]
            if ready:
                k = min(ready, key=lambda q: (eta[q], q))
            else:  # an order cycle: the earliest arrival goes before the rest
                cand = [q for q in remaining if not lane_pred[q] & remaining] or list(remaining)
                k = min(cand, key=lambda q: (eta[q], q))
                for o in waits_on(k) & remaining:
                    first[self._key(k, o)] = self.ids[k]
            order.append(k)
            remaining.discard(k)
        return order

    # -- one vehicle's corridor ----------------------------------------------------
    def _leaders(self, k: int) -> list[_Leader]:
        """Real leaders of ``k``: their planned (CAV) or predicted (HDV) positions."""
        ln = self.lanes
        gap_now = ln.gap_m(self.s[ln.follower], self.s[ln.leader], self.pl.map.vehicle_length_m)
        out = []
        for r in np.flatnonzero(ln.follower == k):
            ld = int(ln.leader[r])
            if ld in self.chosen:
                s_l = self.chosen[ld].at(self.grid)[0][0]
            else:  # an HDV (or a CAV of a broken cycle): constant speed
                s_l = self.s[ld] + self.v[ld] * self.grid
            need = min(self.prm.follow_gap_m, float(gap_now[r])) - 1e-6
            out.append(_Leader(int(r), s_l, need))
        return out

    def _hold_point(self, k: int, leaders: list[_Leader]) -> float:
        """Where ``k`` would stand [m]: before its next zone, or behind where a real leader
        stands at the end of the look-ahead."""
        entries = [self._side(p, k)[1] for p in self.pairs if k in (p.i, p.j)]
        ahead = [x_in for x_in in entries if x_in > self.s[k]]
        hold = min(ahead, default=math.inf) - self.tsc.hold_margin_m
        ln = self.lanes
        for ld in leaders:
            r = ld.link
            c_end = float(ld.s_m[-1] - ln.off_leader_m[r])
            if ln.lo_m[r] <= c_end <= ln.hi_m[r]:
                behind = c_end - self.pl.map.vehicle_length_m - ld.min_gap_m
                hold = min(hold, behind + float(ln.off_follower_m[r]))
        return hold

    def _feasible(
        self,
        prof: _Profiles,
        entries: list[tuple[float, float]],
        leaders: list[_Leader],
    ) -> np.ndarray:
        ok = np.ones(prof.t_r.shape, dtype=bool)
        if entries:
            x_in, t_earliest = np.array(entries).T
            ok &= np.all(prof.time_to(x_in) >= t_earliest - 1e-9, axis=1)
        if leaders:
            s_f, _ = prof.at(self.grid)
            ln = self.lanes
            for ld in leaders:
                r = ld.link
                c_l = ld.s_m - ln.off_leader_m[r]
                on = (c_l >= ln.lo_m[r]) & (c_l <= ln.hi_m[r])
                gap = c_l[None, :] - (s_f - ln.off_follower_m[r]) - self.pl.map.vehicle_length_m
                ok &= np.all((gap >= ld.min_gap_m) | ~on[None, :], axis=1)
        return ok

    def _fastest(
        self, k: int, entries: list[tuple[float, float]], leaders: list[_Leader]
    ) -> _Profiles:
        """The earliest feasible release from the hold point, else from the hardest stop."""
        if self._feasible(self._free[k], entries, leaders)[0]:
            return self._free[k]
        hardest = float(self.s[k] + self.v[k] ** 2 / (2.0 * -self.prm.a_min_mps2))
        # held until the last entry constraint opens, a vehicle meets them all
        finite = [t for _, t in entries if math.isfinite(t)]
        brackets = ([max(finite) + 1e-6] if finite else []) + [_BIG_S]
        for hold in (self._hold_point(k, leaders), hardest):
            if not math.isfinite(hold):
                continue
            ok_hi = self._feasible(self._profiles(k, hold, np.array(brackets)), entries, leaders)
            if ok_hi.any():
                lo, hi = 0.0, brackets[int(np.argmax(ok_hi))]
                for _ in range(3):
                    cand = np.linspace(lo, hi, 65)
                    ok = self._feasible(self._profiles(k, hold, cand), entries, leaders)
                    j = int(np.argmax(ok))  # the first feasible one (the last one is)
                    lo, hi = float(cand[max(j - 1, 0)]), float(cand[j])
                return self._profiles(k, hold, np.array([hi]))
            standing = self._profiles(k, hold, np.array([math.inf]))
            if self._feasible(standing, entries, leaders)[0]:
                return standing
        return self._profiles(k, hardest, np.array([math.inf]))  # no corridor: brake hard

    def _plan_one(self, k: int) -> None:
        """Choose ``k``'s profile against the intervals before it; record its own."""
        tsc = self.tsc
        leaders = self._leaders(k)
        mine = [(idx, p) for idx, p in enumerate(self.pairs) if k in (p.i, p.j)]
        yields: set[int] = set()  # the HDVs k yields to this tick
        while True:
            entries: list[tuple[float, float]] = []  # (entry [m], earliest time [s])
            deadlines: list[tuple[float, float, int]] = []  # (exit [m], latest [s], HDV)
            for idx, p in mine:
                o, x_in, x_out = self._side(p, k)
                _, o_in, o_out = self._side(p, o)
                if self.driven[o]:
                    if self.pl._first[self._key(k, o)] != self.ids[k] and self.s[k] < x_in:
                        entries.append((x_in, self.interval[(idx, o)][1] + tsc.margin_s))
                    continue
                if self._committed(k, x_in):
                    continue  # it can only go on
                h_in, h_out = self._hdv_interval(o, o_in, o_out)
                if o in yields or self._committed(o, o_in):
                    entries.append((x_in, h_out + tsc.margin_s))
                else:
                    deadlines.append((x_out, h_in - tsc.margin_s, o))
            prof = self._fastest(k, entries, leaders)
            if not deadlines:
                break
            exits, latest, hdv = (np.array(col) for col in zip(*deadlines, strict=True))
            late = {int(o) for o in hdv[prof.time_to(exits)[0] > latest]}
            if not late:
                break
            yields |= late  # it cannot clear before these HDVs: it yields to them
        self.chosen[k] = prof
        if mine:
            stretch = np.array([self._side(p, k)[1:] for _, p in mine])  # (pairs, 2)
            times = prof.time_to(stretch.ravel())[0].reshape(-1, 2)
            for (idx, _), (t_in, t_out) in zip(mine, times.tolist(), strict=True):
                self.interval[(idx, k)] = (t_in, t_out)

    def solve(self) -> np.ndarray:
        """Mean accelerations (N, steps) [m/s^2] per plan step of every CAV's profile."""
        h = self.pl.horizon
        accel = np.zeros((self.n, h.steps))
        for k in self._orders():
            self._plan_one(k)
            _, v_end = self.chosen[k].at(h.tau_end)
            accel[k] = np.diff(np.concatenate([[self.v[k]], v_end[0]])) / h.dt_s
        return accel
