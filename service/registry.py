"""What the RSU knows of each vehicle: its latest state, map-matched to a path.

* **Ordering**: a state replaces the vehicle's current one only with a higher ``seq``;
  an older or repeated one is rejected as ``stale_seq`` (a replay, or a reordering on
  the way).  A vehicle not heard from for ``stale_after_s`` starts afresh, so one whose
  on-board unit restarted (``seq`` from 0 again) is taken back.
* **Map matching**: (x, y, heading, entry, exit, lane) onto the map's routes through
  :meth:`solver.geometry.IntersectionMap.match`; a pose farther than ``max_lateral_m``
  from every route of its intent, or heading more than ``max_heading_error_rad`` off
  the route it matched (by default no heading is refused), is rejected as ``off_map``.
* **Staleness**: the snapshot leaves out a vehicle not heard from for ``stale_after_s``;
  :meth:`Registry.prune` forgets it.
* **Cooperation zone**: the snapshot holds the vehicles within the map's cooperation
  radius of the junction box, on their approach or on their exit road; one past its
  zone's end has exited (it stays listed, flagged, until it goes stale).
* **Now**: each snapshot extrapolates a state from its arrival to the tick with the
  reported speed and acceleration (constant acceleration, no reversing): at 10 Hz
  that is at most a few centimetres and keeps every vehicle at one instant.

Times here are the RSU's monotonic clock [s]; ``t`` in a message is the sender's UNIX
time and is only reported back, never compared with the RSU's clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from service.errors import Rejected
from service.messages import VehicleState
from solver.geometry import IntersectionMap
from solver.planning import VehicleSnapshot

__all__ = ["Registry", "Tracked"]


@dataclass(frozen=True)
class Tracked:
    """One vehicle's latest accepted state and where it is on the map."""

    state: VehicleState
    received_s: float  # RSU monotonic time of arrival [s]
    path_index: int
    route_id: str
    s_m: float  # arc length along the path at arrival [m]
    lateral_m: float  # signed offset from the path's centre line [m]
    in_zone: bool  # inside the cooperation zone at arrival
    exited: bool  # past the end of the cooperation zone

    def extrapolated(self, now_s: float) -> tuple[float, float]:
        """(s [m], v [m/s]) at ``now_s``, constant reported acceleration, no reversing."""
        dt = max(now_s - self.received_s, 0.0)
        v, a = self.state.v, self.state.a
        if a < 0.0 and v + a * dt < 0.0:
            dt = v / -a
        return self.s_m + v * dt + 0.5 * a * dt * dt, max(v + a * dt, 0.0)


class Registry:
    """Latest state per vehicle (see the module docstring)."""

    def __init__(
        self,
        imap: IntersectionMap,
        *,
        stale_after_s: float = 1.0,
        max_lateral_m: float = 5.0,
        max_heading_error_rad: float = math.pi,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.imap = imap
        self.stale_after_s = stale_after_s
        self.max_lateral_m = max_lateral_m
        self.max_heading_error_rad = max_heading_error_rad
        self.clock = clock
        self._vehicles: dict[str, Tracked] = {}
        self._zone = [imap.cooperation_zone_m(p.index) for p in imap.paths]

    def __len__(self) -> int:
        return len(self._vehicles)

    def warm_up(self) -> None:
        """Map-match one pose, so that the first real state does not wait for the
        matcher's compiled kernel to load (its arrival time is taken before matching)."""
        path = self.imap.paths[0]
        x, y, heading = path.pose(0.5 * path.length_m)
        self.imap.match(float(x), float(y), float(heading), path.entry, path.exit)

    def ingest(self, state: VehicleState, now_s: float | None = None) -> Tracked:
        """Accept ``state`` or raise :class:`Rejected` (``stale_seq``, ``off_map``)."""
        now = self.clock() if now_s is None else now_s
        old = self._vehicles.get(state.vehicle_id)
        fresh = old is not None and now - old.received_s <= self.stale_after_s
        if old is not None and fresh and state.seq <= old.state.seq:
            raise Rejected(
                "stale_seq",
                f"seq {state.seq} is not after {old.state.seq} (a replayed or reordered message)",
                state.vehicle_id,
            )
        try:
            m = self.imap.match(
                state.x,
                state.y,
                state.heading,
                state.entry,
                state.exit,
                state.lane,
                max_lateral_m=self.max_lateral_m,
            )
        except (KeyError, ValueError) as exc:
            detail = exc.args[0] if exc.args else str(exc)
            raise Rejected("off_map", str(detail), state.vehicle_id) from None
        if abs(m.heading_err_rad) > self.max_heading_error_rad:
            raise Rejected(
                "off_map",
                f"heading {math.degrees(state.heading):.0f} deg is "
                f"{math.degrees(abs(m.heading_err_rad)):.0f} deg off route "
                f"{self.imap.paths[m.path_index].route_id} "
                f"(limit {math.degrees(self.max_heading_error_rad):.0f} deg)",
                state.vehicle_id,
            )
        lo, hi = self._zone[m.path_index]
        tracked = Tracked(
            state=state,
            received_s=now,
            path_index=m.path_index,
            route_id=self.imap.paths[m.path_index].route_id,
            s_m=m.s_m,
            lateral_m=m.lateral_m,
            in_zone=lo <= m.s_m < hi,
            exited=m.s_m >= hi,
        )
        self._vehicles[state.vehicle_id] = tracked
        return tracked

    def get(self, vehicle_id: str) -> Tracked | None:
        return self._vehicles.get(vehicle_id)

    def vehicles(self) -> list[Tracked]:
        """Every vehicle known, stale ones included, by id."""
        return [self._vehicles[k] for k in sorted(self._vehicles)]

    def is_stale(self, tracked: Tracked, now_s: float | None = None) -> bool:
        now = self.clock() if now_s is None else now_s
        return now - tracked.received_s > self.stale_after_s

    def snapshot(self, now_s: float | None = None) -> list[VehicleSnapshot]:
        """The planner's view at ``now_s``: fresh vehicles inside the cooperation zone,
        extrapolated to ``now_s``, by id."""
        now = self.clock() if now_s is None else now_s
        out = []
        for vid in sorted(self._vehicles):
            tr = self._vehicles[vid]
            if self.is_stale(tr, now):
                continue
            s, v = tr.extrapolated(now)
            lo, hi = self._zone[tr.path_index]
            if not lo <= s < hi:
                continue
            out.append(
                VehicleSnapshot(vid, tr.state.kind, tr.path_index, s, v, tr.state.a, tr.state.seq)
            )
        return out

    def prune(self, now_s: float | None = None) -> list[str]:
        """Forget the vehicles gone stale; returns their ids."""
        now = self.clock() if now_s is None else now_s
        gone = [k for k, tr in self._vehicles.items() if self.is_stale(tr, now)]
        for k in gone:
            del self._vehicles[k]
        return gone
