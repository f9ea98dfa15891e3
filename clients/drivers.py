"""Who decides each vehicle's acceleration in a closed-loop run (DESIGN.md section 3).

* :class:`CavDriver` applies the RSU's advisory (the planned first-step acceleration),
  received ``latency_ticks`` late and lost with probability ``loss``; with no advisory
  younger than ``stale_ticks`` it brakes to stop before its next conflict zone.  Its
  own adaptive cruise control (the car-following model below, on the leader it sees)
  caps either: the RSU plans on estimates of the humans, the car sees the real one.
  With ``guarded=False`` it has none: what the RSU alone guarantees.
* :class:`HdvDriver` never sees the APG's utility.  It plays the authors' one-step
  non-cooperative Bayesian game (:func:`bayesian_action`) against its most relevant
  conflicting opponent, with the IRL-calibrated preferences of its type
  (:data:`HDV_TYPES`): the game sets its pace while it drives at speed.  Whether it may
  enter the intersection is a right-of-way judgement against every vehicle it shares a
  conflict zone with (:func:`right_of_way`: who is inside or committed, who stopped
  first, who arrives how much sooner, with the type's critical gap and lag), the same
  for every driver so that two of them do not both claim a zone; when it is not its
  turn it drives up to the stop line (or, past it, to just before the zone) and waits.
  It reacts ``reaction_ticks`` late, with noise, and never faster than car following
  allows behind a vehicle in its lane.  Its ``rule`` may instead be the game alone
  (``"game"``, the authors' simulator) or its own gap test (``"violator"``); who the
  humans of an experiment are is a population (:mod:`clients.humans`).
* :class:`ConnectedHdvDriver` sees its advisory and follows it with probability
  ``compliance`` per tick; otherwise it drives as its type.  With ``per_run`` the
  driver instead decides once per run whether it follows every advisory.

Every number of the human model is in :data:`HDV_TYPES`, :data:`TYPE_PRIOR` and
:class:`DriverParams`.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from solver.fallback import leader_gap, stop_before_next_zone
from solver.geometry import IntersectionMap
from solver.idm import IdmParams

__all__ = [
    "ACTIONS",
    "HDV_TYPES",
    "TYPE_PRIOR",
    "CavDriver",
    "ConnectedHdvDriver",
    "Driver",
    "DriverParams",
    "HdvDriver",
    "HdvType",
    "Traffic",
    "bayesian_action",
    "pure_nash",
]

ACTIONS = np.array([0.0, 2.0, -2.0, -4.0])  # [m/s^2] the game's four actions
DT_S = 0.1  # the simulation step drivers decide at


@dataclass(frozen=True)
class HdvType:
    """IRL-calibrated preferences of one driver type (DESIGN.md section 3)."""

    name: str
    efficiency: float  # weight of progress
    comfort: float  # weight of (small) acceleration
    safety: float  # weight of the time-to-conflict penalty
    v_max_mps: float  # top speed
    ttc_s: float  # below this arrival gap at a conflict point the driver feels unsafe
    # stopped at the head of its lane, the driver still goes first against one coming
    # that would arrive at their zone up to this much sooner (see right_of_way)
    lag_s: float


HDV_TYPES: dict[str, HdvType] = {
    "aggressive": HdvType("aggressive", 8.33, 1.56, 3.69, 10.0, 2.0, lag_s=2.0),
    "normal": HdvType("normal", 8.2, 1.72, 5.7, 10.0, 6.0, lag_s=1.5),
    "conservative": HdvType("conservative", 7.79, 2.1, 8.44, 8.0, 7.0, lag_s=0.75),
}
# a driver's belief about an opponent's type; the scenario sampler draws types with it
TYPE_PRIOR: dict[str, float] = {"aggressive": 0.14, "normal": 0.41, "conservative": 0.45}


@dataclass(frozen=True)
class DriverParams:
    """The human model's remaining numbers, in one place."""

    lookahead_s: float = 1.0  # a game action is held this long to score it
    accel_scale_mps2: float = 4.0  # comfort = -(a / scale)^2
    v_floor_mps: float = 0.5  # TTCP = distance / max(v, floor)
    reaction_ticks: int = 3  # 0.3 s from decision to pedal
    noise_mps2: float = 0.2  # standard deviation of the executed acceleration
    a_min_mps2: float = -6.0  # emergency braking
    a_max_mps2: float = 2.0
    # car following (intelligent driver model): headway, standstill gap, comfortable
    # deceleration
    headway_s: float = 1.2
    standstill_m: float = 2.0
    comfort_decel_mps2: float = 3.0
    # impatience: waiting at a standstill for the way to clear halves the driver's
    # time-to-conflict threshold every `patience_s` (two drivers stopped for each other
    # would otherwise wait forever; the more cautious one gives in later)
    patience_s: float = 1.5
    stop_margin_m: float = 0.5  # a yielding driver stops this far before its zone
    # right of way (see right_of_way): how every driver reads an arrival time, when a
    # vehicle counts as committed to a zone, standing, or moving off
    go_accel_mps2: float = 2.0
    go_speed_mps: float = 10.0
    commit_decel_mps2: float = 4.0
    standing_mps: float = 0.3
    move_off_mps: float = 4.0
    head_gap_m: float = 6.0  # standing with no leader this close: at the head of the lane
    # a vehicle standing at the head of its lane takes its place in the all-way-stop
    # order only this close before its stop line (or past it); inf: anywhere on its
    # approach, the model every committed result ran (a vehicle held far upstream then
    # counts as first at the stop, see docs/results.md, "The comparison")
    ticket_reach_m: float = math.inf
    # a driver stopped at the head of its lane goes unless one coming would arrive at
    # its zone this much sooner than it (both sides read the same lag)
    lag_s: float = 1.5
    # two moving drivers: the critical lead is this share of the type's TTC threshold
    gap_share: float = 0.4
    # behind one inside the zone and driving through (at least through_mps), a driver
    # moves off when it would arrive this long after the other has left
    through_mps: float = 1.0
    follow_pet_s: float = 1.0

    @functools.cached_property
    def idm(self) -> IdmParams:
        """The car-following law with these numbers: exponent 4, the whole desired gap
        floored at zero, no gap floor (``idm_accel`` brakes at ``a_min`` for a gap at or
        below zero), the desired speed per call."""
        return IdmParams(
            a_max_mps2=self.a_max_mps2,
            b_mps2=self.comfort_decel_mps2,
            s0_m=self.standstill_m,
            headway_s=self.headway_s,
            delta=4.0,
            min_gap_m=0.0,
            gap_floor="desired",
        )


