"""The safe command when there is no good plan: stop before the next conflict zone.

Used by the RSU when a solve overruns its budget or returns an infeasible plan, and by
a vehicle that has no fresh advisory.  A vehicle already inside one of its zones, or
too close and too fast to stop before the next one with ``a_min_mps2``, is committed:
it keeps its speed and clears the zone (braking there would leave it standing in the
others' way).  Everyone else brakes at the constant deceleration that stops it
``margin_m`` before the next zone, and holds still once stopped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.geometry import IntersectionMap

__all__ = ["Fallback", "stop_before_next_zone"]


@dataclass(frozen=True)
class Fallback:
    """Per vehicle: the command [m/s^2], whether it is committed, and the arc length [m]
    of the zone entry it stops before (inf: no zone ahead)."""

    accel: np.ndarray
    committed: np.ndarray
    stop_at_m: np.ndarray


def stop_before_next_zone(
    imap: IntersectionMap,
    path_index: Sequence[int] | np.ndarray,
    s_m: Sequence[float] | np.ndarray,
    v_mps: Sequence[float] | np.ndarray,
    *,
    margin_m: float = 0.5,
    a_min_mps2: float = -6.0,
) -> Fallback:
    """The fallback command of each vehicle among these (zones shared with the others).

    ``path_index``, ``s_m`` [m] and ``v_mps`` [m/s] are per vehicle; only zones a
    vehicle shares with another one of the list, and that neither has passed, count.
    """
    path = np.asarray(path_index, dtype=np.intp)
    s = np.asarray(s_m, dtype=float)
    v = np.maximum(np.asarray(v_mps, dtype=float), 0.0)
    n = s.shape[0]
    ct = imap.conflicts
    next_in = np.full(n, np.inf)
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
    to_zone = next_in - s  # > 0 where there is a zone ahead
    committed = inside | (np.isfinite(next_in) & (v * v > 2.0 * -a_min_mps2 * to_zone))
    room = to_zone - margin_m
    with np.errstate(invalid="ignore", divide="ignore"):
        # at the stop point (within 5 cm, or past it): stop now, hold still
        need = np.where(room > 0.05, np.maximum(-(v * v) / (2.0 * room), a_min_mps2), a_min_mps2)
    accel = np.where(np.isfinite(next_in) & ~committed & (v > 0.0), need, 0.0)
    return Fallback(accel=accel, committed=committed, stop_at_m=next_in - margin_m)
