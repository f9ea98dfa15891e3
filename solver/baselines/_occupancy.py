"""Same-lane relations of a tick's vehicles, for the baselines that follow real leaders.

:func:`solver.baselines.conflict_view` lists the conflict zones two vehicles cross; a
vehicle also has real leaders, in its inbound lane until the paths diverge, in its exit
lane after a merge, on its own route.  The map's follow rows give each such pair a shared
coordinate ``c = s - off`` [m] and the window ``[lo, hi]`` of the leader's ``c`` in which
the relation holds (``solver.conflicts.ConflictTable``).  Who leads is read from the
positions at the moment asked: two vehicles in one lane do not overtake.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from solver.geometry import IntersectionMap
from solver.planning import VehicleSnapshot

__all__ = ["LaneLinks", "lane_links"]


@dataclass(frozen=True)
class LaneLinks:
    """One row per same-lane relation: ``follower`` behind ``leader`` (rows of the tick),
    their offsets into the shared coordinate and the leader's window [m]."""

    follower: np.ndarray
    leader: np.ndarray
    off_follower_m: np.ndarray
    off_leader_m: np.ndarray
    lo_m: np.ndarray
    hi_m: np.ndarray

    @property
    def size(self) -> int:
        return int(self.follower.size)

    def _col(self, x: np.ndarray, like: np.ndarray) -> np.ndarray:
        """Per-row constants shaped to broadcast against ``like`` (rows first)."""
        return x.reshape(x.shape + (1,) * (like.ndim - 1))

    def gap_m(self, s_follower: np.ndarray, s_leader: np.ndarray, length_m: float) -> np.ndarray:
        """Bumper gap [m] for positions of the followers and leaders (rows first, any
        trailing time axis)."""
        c_f = s_follower - self._col(self.off_follower_m, s_follower)
        c_l = s_leader - self._col(self.off_leader_m, s_leader)
        return np.asarray(c_l - c_f - length_m)

    def active(self, s_leader: np.ndarray) -> np.ndarray:
        """Whether each relation holds with the leaders at ``s_leader`` [m]."""
        c_l = s_leader - self._col(self.off_leader_m, s_leader)
        return np.asarray(
            (c_l >= self._col(self.lo_m, s_leader)) & (c_l <= self._col(self.hi_m, s_leader))
        )


def lane_links(
    imap: IntersectionMap, vehicles: Sequence[VehicleSnapshot], s_m: np.ndarray | None = None
) -> LaneLinks:
    """Every same-lane pair of ``vehicles``, the one ahead (larger shared coordinate at
    ``s_m``, default the snapshot's positions; ties to the lower row) as the leader."""
    ct = imap.conflicts
    s = np.array([v.s_m for v in vehicles], dtype=float) if s_m is None else np.asarray(s_m)
    rows: list[tuple[int, int, float, float, float, float]] = []
    for i, vi in enumerate(vehicles):
        for j in range(i + 1, len(vehicles)):
            for r in ct.follows_for(vi.path_index, vehicles[j].path_index):
                off_i, off_j = float(ct.follow_a_off[r]), float(ct.follow_b_off[r])
                lo, hi = float(ct.follow_lo[r]), float(ct.follow_hi[r])
                if s[j] - off_j > s[i] - off_i:
                    rows.append((i, j, off_i, off_j, lo, hi))
                else:
                    rows.append((j, i, off_j, off_i, lo, hi))
    arr = np.array(rows, dtype=float).reshape(-1, 6)
    return LaneLinks(
        follower=arr[:, 0].astype(np.intp),
        leader=arr[:, 1].astype(np.intp),
        off_follower_m=arr[:, 2].copy(),
        off_leader_m=arr[:, 3].copy(),
        lo_m=arr[:, 4].copy(),
        hi_m=arr[:, 5].copy(),
    )