class Traffic(Protocol):
    """What a driver perceives: the ground truth of every vehicle."""

    imap: IntersectionMap
    path_index: np.ndarray
    s: np.ndarray
    v: np.ndarray
    kinds: tuple[str, ...]


class Driver(Protocol):
    def act(self, k: int, traffic: Traffic, advisory: float | None, tick: int) -> float:
        """Vehicle ``k``'s acceleration for the coming step; ``advisory`` is the RSU's
        latest first-step command for it as received this tick (None: none arrived)."""
        ...


def pure_nash(u_row: np.ndarray, u_col: np.ndarray) -> list[tuple[int, int]]:
    """Pure Nash equilibria (row action, column action) of a bimatrix game."""
    best_row = u_row >= u_row.max(axis=0, keepdims=True) - 1e-12
    best_col = u_col >= u_col.max(axis=1, keepdims=True) - 1e-12
    return [(int(a), int(b)) for a, b in zip(*np.nonzero(best_row & best_col), strict=True)]


def _advance(
    s: float, v: float, a: np.ndarray, dt: float, v_max: float
) -> tuple[np.ndarray, np.ndarray]:
    """Position and speed after holding each acceleration for ``dt`` (no reversing, no
    speeding past ``v_max``)."""
    t_stop = np.where(a < 0, np.minimum(v / np.maximum(-a, 1e-12), dt), dt)
    s_new = s + v * t_stop + 0.5 * a * t_stop**2
    v_new = np.clip(v + a * t_stop, 0.0, max(v_max, v))
    return s_new, v_new


