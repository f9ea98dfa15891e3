"""The safe command when there is no good plan: stop before the next conflict zone, and
never stand in the box for nothing.

Used by the RSU when a solve overruns its budget or returns an infeasible plan, and by
a vehicle that has no fresh advisory.  Per vehicle, among the zones it shares with the
others and that neither has passed:

* **Free to stop** (outside every zone, and able to stop before the next one with
  ``a_min_mps2``): it brakes at the constant deceleration that stops it ``margin_m``
  before that zone, and holds still once stopped.
* **Committed** (inside a zone, or too close and too fast to stop before the next one):
  it clears the box.  It drives on to at least ``clear_speed_mps`` (from a standstill
  too: a committed vehicle left standing in a zone blocks everyone whose path crosses
  it, who all wait for it: the mutual wait of the stalled cases), unless a zone ahead
  of it is **occupied** (another vehicle stands, slower than ``standing_mps``, inside
  its own side of that zone): then it stops before that zone if it still can, and
  brakes at ``a_min_mps2`` if it cannot.  A vehicle driving through a zone ahead does
  not count: it will be gone, and braking hard for it in the middle of the box, as a
  first version of this rule did, turned 3 of 45 cases per configuration of the stress
  cell ``paper`` from success into a collision (docs/results.md).
* **Clearing** and **holding** (the decision step's break of a mutual wait,
  :func:`solver.advice.decide`): a vehicle named in ``clearing`` counts as committed
  wherever it is; one named in ``holding`` stops where it is (braking at -2v/``hold_s``,
  to a standstill within about ``hold_s``).
* Everyone keeps behind the vehicle ahead in its lane (:func:`leader_gap`): the command
  is at most the car-following law ``follow`` (the one IDM, a CAV's numbers) behind it.
  Without that cap the fallback was only as safe as each vehicle's own cruise control.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.geometry import IntersectionMap
from solver.idm import IdmParams

__all__ = [
    "CAV_FOLLOW",
    "CLEAR_SPEED_MPS",
    "HOLD_S",
    "Fallback",
    "follow_cap",
    "leader_gap",
    "leader_of",
    "stop_before_next_zone",
]

CLEAR_SPEED_MPS = 4.0  # a committed vehicle clears the box at this speed at least [m/s]
HOLD_S = 0.5  # a vehicle held where it is brakes at -2v/HOLD_S, standing within about it [s]
# a connected automated car's following: 0.6 s headway, 1 m at a standstill, 3 m/s^2
# comfortable braking (clients.drivers.CavDriver's own cruise control; a test holds the
# two equal)
CAV_FOLLOW = IdmParams(b_mps2=3.0, s0_m=1.0, headway_s=0.6, min_gap_m=0.0, gap_floor="desired")


@dataclass(frozen=True)
class Fallback:
    """Per vehicle: the command [m/s^2], whether it is committed, and the arc length [m]
    of the zone entry it stops before (inf: no zone ahead)."""

    accel: np.ndarray
    committed: np.ndarray
    stop_at_m: np.ndarray


def leader_gap(
    imap: IntersectionMap,
    path_index: Sequence[int] | np.ndarray,
    s_m: Sequence[float] | np.ndarray,
    v_mps: Sequence[float] | np.ndarray,
    k: int,
) -> tuple[float, float] | None:
    """(bumper gap [m], speed [m/s]) of the nearest vehicle ahead of ``k`` in a lane it
    shares (the conflict table's follow rows), or None."""
    lead = leader_of(imap, path_index, s_m, k)
    return None if lead is None else (lead[1], float(v_mps[lead[0]]))


def follow_cap(
    imap: IntersectionMap,
    path_index: Sequence[int] | np.ndarray,
    s_m: Sequence[float] | np.ndarray,
    v_mps: Sequence[float] | np.ndarray,
    k: int,
    *,
    follow: IdmParams = CAV_FOLLOW,
    a_min_mps2: float = -6.0,
    clear_speed_mps: float = CLEAR_SPEED_MPS,
) -> float | None:
    """The most [m/s^2] vehicle ``k`` may accelerate behind the vehicle ahead in its lane
    (the car-following law ``follow``, towards at least ``clear_speed_mps``;
    ``a_min_mps2`` when the two already overlap), or None with nobody ahead."""
    lead = leader_gap(imap, path_index, s_m, v_mps, k)
    if lead is None:
        return None
    gap, v_lead = lead
    if gap <= 0.0:
        return a_min_mps2
    v = float(v_mps[k])
    return float(follow.follow(v, v_lead, gap, max(v, clear_speed_mps, 0.1)))


def leader_of(
    imap: IntersectionMap,
    path_index: Sequence[int] | np.ndarray,
    s_m: Sequence[float] | np.ndarray,
    k: int,
) -> tuple[int, float] | None:
    """(index, bumper gap [m]) of the nearest vehicle ahead of ``k`` in a lane it shares
    (the conflict table's follow rows), or None."""
    ct = imap.conflicts
    best: tuple[int, float] | None = None
    for o in range(len(s_m)):
        if o == k:
            continue
        for r in ct.follows_for(int(path_index[k]), int(path_index[o])):
            c_me = s_m[k] - ct.follow_a_off[r]
            c_other = s_m[o] - ct.follow_b_off[r]
            if c_other <= c_me or not (ct.follow_lo[r] <= c_other <= ct.follow_hi[r]):
                continue
            gap = c_other - c_me - imap.vehicle_length_m
            if best is None or gap < best[1]:
                best = (o, float(gap))
    return best


def stop_before_next_zone(
    imap: IntersectionMap,
    path_index: Sequence[int] | np.ndarray,
    s_m: Sequence[float] | np.ndarray,
    v_mps: Sequence[float] | np.ndarray,
    *,
    margin_m: float = 0.5,
    a_min_mps2: float = -6.0,
    clear_speed_mps: float = CLEAR_SPEED_MPS,
    standing_mps: float = 1.0,
    follow: IdmParams = CAV_FOLLOW,
    clearing: Sequence[bool] | np.ndarray | None = None,
    holding: Sequence[bool] | np.ndarray | None = None,
    hold_s: float = HOLD_S,
) -> Fallback:
    """The fallback command of each vehicle among these (see the module's text).

    ``path_index``, ``s_m`` [m] and ``v_mps`` [m/s] (``clearing``, ``holding``) are per
    vehicle; only zones a vehicle shares with another one of the list, and that neither
    has passed, count.
    """
    path = np.asarray(path_index, dtype=np.intp)
    s = np.asarray(s_m, dtype=float)
    v = np.maximum(np.asarray(v_mps, dtype=float), 0.0)
    n = s.shape[0]
    ct = imap.conflicts
    next_in = np.full(n, np.inf)
    occupied_in = np.full(n, np.inf)  # entry of the nearest zone ahead someone is inside
    inside = np.zeros(n, dtype=bool)
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            rows = np.asarray(ct.zones_for(int(path[i]), int(path[j])), dtype=np.intp)
            if rows.size == 0:
                continue
            a_in, a_out = ct.zone_a_in[rows], ct.zone_a_out[rows]
            open_ = (s[i] < a_out) & (s[j] < ct.zone_b_out[rows])
            inside[i] |= bool(np.any(open_ & (s[i] >= a_in)))
            ahead = open_ & (s[i] < a_in)
            if ahead.any():
                next_in[i] = min(next_in[i], float(a_in[ahead].min()))
            taken = ahead & (s[j] >= ct.zone_b_in[rows]) & (v[j] < standing_mps)
            if taken.any():
                occupied_in[i] = min(occupied_in[i], float(a_in[taken].min()))
    to_zone = next_in - s  # > 0 where there is a zone ahead
    can_stop = v * v <= 2.0 * -a_min_mps2 * to_zone
    committed = inside | (np.isfinite(next_in) & ~can_stop)
    if clearing is not None:
        committed |= np.asarray(clearing, dtype=bool)
    stop_at = np.where(committed, occupied_in, next_in)  # where each one would stop
    room = stop_at - s - margin_m
    with np.errstate(invalid="ignore", divide="ignore"):
        # at the stop point (within 5 cm, or past it): stop now, hold still
        need = np.where(room > 0.05, np.maximum(-(v * v) / (2.0 * room), a_min_mps2), a_min_mps2)
        reachable = v * v <= 2.0 * -a_min_mps2 * np.maximum(stop_at - s, 0.0)
    go = follow.free_accel(v, np.maximum(v, clear_speed_mps))  # clear the box
    blocked = committed & np.isfinite(occupied_in)
    brake = np.where(v > 0.0, need, 0.0)  # to the stop point; held still once there
    accel = np.where(committed, go, np.where(np.isfinite(next_in), brake, 0.0))
    accel = np.where(blocked, np.where(reachable, brake, a_min_mps2), accel)
    if holding is not None:
        accel = np.where(np.asarray(holding, dtype=bool), -2.0 * v / hold_s, accel)
    for k in range(n):  # behind the vehicle ahead in its lane
        cap = follow_cap(imap, path, s, v, k, follow=follow, a_min_mps2=a_min_mps2,
                         clear_speed_mps=clear_speed_mps)  # fmt: skip
        if cap is not None:
            accel[k] = min(accel[k], cap)
    accel = np.maximum(accel, a_min_mps2)
    return Fallback(accel=accel, committed=committed, stop_at_m=stop_at - margin_m)
