"""The one decision step: a tick's snapshot and its plan (or none) -> the advisories the
connected vehicles receive.

The RSU's ticker and the simulator's closed loop both call :func:`decide`, so that the
experiments measure what a vehicle is actually told:

* a plan is **feasible** when its numbers are finite and no zone or follow constraint
  is violated by more than ``max_violation`` (:func:`feasible`); then every connected
  vehicle (CAV or connected HDV) gets its row of the plan: the first step's
  acceleration, the planned arc length and speed at the end of each of the plan's steps
  of ``plan.dt_s``, mode ``optimal``; except that a vehicle the plan sends first into a
  zone on a moving human's braking for it, while it can still stop short of the box,
  is stopped there instead (:func:`human_guard`; :attr:`Decision.guarded`, its advice
  mode ``fallback``), and whoever follows it in its lane;
* with no plan (the solve overran, the planner was busy or failed: the caller names the
  cause) or an infeasible one, every connected vehicle gets the braking fallback
  (:func:`solver.fallback.stop_before_next_zone`: stop before the next conflict zone
  unless committed to it), held constant over ``fallback_steps`` steps of
  ``fallback_dt_s``, mode ``fallback``.

A feasible plan is also overridden when it holds the box in a **mutual wait** (cause
``mutual_wait``): a connected vehicle past its stop line and not yet out of the
junction box has been slower than ``crawl_mps`` for ``wait_s`` or more, and nobody it
shares a conflict zone with drives through that zone or towards it (due within
``wait_s``): it waits on vehicles that wait too.  An optimal plan can settle there.
The stalls left after the box-clearing fallback were of this kind: four CAVs crawling
in the box from 10 s to the end, each held by its constraints with another that
crawls (case 18 of the stress cell ``paper`` at 87.5 %), and a CAV crawling from its
stop line towards a human who stands before their shared zone waiting for it (case 97
at 87.5 %, with generic BLAS kernels).

The break lets the waiting go one set at a time: the one nearest to leaving the box,
then each other that shares no open zone with those already let go (releasing all
four of case 18 at once drove them into each other), nor with any vehicle the fallback
drives through the box whatever the break does: committed to a zone and moving (16
CAVs of the soak's case 35: one let go from its stop line across one clearing the box,
and the two met in their zone), nor with a human (or connected human) who moves, since
no fallback stops him.  Nor is one let go that stands behind a vehicle standing in
its lane before its box exit: it could not move, and would hold those it crosses.
Every connected vehicle gets the fallback
(:func:`solver.fallback.stop_before_next_zone`): the released ones **clearing** (they
drive out, unless a vehicle stands in a zone ahead of them), the other crawlers past
their stop lines **held** where they are, everyone else stopping
before their next zone.  A waiting vehicle with a vehicle standing in a zone ahead is
not let go: a gridlock of vehicles each standing in another's way stays one.  The
released (:attr:`Decision.released`) keep clearing until they are out of the box, so
that the plan does not stop them again half-way, unless, while one can still stop
before its zone, someone comes to drive through it (a human who stood pulls away:
SUMO's case 11 in real time); the caller keeps that state, and how
long each vehicle has crawled, in a :class:`WaitWatch` (the ticker and the simulator's
loop each hold one).

Every advice carries its own time step ``dt_s``: an optimal one's steps are the plan's
(0.5 s by default), a fallback's are 0.1 s.  Human drivers get none (the plan's rows for
them are the APG's estimate of what they will do, not a command).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from solver.conflicts import ConflictTable
from solver.fallback import (
    HOLD_S,
    Fallback,
    follow_cap,
    leader_gap,
    leader_of,
    stop_before_next_zone,
)
from solver.geometry import IntersectionMap
from solver.planning import Plan, VehicleSnapshot

__all__ = [
    "Advice",
    "AdviceConfig",
    "Decision",
    "Mode",
    "WaitWatch",
    "Waits",
    "constant_accel",
    "decide",
    "feasible",
    "human_guard",
]

Mode = Literal["optimal", "fallback"]


@dataclass(frozen=True)
class AdviceConfig:
    """How a plan becomes advice: the largest constraint residual a plan may carry and
    still be sent, the fallback's time base (``fallback_steps`` of ``fallback_dt_s``
    [s]), and the mutual-wait test's: how long [s] a connected vehicle may crawl in the
    box under a plan (``wait_s``; inf: never broken), and below what speed [m/s] it
    crawls (``crawl_mps``, the fallback's standing speed)."""

    max_violation: float = 0.25
    fallback_dt_s: float = 0.1
    fallback_steps: int = 8
    wait_s: float = 3.0
    crawl_mps: float = 1.0  # slower than this [m/s] is crawling (the fallback's standing)
    human_guard: bool = True  # no CAV goes first into a zone on a human's braking
    guard_margin_s: float = 0.5  # ... it is out this long before he, at his speed, is in
    guard_brake_mps2: float = 4.0  # ... else it stops at the box, if it can at this rate
    guard_stop_margin_m: float = 0.5  # ... this far short of the box

    def __post_init__(self) -> None:
        if not (self.max_violation >= 0 and self.fallback_dt_s > 0 and self.fallback_steps >= 1
                and self.wait_s > 0 and self.crawl_mps > 0
                and self.guard_margin_s >= 0 and self.guard_brake_mps2 > 0
                and self.guard_stop_margin_m >= 0):  # fmt: skip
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
    ("overrun", "busy", "error"), ``infeasible`` or ``mutual_wait``.  ``released``: the
    vehicles a mutual wait has released and that are still committed to the box;
    ``guarded``: the CAVs of an optimal tick told to stop before their zone instead, for
    a human (see :func:`human_guard`), and those behind them in their lanes."""

    advice: tuple[Advice, ...]
    plan: Plan | None
    mode: Mode
    cause: str
    released: frozenset[str] = frozenset()
    guarded: frozenset[str] = frozenset()

    def accel_by_row(self) -> dict[int, float]:
        """The command of each advised vehicle, by snapshot row."""
        return {a.row: a.accel_mps2 for a in self.advice}


def feasible(plan: Plan, max_violation: float) -> bool:
    """Finite numbers, and no constraint residual above ``max_violation``."""
    finite = bool(np.all(np.isfinite(plan.accel)) and np.all(np.isfinite(plan.v_mps)))
    return finite and plan.result.max_violation <= max_violation


@dataclass(frozen=True)
class Waits:
    """What a :class:`WaitWatch` knows at a tick: per snapshot row, how long [s] the
    vehicle has been crawling (0: it is not), and the vehicles a mutual wait released
    on the tick before."""

    crawling_s: tuple[float, ...]
    released: frozenset[str] = frozenset()


class WaitWatch:
    """The decision step's memory between ticks: since when each vehicle has been
    slower than ``config.crawl_mps``, and whom the last decision released.
    :meth:`waits` before :func:`decide`, :meth:`record` after."""

    def __init__(self, config: AdviceConfig | None = None) -> None:
        self.crawl_mps = (config or AdviceConfig()).crawl_mps
        self._since: dict[str, float] = {}
        self._released: frozenset[str] = frozenset()

    def waits(self, t_s: float, snapshot: Sequence[VehicleSnapshot]) -> Waits:
        """The waits at time ``t_s`` [s] of this snapshot's vehicles (a vehicle not in
        it is forgotten)."""
        since = {v.vehicle_id: self._since.get(v.vehicle_id, t_s)
                 for v in snapshot if v.v_mps < self.crawl_mps}  # fmt: skip
        self._since = since
        crawling = tuple(t_s - since[v.vehicle_id] if v.vehicle_id in since else 0.0
                         for v in snapshot)  # fmt: skip
        return Waits(crawling, self._released & {v.vehicle_id for v in snapshot})

    def record(self, decision: Decision) -> None:
        """Keep whom ``decision`` released."""
        self._released = decision.released


def decide(
    imap: IntersectionMap,
    snapshot: Sequence[VehicleSnapshot],
    plan: Plan | None,
    *,
    config: AdviceConfig | None = None,
    cause: str = "",
    waits: Waits | None = None,
) -> Decision:
    """The advice for the connected vehicles of ``snapshot`` (see the module's text).

    ``plan`` must be the plan of this very snapshot (rows in its order), or None, with
    ``cause`` saying why there is none.  ``waits`` (rows in the snapshot's order): how
    long each vehicle has crawled; None: no mutual wait is looked for."""
    cfg = config or AdviceConfig()
    if plan is not None and plan.vehicle_ids != tuple(v.vehicle_id for v in snapshot):
        raise ValueError("the plan's vehicles are not the snapshot's")
    if waits is not None and len(waits.crawling_s) != len(snapshot):
        raise ValueError("the waits' vehicles are not the snapshot's")
    good = plan if plan is not None and feasible(plan, cfg.max_violation) else None
    if plan is not None and good is None:
        cause = "infeasible"
    granted, holding = _mutual_wait(imap, snapshot, waits, cfg)
    if good is not None and not granted.any():
        advice = _optimal(snapshot, good)
        guard = human_guard(imap, snapshot, good, cfg) if cfg.human_guard else None
        if guard is None or not guard.any():
            return Decision(advice, good, "optimal", "")
        stop = _stop_at_box(imap, snapshot, guard, cfg)
        advice = tuple(stop.get(a.row, a) for a in advice)
        guarded = frozenset(snapshot[r].vehicle_id for r in stop)
        return Decision(advice, good, "optimal", "", guarded=guarded)
    if not snapshot:
        return Decision((), None, "optimal", cause)
    if good is not None:
        cause = "mutual_wait"
    fb = _stop_before(imap, snapshot, clearing=granted, holding=holding)
    released = frozenset(v.vehicle_id for v, g in zip(snapshot, granted, strict=True) if g)
    return Decision(_fallback(snapshot, fb, cfg), None, "fallback", cause or "none", released)


def _reach(t: np.ndarray, s: np.ndarray, x: float, v_end: float | None = None) -> float:
    """When [s] a planned arc length (``s`` at times ``t``, piecewise linear) first
    reaches ``x``; if it does not within the plan, inf, or with ``v_end`` (the plan's
    last speed) at that speed on from the plan's end (inf when it stands)."""
    k = int(np.argmax(s >= x))
    if s[k] < x:
        if v_end is None or v_end < 0.1:
            return float("inf")
        return float(t[-1] + (x - s[-1]) / v_end)
    if k == 0:
        return 0.0
    return float(t[k - 1] + (t[k] - t[k - 1]) * (x - s[k - 1]) / max(s[k] - s[k - 1], 1e-9))


def human_guard(
    imap: IntersectionMap,
    snapshot: Sequence[VehicleSnapshot],
    plan: Plan,
    config: AdviceConfig | None = None,
) -> np.ndarray:
    """Per row: must this connected vehicle stop at the box instead of following
    ``plan`` (of this snapshot), because the plan has it go first into a zone a moving
    human is headed for, and counts on his braking for it?

    The plan's rows for the humans are the game's estimate of what they will do, and
    the optimum may have a human yield to a CAV that a real one does not: SUMO's human
    with the right of way drives on (case 14 in real time: a CAV sent into the exit
    lane beside a human pulling away from his line, each at 9 m/s).  So a connected
    vehicle that can still stop before the box at ``guard_brake_mps2`` (0.5 m short of
    it), that the plan sends into a zone within the horizon ahead of a human (a human,
    or a connected human: no one counts on his following advice) who moves
    (``crawl_mps`` or faster), is stopped at the box unless the plan has it out of the
    zone ``guard_margin_s`` before that human, keeping his speed, is in (past the
    plan's end, the vehicle keeps its last planned speed).  Only before
    the box: one stopped inside it, short of a zone, holds the humans who yield to it
    there, and they it (SUMO's case 6, in this process, stood so for 100 s).  Each tick
    checks again with the humans' new speeds: a human who stops holds nobody.  The
    connected vehicles behind a stopped one in its lane are stopped too (their rows of
    the plan counted on it moving)."""
    cfg = config or AdviceConfig()
    n = len(snapshot)
    out = np.zeros(n, dtype=bool)
    humans = [j for j, h in enumerate(snapshot) if h.kind != "cav" and h.v_mps >= cfg.crawl_mps]
    if not humans:
        return out
    ct = imap.conflicts
    t = plan.dt_s * np.arange(plan.s_m.shape[1] + 1)
    rows = [np.concatenate([[v.s_m], plan.s_m[k]]) for k, v in enumerate(snapshot)]
    for i, me in enumerate(snapshot):
        if me.kind == "hdv" or _stop_room(imap, me, cfg) < 0.0:
            continue
        for j in humans:
            if j == i:
                continue
            h = snapshot[j]
            for r in ct.zones_for(me.path_index, h.path_index):
                if not _open(me, h, int(r), ct):
                    continue
                t_in = _reach(t, rows[i], float(ct.zone_a_in[r]))
                if t_in == float("inf") or _reach(t, rows[j], float(ct.zone_b_in[r])) < t_in:
                    continue  # not in within the plan, or the plan has him first
                h_in = max(float(ct.zone_b_in[r]) - h.s_m, 0.0) / h.v_mps
                t_out = _reach(t, rows[i], float(ct.zone_a_out[r]), float(plan.v_mps[i, -1]))
                if t_out + cfg.guard_margin_s > h_in:
                    out[i] = True
    path, s_m = [v.path_index for v in snapshot], [v.s_m for v in snapshot]
    lead = [leader_of(imap, path, s_m, k) for k in range(n)]
    grew = bool(out.any())
    while grew:  # and everyone connected behind one stopped, in its lane
        grew = False
        for k in range(n):
            ahead = lead[k]
            if not out[k] and snapshot[k].kind != "hdv" and ahead is not None and out[ahead[0]]:
                out[k] = grew = True
    return out


def _box_room(imap: IntersectionMap, v: VehicleSnapshot, cfg: AdviceConfig) -> float:
    """How far [m] a vehicle is from its stop point, ``guard_stop_margin_m`` before the box."""
    return imap.paths[v.path_index].box_entry_s - cfg.guard_stop_margin_m - v.s_m


def _stop_room(imap: IntersectionMap, v: VehicleSnapshot, cfg: AdviceConfig) -> float:
    """How far [m] short of its stop point a vehicle braking at ``guard_brake_mps2`` would
    stand; negative: it cannot stop there."""
    return _box_room(imap, v, cfg) - v.v_mps * v.v_mps / (2.0 * cfg.guard_brake_mps2)


def _stop_at_box(
    imap: IntersectionMap, snapshot: Sequence[VehicleSnapshot], rows: np.ndarray,
    cfg: AdviceConfig,
) -> dict[int, Advice]:  # fmt: skip
    """The advice of each row of ``rows`` (a mask) stopped by the human guard: brake at
    the constant deceleration that stops it ``guard_stop_margin_m`` before the box, held
    still once there, and behind the vehicle ahead in its lane (the fallback's cap)."""
    path, s_m = [v.path_index for v in snapshot], [v.s_m for v in snapshot]
    v_m = [max(v.v_mps, 0.0) for v in snapshot]
    out = {}
    for k in np.flatnonzero(rows):
        veh, v = snapshot[int(k)], v_m[int(k)]
        room = _box_room(imap, veh, cfg)
        a = -(v * v) / (2.0 * room) if room > 0.05 and v > 0.0 else -2.0 * v / HOLD_S
        cap = follow_cap(imap, path, s_m, v_m, int(k))
        a = max(a if cap is None else min(a, cap), -6.0)
        s_plan, v_plan = constant_accel(veh.s_m, v, a, cfg.fallback_dt_s, cfg.fallback_steps)
        out[int(k)] = Advice(veh.vehicle_id, int(k), a, v_plan[0], s_plan, v_plan,
                             cfg.fallback_dt_s, "fallback", veh.seq)  # fmt: skip
    return out


def _stop_before(
    imap: IntersectionMap, snapshot: Sequence[VehicleSnapshot], **options: Any
) -> Fallback:
    path = [v.path_index for v in snapshot]
    return stop_before_next_zone(imap, path, [v.s_m for v in snapshot],
                                 [v.v_mps for v in snapshot], **options)  # fmt: skip


def _mutual_wait(
    imap: IntersectionMap,
    snapshot: Sequence[VehicleSnapshot],
    waits: Waits | None,
    cfg: AdviceConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Per row: is it granted the box by a mutual wait's break (clearing), and is it
    held still while those clear?  See the module's text."""
    n = len(snapshot)
    granted = np.zeros(n, dtype=bool)
    holding = np.zeros(n, dtype=bool)
    if waits is None:
        return granted, holding
    ct = imap.conflicts

    def in_region(v: VehicleSnapshot) -> bool:  # past the stop line, not out of the box
        lane = imap.paths[v.path_index]
        return v.kind != "hdv" and lane.stop_line_s <= v.s_m < lane.box_exit_s

    def on_waiters(i: int) -> bool:  # nobody it shares a zone with drives through it
        me = snapshot[i]
        return not any(_drives_through(me, other, int(r), ct, cfg)
                       for j, other in enumerate(snapshot) if j != i
                       for r in ct.zones_for(me.path_index, other.path_index))  # fmt: skip

    region = np.array([in_region(v) for v in snapshot], dtype=bool)
    granted[:] = region & np.array([v.vehicle_id in waits.released for v in snapshot], dtype=bool)
    crawled = region & (np.asarray(waits.crawling_s, dtype=float) >= cfg.wait_s)
    if not (granted | crawled).any():  # nobody let go before, nobody waiting long enough
        return granted, holding
    speed = np.array([v.v_mps for v in snapshot])
    # a break hands every vehicle to the fallback, which drives the committed ones that
    # are moving through the box whatever the break lets go: they count as let go
    # (releasing a waiter across one drove the two into each other); and so do the
    # humans that move: no fallback stops them (a CAV let go from its line across a
    # human pulling away from his drove into him, in SUMO's case 11)
    committed = _stop_before(imap, snapshot).committed  # with nobody let go
    human = np.array([v.kind != "cav" for v in snapshot], dtype=bool)
    going = (committed | human) & (speed >= cfg.crawl_mps)
    # one let go on an earlier tick stays let go only while it crosses nobody who drives
    # through now, or while it can no longer stop before its zone: a human who stood
    # when it was let go may pull away (SUMO's case 11 in real time: a CAV let go while
    # the human stood drove on into him when he went)
    for k in np.flatnonzero(granted & ~committed):
        if any(_crosses(snapshot[int(k)], snapshot[int(g)], ct)
               for g in np.flatnonzero(going) if g != k):  # fmt: skip
            granted[k] = False
    waiting = [int(i) for i in np.flatnonzero(crawled & ~granted) if on_waiters(int(i))]
    if waiting:
        fb = _stop_before(imap, snapshot, clearing=granted | np.isin(np.arange(n), waiting))
        free = [i for i in waiting if not np.isfinite(fb.stop_at_m[i])  # none stands ahead
                and not _queued(imap, snapshot, i, cfg)]  # fmt: skip
        # the one nearest to leaving the box first, then each that crosses none of those
        # already let go (a gridlock of vehicles each standing in another's way stays)
        free.sort(key=lambda i: imap.paths[snapshot[i].path_index].box_exit_s - snapshot[i].s_m)
        for i in free:
            if not any(_crosses(snapshot[i], snapshot[int(g)], ct)
                       for g in np.flatnonzero(granted | going) if g != i):  # fmt: skip
                granted[i] = True
    if granted.any():
        holding[:] = region & (speed < cfg.crawl_mps) & ~granted
    return granted, holding


def _queued(
    imap: IntersectionMap, snapshot: Sequence[VehicleSnapshot], i: int, cfg: AdviceConfig
) -> bool:
    """Does the vehicle ahead of row ``i`` in its lane stand before ``i``'s box exit?
    Then letting ``i`` go moves nothing, and holds everyone who crosses it (SUMO's case
    7: a CAV let go behind a human who stood at the box, waiting on a CAV that was held
    for it)."""
    lead = leader_gap(imap, [v.path_index for v in snapshot], [v.s_m for v in snapshot],
                      [v.v_mps for v in snapshot], i)  # fmt: skip
    if lead is None or lead[1] >= cfg.crawl_mps:
        return False
    me = snapshot[i]
    return bool(lead[0] < imap.paths[me.path_index].box_exit_s - me.s_m)


def _open(me: VehicleSnapshot, other: VehicleSnapshot, r: int, ct: ConflictTable) -> bool:
    """Has neither left zone row ``r`` (me: side a)?"""
    return bool(me.s_m < ct.zone_a_out[r] and other.s_m < ct.zone_b_out[r])


def _crosses(me: VehicleSnapshot, other: VehicleSnapshot, ct: ConflictTable) -> bool:
    """Do the two share a conflict zone that neither has left?"""
    return any(_open(me, other, int(r), ct) for r in ct.zones_for(me.path_index, other.path_index))


def _drives_through(
    me: VehicleSnapshot, other: VehicleSnapshot, r: int, ct: ConflictTable, cfg: AdviceConfig
) -> bool:
    """Does ``other`` drive through zone row ``r`` (me: side a) that neither has left,
    inside it or due within ``cfg.wait_s``?"""
    if not _open(me, other, r, ct) or other.v_mps < cfg.crawl_mps:
        return False
    return bool(ct.zone_b_in[r] - other.s_m <= other.v_mps * cfg.wait_s)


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
    snapshot: Sequence[VehicleSnapshot], fb: Fallback, cfg: AdviceConfig
) -> tuple[Advice, ...]:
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