def _payoffs(
    me: HdvType,
    other: HdvType,
    s_me: float,
    v_me: float,
    cp_me: float,
    s_other: float,
    v_other: float,
    cp_other: float,
    prm: DriverParams,
) -> tuple[np.ndarray, np.ndarray]:
    """4 x 4 payoffs (me, the other) over (my action, its action)."""
    dt = prm.lookahead_s
    s1, v1 = _advance(s_me, v_me, ACTIONS, dt, me.v_max_mps)
    s2, v2 = _advance(s_other, v_other, ACTIONS, dt, other.v_max_mps)
    d1 = (cp_me - s1)[:, None]
    d2 = (cp_other - s2)[None, :]
    t1 = d1 / np.maximum(v1, prm.v_floor_mps)[:, None]
    t2 = d2 / np.maximum(v2, prm.v_floor_mps)[None, :]
    open_ = (d1 > 0) & (d2 > 0)  # neither has reached the point
    gap = np.abs(t1 - t2)

    def utility(typ: HdvType, progress: np.ndarray, accel: np.ndarray) -> np.ndarray:
        eff = progress / (typ.v_max_mps * dt)
        comfort = -((accel / prm.accel_scale_mps2) ** 2)
        unsafe = np.where(open_, np.maximum(typ.ttc_s - gap, 0.0) / typ.ttc_s, 0.0)
        return typ.efficiency * eff + typ.comfort * comfort - typ.safety * unsafe

    u_me = utility(me, (s1 - s_me)[:, None], ACTIONS[:, None])
    u_other = utility(other, (s2 - s_other)[None, :], ACTIONS[None, :])
    return u_me, u_other


def bayesian_action(
    me: HdvType,
    s_me: float,
    v_me: float,
    cp_me: float,
    s_other: float,
    v_other: float,
    cp_other: float,
    prm: DriverParams | None = None,
    prior: dict[str, float] | None = None,
    ttc_s: float | None = None,
) -> tuple[float, bool]:
    """The driver's action against one opponent, and whether it feels the way is clear.

    For each type the opponent may be, the 4 x 4 game's pure Nash equilibrium predicts
    the opponent's action (with several, the one whose driver action does best on
    average over the opponent's equilibrium actions; with none, the opponent's best
    reply to the driver's safest action); the driver then plays the
    action with the best payoff in expectation over its prior.  The way is clear when,
    with the chosen action against the opponent's most likely reply, the arrival gap at
    the conflict point is at least the driver's own threshold (2 s for an aggressive
    driver, 7 s for a conservative one; ``ttc_s`` overrides it), or either vehicle is
    past the point.
    """
    prm = prm or DriverParams()
    prior = prior or TYPE_PRIOR
    expected = np.zeros(ACTIONS.shape[0])
    replies: list[tuple[float, int]] = []
    for name, weight in prior.items():
        u_me, u_other = _payoffs(
            me, HDV_TYPES[name], s_me, v_me, cp_me, s_other, v_other, cp_other, prm
        )
        eq = pure_nash(u_me, u_other)
        if eq:
            # which equilibrium the opponent will play is uncertain: take the action of
            # an equilibrium that is best on average over the opponent's equilibrium
            # actions (a driver who minds safety does not count on being let through)
            theirs = sorted({b for _, b in eq})
            mine = max({a for a, _ in eq}, key=lambda a: float(np.mean(u_me[a, theirs])))
            reply = next(b for a, b in eq if a == mine)
        else:
            safest = int(np.argmax(u_me.min(axis=1)))
            reply = int(np.argmax(u_other[safest]))
        expected += weight * u_me[:, reply]
        replies.append((weight, reply))
    choice = int(np.argmax(expected))
    reply = max(replies)[1]
    dt = prm.lookahead_s
    s1, v1 = _advance(s_me, v_me, ACTIONS[choice : choice + 1], dt, me.v_max_mps)
    s2, v2 = _advance(s_other, v_other, ACTIONS[reply : reply + 1], dt, math.inf)
    t1 = (cp_me - s1[0]) / max(v1[0], prm.v_floor_mps)
    t2 = (cp_other - s2[0]) / max(v2[0], prm.v_floor_mps)
    clear = t2 <= 0 or t1 <= 0 or abs(t1 - t2) >= (me.ttc_s if ttc_s is None else ttc_s)
    return float(ACTIONS[choice]), bool(clear)


