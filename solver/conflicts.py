"""The conflict table: where two lane paths conflict, computed from their geometry.

Per ordered pair of paths: crossing zones, merge zones (two paths into one exit lane) and
following relations (a shared inbound lane until the paths diverge, a shared exit lane
after a merge, the same route), each with the arc-length positions on both paths.  See
:meth:`ConflictTable.from_paths` for the rules and parameters (DESIGN.md section 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.paths import SPACING_M, LanePath

__all__ = ["KIND_CROSSING", "KIND_MERGE", "ConflictTable"]

FArr = NDArray[np.float64]
IArr = NDArray[np.intp]

KIND_CROSSING = 0
KIND_MERGE = 1
_EMPTY = np.empty(0, dtype=np.intp)


@dataclass(frozen=True, eq=False)
class ConflictTable:
    """Pairwise relations between paths, one row per ORDERED pair (both (a, b) and (b, a)).

    Zones (``zone_*``): crossing (kind 0) or merge (kind 1); ``[in, out]`` is the stretch of
    arc length [m] on each path, already widened by ``margin_m``; ``cp`` the crossing or merge
    point. Follows (``follow_*``): the shared coordinate ``c = s - off`` [m] is common to
    both paths; the gap constraint applies while the leader's ``c`` is in ``[lo, hi]``.
    """

    zone_pa: IArr
    zone_pb: IArr
    zone_kind: IArr
    zone_a_in: FArr
    zone_a_out: FArr
    zone_b_in: FArr
    zone_b_out: FArr
    zone_a_cp: FArr
    zone_b_cp: FArr
    follow_pa: IArr
    follow_pb: IArr
    follow_a_off: FArr
    follow_b_off: FArr
    follow_lo: FArr
    follow_hi: FArr
    proximity_m: float = 3.5
    margin_m: float = 3.0
    _zone_index: dict[tuple[int, int], IArr] = field(init=False, repr=False)
    _follow_index: dict[tuple[int, int], IArr] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_zone_index", _group(self.zone_pa, self.zone_pb))
        object.__setattr__(self, "_follow_index", _group(self.follow_pa, self.follow_pb))

    @property
    def n_zones(self) -> int:
        return int(self.zone_pa.size)

    @property
    def n_follows(self) -> int:
        return int(self.follow_pa.size)

    def zones_for(self, pa: int, pb: int) -> IArr:
        """Zone row indices for the ordered pair (pa, pb); empty if none."""
        return self._zone_index.get((int(pa), int(pb)), _EMPTY)

    def follows_for(self, pa: int, pb: int) -> IArr:
        """Follow row indices for the ordered pair (pa, pb); empty if none."""
        return self._follow_index.get((int(pa), int(pb)), _EMPTY)

    @classmethod
    def from_paths(
        cls,
        paths: tuple[LanePath, ...],
        vehicle_length_m: float,
        box_half_m: float,
        *,
        proximity_m: float = 3.5,
        margin_m: float | None = None,
        diverge_m: float | None = None,
        search_half_m: float | None = None,
    ) -> ConflictTable:
        """Compute the table from the centrelines (DESIGN.md section 2).

        Parameters:
            proximity_m: a point of path a is "near" b when within this distance [m] of b's
                centreline (point-to-segment distance on the dense polylines).
            margin_m: zone widening at both ends [m]; default 1 m + half a car length.
            diverge_m: separation [m] beyond which two same-lane paths have diverged;
                default ``proximity_m``. ``s_div`` is where BOTH paths are farther than
                this from the other's centreline (the later of the two).
            search_half_m: only samples with max(|x|, |y|) <= this [m] are searched for
                crossings, merges and divergence; default box half-width + 5 m.

        Rules, for each unordered pair {a, b} (rows are emitted for both orders):
            * same entry leg and inbound lane: FOLLOW, off 0, lo -inf, hi s_div + length;
            * same exit leg and outbound lane: MERGE zone over the converging run (within
              ``proximity_m``) up to the merge point (box exit, where the connectors join
              the exit lane), widened; cp = merge point; plus a FOLLOW in exit-lane
              coordinates (off = merge point, lo 0, hi +inf);
            * otherwise each run of a within ``proximity_m`` of b is a CROSSING zone, cp =
              a's closest approach (the crossing point) and its projection on b;
            * a == b: the trivial FOLLOW (off 0, lo -inf, hi +inf).
        """
        margin = 1.0 + 0.5 * vehicle_length_m if margin_m is None else float(margin_m)
        div_thr = proximity_m if diverge_m is None else float(diverge_m)
        zones: list[tuple[int, int, int, float, float, float, float, float, float]] = []
        follows: list[tuple[int, int, float, float, float, float]] = []
        half = box_half_m + 5.0 if search_half_m is None else float(search_half_m)
        region = [np.flatnonzero(np.max(np.abs(p.xy), axis=1) <= half) for p in paths]
        for a in paths:
            follows.append((a.index, a.index, 0.0, 0.0, -math.inf, math.inf))
        n = len(paths)
        for i in range(n):
            for j in range(i + 1, n):
                a, b = paths[i], paths[j]
                ka, kb = region[i], region[j]
                da, sa_b = _near(a.xy[ka], b, kb)  # distance of a's samples to b, proj on b
                db, _ = _near(b.xy[kb], a, ka)
                s_a, s_b = a.s[ka], b.s[kb]
                if a.entry == b.entry and a.lane_in == b.lane_in:
                    s_div = max(_last_near(s_a, da, div_thr), _last_near(s_b, db, div_thr))
                    hi = s_div + vehicle_length_m
                    follows.append((i, j, 0.0, 0.0, -math.inf, hi))
                    follows.append((j, i, 0.0, 0.0, -math.inf, hi))
                    continue
                if a.exit == b.exit and a.lane_out == b.lane_out:
                    ma, mb = a.box_exit_s, b.box_exit_s
                    a_in = _run_start(s_a, da, proximity_m, ma)
                    b_in = _run_start(s_b, db, proximity_m, mb)
                    za = (max(a_in - margin, 0.0), min(ma + margin, a.length_m))
                    zb = (max(b_in - margin, 0.0), min(mb + margin, b.length_m))
                    zones.append((i, j, KIND_MERGE, *za, *zb, ma, mb))
                    zones.append((j, i, KIND_MERGE, *zb, *za, mb, ma))
                    follows.append((i, j, ma, mb, 0.0, math.inf))
                    follows.append((j, i, mb, ma, 0.0, math.inf))
                    continue
                for lo_a, hi_a, k in _runs(s_a, da, proximity_m):
                    cp_a, cp_b = _refine_cp(a, b, float(s_a[k]), float(sa_b[k]))
                    run_b = _run_containing(s_b, db, proximity_m, cp_b)
                    if run_b is None:  # pragma: no cover - geometry guarantees a run
                        continue
                    za = (max(lo_a - margin, 0.0), min(hi_a + margin, a.length_m))
                    zb = (max(run_b[0] - margin, 0.0), min(run_b[1] + margin, b.length_m))
                    zones.append((i, j, KIND_CROSSING, *za, *zb, cp_a, cp_b))
                    zones.append((j, i, KIND_CROSSING, *zb, *za, cp_b, cp_a))
        z = np.array(zones, dtype=float).reshape(-1, 9)
        f = np.array(follows, dtype=float).reshape(-1, 6)
        cols: dict[str, Any] = {
            **{f"zone_{k}": z[:, c].copy() for c, k in enumerate(_ZONE_COLS)},
            **{f"follow_{k}": f[:, c].copy() for c, k in enumerate(_FOLLOW_COLS)},
        }
        for name in ("zone_pa", "zone_pb", "zone_kind", "follow_pa", "follow_pb"):
            cols[name] = cols[name].astype(np.intp)
        return cls(**cols, proximity_m=float(proximity_m), margin_m=margin)


_ZONE_COLS = ("pa", "pb", "kind", "a_in", "a_out", "b_in", "b_out", "a_cp", "b_cp")
_FOLLOW_COLS = ("pa", "pb", "a_off", "b_off", "lo", "hi")


def _group(pa: IArr, pb: IArr) -> dict[tuple[int, int], IArr]:
    out: dict[tuple[int, int], list[int]] = {}
    for r, (a, b) in enumerate(zip(pa.tolist(), pb.tolist(), strict=True)):
        out.setdefault((a, b), []).append(r)
    return {k: np.array(v, dtype=np.intp) for k, v in out.items()}


def _near(pts: FArr, b: LanePath, kb: IArr) -> tuple[FArr, FArr]:
    """Distance [m] of each point to b's polyline restricted to kb, and the projection's s on b.

    All (point, segment) pairs at once, expanded into matrix products.
    """
    a0 = b.xy[kb[:-1]]
    d = b.xy[kb[1:]] - a0
    seg2 = np.einsum("ij,ij->i", d, d)
    rel_d = pts @ d.T - np.einsum("ij,ij->i", a0, d)  # (P, S): (p - a) . d
    t = np.clip(rel_d / seg2, 0.0, 1.0)
    rel2 = (
        np.einsum("ij,ij->i", pts, pts)[:, None]
        - 2.0 * (pts @ a0.T)
        + np.einsum("ij,ij->i", a0, a0)[None, :]
    )
    dist2 = rel2 - 2.0 * t * rel_d + t * t * seg2
    k = np.argmin(dist2, axis=1)
    rows = np.arange(pts.shape[0])
    s0 = b.s[kb[:-1]][k]
    s1 = b.s[kb[1:]][k]
    return np.sqrt(np.maximum(dist2[rows, k], 0.0)), s0 + t[rows, k] * (s1 - s0)


def _refine_cp(a: LanePath, b: LanePath, sa: float, sb: float) -> tuple[float, float]:
    """Exact centreline intersection near (sa, sb) [m] if the segments cross, else (sa, sb)."""
    ia = np.flatnonzero(np.abs(a.s - sa) <= 1.0)
    ib = np.flatnonzero(np.abs(b.s - sb) <= 1.0)
    ia, ib = ia[ia < len(a.s) - 1], ib[ib < len(b.s) - 1]
    p, r = a.xy[ia][:, None, :], (a.xy[ia + 1] - a.xy[ia])[:, None, :]
    q, w = b.xy[ib][None, :, :], (b.xy[ib + 1] - b.xy[ib])[None, :, :]
    den = r[..., 0] * w[..., 1] - r[..., 1] * w[..., 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = (qp[..., 0] * w[..., 1] - qp[..., 1] * w[..., 0]) / den
        uu = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / den
    ok = (np.abs(den) > 1e-12) & (tt >= 0) & (tt <= 1) & (uu >= 0) & (uu <= 1)
    if not ok.any():
        return sa, sb
    i, j = np.argwhere(ok)[0]
    ka, kb = ia[i], ib[j]
    return (
        float(a.s[ka] + tt[i, j] * (a.s[ka + 1] - a.s[ka])),
        float(b.s[kb] + uu[i, j] * (b.s[kb + 1] - b.s[kb])),
    )


def _cross(s: FArr, d: FArr, thr: float, i: int) -> float:
    """s [m] where d crosses thr between samples i and i+1 (linear interpolation)."""
    d0, d1 = d[i], d[i + 1]
    w = 0.5 if d1 == d0 else float(np.clip((thr - d0) / (d1 - d0), 0.0, 1.0))
    return float(s[i] + w * (s[i + 1] - s[i]))


def _runs(s: FArr, d: FArr, thr: float) -> list[tuple[float, float, int]]:
    """Maximal runs where d < thr: (s_in, s_out, index of the minimum of d in the run)."""
    near = d < thr
    if not near.any():
        return []
    edges = np.flatnonzero(np.diff(near.astype(np.int8)))
    starts = [0] if near[0] else []
    ends: list[int] = []
    for e in edges.tolist():
        (ends if near[e] else starts).append(e if near[e] else e + 1)
    if near[-1]:
        ends.append(len(d) - 1)
    out = []
    for i0, i1 in zip(starts, ends, strict=True):
        lo = float(s[i0]) if i0 == 0 else _cross(s, d, thr, i0 - 1)
        hi = float(s[i1]) if i1 == len(d) - 1 else _cross(s, d, thr, i1)
        out.append((lo, hi, i0 + int(np.argmin(d[i0 : i1 + 1]))))
    return out


def _run_containing(s: FArr, d: FArr, thr: float, s_q: float) -> tuple[float, float] | None:
    for lo, hi, _ in _runs(s, d, thr):
        if lo - SPACING_M <= s_q <= hi + SPACING_M:
            return lo, hi
    return None


def _run_start(s: FArr, d: FArr, thr: float, s_merge: float) -> float:
    """Start [m] of the near-run that reaches the merge point s_merge."""
    run = _run_containing(s, d, thr, s_merge)
    return s_merge if run is None else run[0]


def _last_near(s: FArr, d: FArr, thr: float) -> float:
    """Last s [m] where d <= thr (divergence point of two paths starting together)."""
    near = np.flatnonzero(d <= thr)
    if near.size == 0:
        return float(s[0])
    i = int(near[-1])
    return float(s[i]) if i == len(d) - 1 else _cross(s, d, thr, i)
