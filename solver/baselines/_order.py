"""Who has to pass before whom: the pairwise relations the passing-order baselines
(``idfst``, ``mcts``) reason with, as dense (N, N) tables over the vehicles of a tick.

Two relations order vehicles at the intersection: sharing a conflict zone that neither
has left (crossing or merge, from :func:`solver.baselines.conflict_view`), and driving
in the same inbound lane before the two paths diverge (the map's follow rows with an
open lower bound), where the one behind can never pass first.  Matrices keep the row
order of the tick's vehicles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.baselines import conflict_view
from solver.geometry import IntersectionMap
from solver.planning import VehicleSnapshot

__all__ = ["Relations", "relations"]


@dataclass(frozen=True)
class Relations:
    """Pairwise relations of one tick's vehicles, rows and columns in snapshot order.

    ``zone[i, j]``: i and j share a zone neither has left (symmetric);
    ``zone_in_m[i, j]`` / ``zone_out_m[i, j]``: that zone's stretch on i's path [m of arc
    length], NaN without a zone.  ``lane_lead[f, l]``: l drives ahead of f in the same
    inbound lane and has not yet diverged from it; f's lane coordinate is
    ``s[f] - lane_off_m[f, l]`` and the relation holds while l's coordinate is below
    ``lane_hi_m[f, l]`` [m].  ``to_box_m``: distance to the junction box [m], negative
    inside it (the virtual-rotation coordinate).  ``hdv``: the vehicles the RSU cannot
    command (kind "hdv"; a connected HDV receives advisories and counts as commanded).
    """

    zone: np.ndarray
    zone_in_m: np.ndarray
    zone_out_m: np.ndarray
    lane_lead: np.ndarray
    lane_off_m: np.ndarray
    lane_hi_m: np.ndarray
    to_box_m: np.ndarray
    hdv: np.ndarray

    @property
    def n(self) -> int:
        return int(self.to_box_m.shape[0])


def relations(imap: IntersectionMap, vehicles: Sequence[VehicleSnapshot]) -> Relations:
    """The tick's :class:`Relations` (a loop over pairs: N is at most a few dozen)."""
    n = len(vehicles)
    zone = np.zeros((n, n), dtype=bool)
    z_in = np.full((n, n), np.nan)
    z_out = np.full((n, n), np.nan)
    for zp in conflict_view(imap, vehicles):  # at most one zone per pair of paths
        zone[zp.i, zp.j] = zone[zp.j, zp.i] = True
        z_in[zp.i, zp.j], z_out[zp.i, zp.j] = zp.i_in, zp.i_out
        z_in[zp.j, zp.i], z_out[zp.j, zp.i] = zp.j_in, zp.j_out
    ct = imap.conflicts
    lead = np.zeros((n, n), dtype=bool)
    off = np.zeros((n, n))
    hi = np.full((n, n), np.inf)
    s = np.array([v.s_m for v in vehicles], dtype=float)
    for f, vf in enumerate(vehicles):
        for l, vl in enumerate(vehicles):
            if f == l:
                continue
            rows = ct.follows_for(vf.path_index, vl.path_index)
            rows = rows[np.isneginf(ct.follow_lo[rows])]  # same inbound lane
            if rows.size == 0:
                continue
            r = int(rows[0])
            c_f = s[f] - ct.follow_a_off[r]
            c_l = s[l] - ct.follow_b_off[r]
            ahead = c_l > c_f or (c_l == c_f and l < f)
            if ahead and c_l < ct.follow_hi[r]:
                lead[f, l] = True
                off[f, l], off[l, f] = ct.follow_a_off[r], ct.follow_b_off[r]
                hi[f, l] = ct.follow_hi[r]
    to_box = np.array([imap.paths[v.path_index].box_entry_s - v.s_m for v in vehicles], dtype=float)
    hdv = np.array([v.kind == "hdv" for v in vehicles], dtype=bool)
    return Relations(zone, z_in, z_out, lead, off, hi, to_box, hdv)