def _most_relevant_conflict(
    k: int, traffic: Traffic, prm: DriverParams
) -> tuple[int, float, float] | None:
    """(opponent, my conflict point, its conflict point) of the zone with the smallest
    arrival gap that neither vehicle has passed; None without one."""
    ct = traffic.imap.conflicts
    best: tuple[float, int, float, float] | None = None
    s, v, path = traffic.s, traffic.v, traffic.path_index
    for o in range(s.shape[0]):
        if o == k:
            continue
        for r in ct.zones_for(int(path[k]), int(path[o])):
            if s[k] >= ct.zone_a_out[r] or s[o] >= ct.zone_b_out[r]:
                continue
            t_me = (ct.zone_a_cp[r] - s[k]) / max(v[k], prm.v_floor_mps)
            t_other = (ct.zone_b_cp[r] - s[o]) / max(v[o], prm.v_floor_mps)
            gap = abs(t_me - t_other)
            if best is None or gap < best[0]:
                best = (gap, o, float(ct.zone_a_cp[r]), float(ct.zone_b_cp[r]))
    return None if best is None else best[1:]


def _inside_a_zone(k: int, traffic: Traffic) -> bool:
    """Whether ``k`` is inside one of the zones it shares with a vehicle that has not
    passed its side yet."""
    ct = traffic.imap.conflicts
    s, path = traffic.s, traffic.path_index
    for o in range(s.shape[0]):
        if o == k:
            continue
        for r in ct.zones_for(int(path[k]), int(path[o])):
            if s[o] < ct.zone_b_out[r] and ct.zone_a_in[r] <= s[k] < ct.zone_a_out[r]:
                return True
    return False


def _leader_gap(k: int, traffic: Traffic) -> tuple[float, float] | None:
    """(bumper gap [m], leader speed) to the nearest vehicle ahead in a shared lane."""
    return leader_gap(traffic.imap, traffic.path_index, traffic.s, traffic.v, k)


def idm_accel(v: float, v0: float, leader: tuple[float, float] | None, prm: DriverParams) -> float:
    """Car following [m/s^2] at speed ``v`` and desired speed ``v0`` [m/s] (floored at
    0.1 m/s) behind ``leader`` (bumper gap [m], speed [m/s]), or free: the one IDM
    (``solver.idm``) with the driver's numbers (:attr:`DriverParams.idm`), floored at
    ``a_min_mps2``, which is also the answer to a gap at or below zero."""
    idm, v0 = prm.idm, max(v0, 0.1)
    if leader is None:
        return float(idm.free_accel(v, v0))
    gap, v_lead = leader
    if gap <= 0.0:
        return prm.a_min_mps2
    return max(float(idm.follow(v, v_lead, gap, v0)), prm.a_min_mps2)


def arrival_time_s(distance_m: float, v: float, prm: DriverParams) -> float:
    """Time to cover ``distance_m`` if the vehicle went now: from ``v``, accelerating at
    ``go_accel_mps2`` up to ``go_speed_mps``.  Every driver reads every vehicle,
    itself included, with the same numbers, so two drivers judging who is first agree."""
    if distance_m <= 0.0:
        return 0.0
    a, v_top = prm.go_accel_mps2, max(prm.go_speed_mps, v)
    t_acc = (v_top - v) / a
    d_acc = v * t_acc + 0.5 * a * t_acc**2
    if distance_m <= d_acc:
        return (-v + math.sqrt(v * v + 2.0 * a * distance_m)) / a
    return t_acc + (distance_m - d_acc) / v_top


def _committed(distance_m: float, v: float, prm: DriverParams) -> bool:
    """Too close and too fast to stop before a point with hard braking."""
    return v > 0.5 and v * v / (2.0 * prm.commit_decel_mps2) > distance_m - prm.stop_margin_m


def right_of_way(
    k: int,
    traffic: Traffic,
    gap_s: float,
    ticket_s: np.ndarray,
    prm: DriverParams,
    lag_s: float | None = None,
) -> tuple[bool, float]:
    """Whether ``k`` may go now against every vehicle it shares an open conflict zone
    with, and (when it must not) the entry of the nearest zone it has to wait before.

    Against each such vehicle, in this order: one inside the zone, or committed to it
    (it cannot stop before it), goes first; ``k`` inside or committed goes on; of two
    vehicles that have both stopped at the head of their lane, the one that stopped
    first goes first (``ticket_s``: when each did, NaN for not yet; an all-way stop's
    rule), and one standing in a queue behind another waits its turn; otherwise ``k``
    goes first only if it would arrive at least ``gap_s`` (its critical gap) before the
    other, arrival times read by :func:`arrival_time_s`; a
    stopped driver goes first unless one coming would arrive ``lag_s`` sooner, and the
    one coming goes first when it arrives ``prm.lag_s`` sooner.  Every driver reads
    every vehicle with the same numbers and every critical gap is positive, so two
    moving drivers, or two stopped ones, never both think they go first; a stopped
    driver whose ``lag_s`` exceeds the common ``prm.lag_s`` forces its way in (an
    aggressive one), one whose ``lag_s`` is shorter hesitates while the other also
    waits (a conservative one).  Behind a vehicle inside the zone and driving through
    it, ``k`` may go once it would arrive ``follow_pet_s`` after the other has left."""
    ct = traffic.imap.conflicts
    s, v, path = traffic.s, traffic.v, traffic.path_index
    s_k, v_k = float(s[k]), float(v[k])
    wait_before = math.inf
    for o in range(s.shape[0]):
        if o == k:
            continue
        for r in ct.zones_for(int(path[k]), int(path[o])):
            a_in, b_in = float(ct.zone_a_in[r]), float(ct.zone_b_in[r])
            if s_k >= ct.zone_a_out[r] or s[o] >= ct.zone_b_out[r] or s_k >= a_in:
                continue  # passed by one of them, or k already inside: clear it
            d_k, d_o, v_o = a_in - s_k, b_in - float(s[o]), float(v[o])
            if _committed(d_k, v_k, prm):
                continue
            first = False
            if d_o > 0.0 and not _committed(d_o, v_o, prm):
                if math.isnan(ticket_s[o]) and v_o < prm.standing_mps:
                    first = True  # standing in a queue: its leader goes before it
                elif not (math.isnan(ticket_s[k]) or math.isnan(ticket_s[o])):
                    first = (ticket_s[k], k) < (ticket_s[o], o)
                else:
                    lead = arrival_time_s(d_o, v_o, prm) - arrival_time_s(d_k, v_k, prm)
                    if not math.isnan(ticket_s[k]):  # k stopped, o coming: lag rule
                        first = lead > -(prm.lag_s if lag_s is None else lag_s)
                    elif not math.isnan(ticket_s[o]):
                        first = lead >= prm.lag_s
                    else:
                        first = lead >= gap_s
            elif v_o >= prm.through_mps:
                # o is in (or committed to) the zone and driving through: k may follow
                # once it would get there only after o has left, with a margin
                o_out = (float(ct.zone_b_out[r]) - float(s[o])) / v_o
                first = arrival_time_s(d_k, v_k, prm) >= o_out + prm.follow_pet_s
            if not first:
                wait_before = min(wait_before, a_in)
    return math.isinf(wait_before), wait_before


@dataclass
class HdvDriver:
    """A human driver of one type (see the module docstring)."""

    kind: HdvType
    rng: np.random.Generator
    params: DriverParams = field(default_factory=DriverParams)
    # how it takes its turn: "lawful" (right_of_way), "game" (the game's action alone,
    # the authors' simulator) or "violator" (its own gap test; see clients.humans)
    rule: str = "lawful"
    switch_at_s: float = math.inf  # when the driver becomes ``switch_to`` (its type)
    switch_to: HdvType | None = None
    yields: int = 0  # times the driver began to hold for one
    waited_s: float = 0.0  # time at a standstill while holding
    holding: bool = False
    _queue: deque[float] = field(default_factory=deque, repr=False)
    _tickets: np.ndarray | None = field(default=None, repr=False)
    _clock_s: float = field(default=0.0, repr=False)

    def _watch(self, traffic: Traffic) -> np.ndarray:
        """When each vehicle first stood still at the head of its lane, as this driver
        has watched them (NaN: not yet); the order of an all-way stop."""
        v = np.asarray(traffic.v)
        if self._tickets is None or self._tickets.shape != v.shape:
            self._tickets = np.full(v.shape, np.nan)
        self._clock_s += DT_S
        reach = self.params.ticket_reach_m
        for o in np.flatnonzero(np.isnan(self._tickets) & (v < self.params.standing_mps)):
            if math.isfinite(reach):
                line = traffic.imap.paths[int(traffic.path_index[o])].stop_line_s
                if float(traffic.s[o]) < line - reach:
                    continue
            leader = _leader_gap(int(o), traffic)
            if leader is None or leader[0] > self.params.head_gap_m:
                self._tickets[o] = self._clock_s
        return self._tickets

    @property
    def desired_speed_mps(self) -> float:
        """The speed it drives at when free (the delay measure's free-flow speed)."""
        return self.kind.v_max_mps

    def decide(self, k: int, traffic: Traffic) -> float:
        """This tick's intended acceleration, before reaction delay and noise."""
        prm = self.params
        s, v = float(traffic.s[k]), float(traffic.v[k])
        tickets = self._watch(traffic)
        if self.switch_to is not None and self._clock_s >= self.switch_at_s - 1e-9:
            self.kind, self.switch_to = self.switch_to, None
        path = traffic.imap.paths[int(traffic.path_index[k])]
        follow = idm_accel(v, self.kind.v_max_mps, _leader_gap(k, traffic), prm)
        conflict = _most_relevant_conflict(k, traffic, prm)
        if conflict is None:
            self.waited_s, self.holding = 0.0, False
            return follow
        o, cp_me, cp_other = conflict
        # impatience wears the critical gap down while the driver stands waiting
        ttc = self.kind.ttc_s * 0.5 ** (self.waited_s / prm.patience_s)
        gap = prm.gap_share * ttc
        a_game, clear = bayesian_action(
            self.kind, s, v, cp_me, float(traffic.s[o]), float(traffic.v[o]), cp_other, prm,
            ttc_s=ttc,
        )  # fmt: skip
        if self.rule == "game":  # the game's action alone, behind the car ahead
            self.holding, self.waited_s = False, 0.0
            return min(follow, a_game)
        # at speed the game sets the pace; from a crawl the driver moves off by car
        # following (the game's one-second look would keep a crawling car crawling)
        target = min(follow, a_game) if v >= prm.move_off_mps else follow
        if self.rule == "violator":
            # its own game's gap test against the most relevant opponent, whoever has
            # the right of way
            go, wait_before = clear, math.inf
            if not go and s >= path.stop_line_s:  # past the line it brakes only when close
                if self._arrival_gap_s(k, traffic, o, cp_me, cp_other) < 1.0:
                    return prm.a_min_mps2
                return target
        else:
            go, wait_before = right_of_way(k, traffic, gap, tickets, prm, self.kind.lag_s)
        if go:
            self.holding, self.waited_s = False, 0.0
            if _inside_a_zone(k, traffic):  # clear the zone rather than dawdle in it
                return max(min(follow, a_game), min(1.0, follow))
            return target
        # not first: hold at the stop line, or once past it before the zone
        line_s = path.stop_line_s if s < path.stop_line_s else math.inf
        hold_at = min(line_s, wait_before - prm.stop_margin_m)
        self.yields += int(s < hold_at and not self.holding)
        self.holding = s < hold_at
        if self.holding:
            # drive up to the line as to a standing car there, and stop at it
            line = (hold_at - s + prm.standstill_m, 0.0)
            target = min(target, idm_accel(v, self.kind.v_max_mps, line, prm))
        else:  # past the point it should have held at: stop where it is
            target = min(target, -prm.comfort_decel_mps2)
        self.waited_s = self.waited_s + DT_S if v < prm.standing_mps else 0.0
        return target

    def _arrival_gap_s(self, k: int, traffic: Traffic, o: int, cp_me: float, cp_o: float) -> float:
        """Its own reading of the arrival gap at the conflict point with ``o`` (inf when
        either is past it)."""
        floor = self.params.v_floor_mps
        d_me, d_o = cp_me - float(traffic.s[k]), cp_o - float(traffic.s[o])
        if d_me <= 0.0 or d_o <= 0.0:
            return math.inf
        return abs(d_me / max(float(traffic.v[k]), floor) - d_o / max(float(traffic.v[o]), floor))

    def act(self, k: int, traffic: Traffic, advisory: float | None, tick: int) -> float:
        self._queue.append(self.decide(k, traffic))
        while len(self._queue) > self.params.reaction_ticks + 1:
            self._queue.popleft()
        a = self._queue[0] + self.rng.normal(0.0, self.params.noise_mps2)
        if self.holding and self._queue[0] <= 0.0:
            a = min(a, 0.0)  # a driver holding on the brake does not creep
        return float(np.clip(a, self.params.a_min_mps2, self.params.a_max_mps2))


@dataclass
class CavDriver:
    """Applies the RSU's advisories; brakes to stop before its next zone without one."""

    latency_ticks: int = 0
    loss: float = 0.0
    stale_ticks: int = 5
    v_max_mps: float = 10.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    # its own cruise control caps every command behind the leader it sees; False: the
    # RSU's advice alone (what the RSU by itself guarantees)
    guarded: bool = True
    # a connected automated car follows closer than a human: 0.6 s, 1 m at a standstill
    params: DriverParams = field(
        default_factory=lambda: DriverParams(headway_s=0.6, standstill_m=1.0)
    )
    _inbox: deque[tuple[int, float]] = field(default_factory=deque, repr=False)
    _last: tuple[int, float] | None = field(default=None, repr=False)

    @property
    def desired_speed_mps(self) -> float:
        return self.v_max_mps

    def act(self, k: int, traffic: Traffic, advisory: float | None, tick: int) -> float:
        if advisory is not None and self.rng.random() >= self.loss:
            self._inbox.append((tick + self.latency_ticks, advisory))
        while self._inbox and self._inbox[0][0] <= tick:
            self._last = self._inbox.popleft()
        if self._last is not None and tick - self._last[0] <= self.stale_ticks:
            command = float(self._last[1])
        else:
            command = self.fallback(k, traffic)
        # the vehicle's own adaptive cruise control on the leader it sees: an advisory
        # planned on a human's estimated action must not drive it into that human
        leader = _leader_gap(k, traffic) if self.guarded else None
        if leader is not None:
            own = idm_accel(float(traffic.v[k]), self.v_max_mps, leader, self.params)
            command = min(command, own)
        return max(command, self.params.a_min_mps2)

    def fallback(self, k: int, traffic: Traffic) -> float:
        """Stop before the next conflict zone not yet entered, unless committed to it
        (the RSU's own fallback rule, :func:`solver.fallback.stop_before_next_zone`)."""
        return float(_fleet_fallback(traffic, self.params.a_min_mps2)[k])


def _fleet_fallback(traffic: Traffic, a_min_mps2: float) -> np.ndarray:
    """The fleet's fallback commands on ``traffic``: every CAV without fresh advice in a
    tick asks for the same one, and it is O(N^2), so the last one is kept by its inputs
    (the map by identity, the states by value)."""
    path = np.ascontiguousarray(traffic.path_index, dtype=np.intp)
    s = np.ascontiguousarray(traffic.s, dtype=float)
    v = np.ascontiguousarray(traffic.v, dtype=float)
    return _fallback_of(traffic.imap, path.tobytes(), s.tobytes(), v.tobytes(), a_min_mps2)


@functools.lru_cache(maxsize=1)
def _fallback_of(
    imap: IntersectionMap, path: bytes, s: bytes, v: bytes, a_min_mps2: float
) -> np.ndarray:
    return stop_before_next_zone(imap, np.frombuffer(path, dtype=np.intp), np.frombuffer(s),
                                 np.frombuffer(v), a_min_mps2=a_min_mps2).accel  # fmt: skip


@dataclass
class ConnectedHdvDriver:
    """A human with an on-board unit: follows its advisory with ``compliance``.

    By default (what every committed experiment ran) each tick is a fresh draw from the
    human's own stream: it follows this tick's advisory with probability ``compliance``.
    With ``per_run`` the driver decides once, when it is made, from its own stream
    ``rng``: with probability ``compliance`` it follows every advisory of the run, else
    none (:attr:`follows`); between advisories, and when it does not follow, it drives
    as its type.  The decision is one uniform draw ``u`` of ``rng``, ``follows = u <
    compliance``: a seed gives the same decision every time, a driver that follows at
    ``p`` follows at every higher ``p``, and the human's own noise stream is the same
    whichever it decided.
    """

    human: HdvDriver
    compliance: float = 0.7
    per_run: bool = False
    rng: np.random.Generator | None = None  # the per-run decision's stream
    follows: bool | None = field(default=None, init=False)  # per_run: the decision

    def __post_init__(self) -> None:
        if not 0.0 <= self.compliance <= 1.0:
            raise ValueError(f"compliance must lie in [0, 1], not {self.compliance}")
        if self.per_run:
            if self.rng is None:
                raise ValueError("a per-run decision needs its own rng")
            self.follows = bool(self.rng.random() < self.compliance)

    @property
    def desired_speed_mps(self) -> float:
        return self.human.desired_speed_mps

    def act(self, k: int, traffic: Traffic, advisory: float | None, tick: int) -> float:
        mine = self.human.act(k, traffic, advisory, tick)  # keeps its reaction queue going
        if advisory is None:
            return mine
        if self.follows if self.per_run else self.human.rng.random() < self.compliance:
            # following the advice, the driver still brakes for the car ahead in its lane
            # (as a CAV's own cruise control does): the advice was planned on estimates
            prm, leader = self.human.params, _leader_gap(k, traffic)
            if leader is not None:
                v_max = self.human.kind.v_max_mps
                advisory = min(advisory, idm_accel(float(traffic.v[k]), v_max, leader, prm))
            return float(np.clip(advisory, prm.a_min_mps2, prm.a_max_mps2))
        return mine
