"""The virtual fleet (``apg fleet``): a scenario's vehicles in real time over the bus.

The ground truth is a :class:`clients.world.World`, stepped every ``dt_s`` on the
monotonic clock (drift-free: step ``k`` is due at ``start + k * dt_s``).  After each step
every vehicle still inside the cooperation zone publishes its ``VehicleState`` — a pose
and a route intent, as a real vehicle would (:func:`clients.wire.state_message`) — over
the link it was given (Zenoh or Redis).  CAVs and connected HDVs apply the latest
advisory addressed to them while it is valid (``valid_until``, the RSU's wall clock),
refusing one from another RSU, dated in the future or claiming too long a validity
(:func:`clients.wire.advisory_problem`), and dropping every advisory the moment the
link sees the RSU vanish (Zenoh's liveliness);
without one a CAV brakes to stop before its next conflict zone
(:meth:`clients.drivers.CavDriver.fallback`) and a connected HDV drives as its human
would.  HDVs drive with the models of :mod:`clients.drivers`.

The fleet runs until every vehicle has left the cooperation zone or ``duration_s``.
``leave_ids`` are ids left to real vehicles: the fleet simulates none of them (a
scenario vehicle with such an id is dropped) — so a real CAV can join under its own id.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from pydantic import ValidationError

from clients.drivers import CavDriver, Driver
from clients.scenario import Scenario
from clients.wire import Link, advisory_problem, state_message
from clients.world import RunResult, World, drivers_for
from service import messages as msg
from solver.geometry import IntersectionMap

__all__ = ["Fleet", "FleetSummary"]

log = logging.getLogger("apg.fleet")


@dataclass
class FleetSummary:
    """What ``apg fleet --json`` prints (and ``apg demo`` builds on)."""

    vehicles: int
    cleared: int
    collisions: int
    mean_delay_s: float | None
    min_pet_s: float | None
    advisories_received: int
    fallbacks: int  # vehicle-steps a CAV drove on its own fallback (no valid advisory)
    fallback_advisories: int  # advisories the RSU sent in mode "fallback"
    rejected_advisories: int  # advisories that failed validation
    duration_s: float
    timed_out: bool

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class _Counts:
    received: int = 0
    rejected: int = 0
    fallback_mode: int = 0
    own_fallbacks: int = 0
    late_steps: int = 0  # steps that started more than a step late
    rsu_lost: int = 0  # times the link saw the RSU vanish (its advisories then dropped)


@dataclass
class Fleet:
    """One scenario's vehicles on ``link``; :meth:`run` drives them in real time."""

    imap: IntersectionMap
    scenario: Scenario
    link: Link
    seed: int = 0
    dt_s: float = 0.1
    duration_s: float = 120.0
    leave_ids: frozenset[str] = frozenset()
    record: bool = False  # keep :attr:`trace`: what each vehicle did and was told, per step
    world: World = field(init=False)
    drivers: list[Driver] = field(init=False)
    counts: _Counts = field(default_factory=_Counts, init=False)
    _latest: dict[int, msg.Advisory] = field(default_factory=dict, init=False, repr=False)
    _row: dict[str, int] = field(default_factory=dict, init=False, repr=False)
    _seq: np.ndarray = field(init=False, repr=False)
    trace: list[dict[str, Any]] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        kept = tuple(v for v in self.scenario.vehicles if v.vehicle_id not in self.leave_ids)
        if not kept:
            raise ValueError("the scenario has no vehicle left to simulate")
        self.scenario = Scenario(self.scenario.seed, kept)
        self.world = World(self.imap, self.scenario, dt_s=self.dt_s, time_limit_s=1e9)
        self.drivers = drivers_for(self.scenario, self.seed)
        for driver in self.drivers:
            if isinstance(driver, CavDriver):
                driver.stale_ticks = 0  # the advisory's valid_until decides, not a count
        self._row = {vid: k for k, vid in enumerate(self.world.ids)}
        self._seq = np.zeros(self.world.n_vehicles, dtype=np.int64)

    # -- advisories ---------------------------------------------------------------------
    def on_advisory(self, raw: bytes) -> None:
        """Keep the newest valid advisory per vehicle; a bad one is counted and dropped."""
        try:
            adv = msg.Advisory.model_validate_json(raw)
        except ValidationError as exc:
            self.counts.rejected += 1
            log.warning("advisory rejected: %s", exc.errors()[0].get("msg", exc))
            return
        k = self._row.get(adv.vehicle_id)
        if k is None:
            return
        why = advisory_problem(adv, time.time(), getattr(self.link, "rsu_id", None))
        if why:
            self.counts.rejected += 1
            log.warning("advisory for %s refused: %s", adv.vehicle_id, why)
            return
        self.counts.received += 1
        self.counts.fallback_mode += adv.mode == "fallback"
        old = self._latest.get(k)
        if old is None or adv.t >= old.t:
            self._latest[k] = adv

    def on_rsu(self, alive: bool) -> None:
        """The link saw the RSU come or go: once it has gone, no advisory of it is acted
        on any more (each CAV falls back at once, not when its last advisory expires)."""
        if not alive:
            self.counts.rsu_lost += 1
            self._latest.clear()
            log.warning("the RSU has gone: every CAV on its own fallback until it is back")

    def _advice(self, now_wall: float) -> dict[int, float]:
        out: dict[int, float] = {}
        for k, adv in self._latest.items():
            if now_wall <= adv.valid_until:
                out[k] = adv.acceleration
        return out

    # -- the loop -----------------------------------------------------------------------
    async def run(self, on_step: Callable[[Fleet], None] | None = None) -> RunResult:
        """Drive until every vehicle has left the cooperation zone, or ``duration_s``."""
        world = self.world
        for k, vid in enumerate(world.ids):
            if world.kinds[k] != "hdv":
                await self.link.subscribe_advisories(vid, self.on_advisory)
        await self.link.watch_rsu(self.on_rsu)
        start = time.monotonic()
        step = 0
        await self._publish()
        while not world.all_out_of_zone() and world.t < self.duration_s - 1e-9:
            due = start + (step + 1) * self.dt_s
            delay = due - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            elif -delay > self.dt_s:
                self.counts.late_steps += 1
            now_wall = time.time()
            advice = self._advice(now_wall)
            if self.record:
                self._note(now_wall, advice)
            accel = np.empty(world.n_vehicles)
            for k, driver in enumerate(self.drivers):
                given = advice.get(k) if world.kinds[k] != "hdv" else None
                if world.kinds[k] == "cav" and given is None:
                    self.counts.own_fallbacks += int(world.s[k] < world.zone_exit_m[k])
                accel[k] = driver.act(k, world, given, step)
            world.step(accel)
            step += 1
            await self._publish()
            if on_step is not None:
                on_step(self)
        return world.result()

    def _note(self, now_wall: float, advice: dict[int, float]) -> None:
        """One step of :attr:`trace`: the time, each vehicle's arc length, speed and
        acceleration, and what it was told (its advisory's mode and age [s], or None
        where it has no valid one and drives on its own)."""
        w = self.world
        told = [(self._latest[k].mode, round(now_wall - self._latest[k].t, 3))
                if k in advice else None for k in range(w.n_vehicles)]  # fmt: skip
        self.trace.append({"t": round(float(w.t), 2), "s": np.round(w.s, 2).tolist(),
                           "v": np.round(w.v, 2).tolist(), "a": np.round(w.a, 2).tolist(),
                           "told": told})  # fmt: skip

    async def _publish(self) -> None:
        world = self.world
        now = time.time()
        for k in np.flatnonzero(world.s < world.zone_exit_m):
            self._seq[k] += 1
            state = state_message(
                self.imap,
                world.ids[k],
                world.kinds[k],
                int(world.path_index[k]),
                float(world.s[k]),
                float(world.v[k]),
                float(world.a[k]),
                int(self._seq[k]),
                now,
            )
            try:
                await self.link.publish_state(world.ids[k], msg.encode(state))
            except Exception as exc:  # a transport hiccup must not stop the fleet
                log.warning("state of %s not sent: %s", world.ids[k], exc)

    # -- the outcome --------------------------------------------------------------------
    def summary(self, result: RunResult) -> FleetSummary:
        out_of_box = ~np.isnan(result.box_exit_s)
        pets = [e.pet_s for e in result.pet]
        delays = result.delay_s[out_of_box]
        return FleetSummary(
            vehicles=self.world.n_vehicles,
            cleared=int(out_of_box.sum()),
            collisions=len(result.collisions),
            mean_delay_s=float(np.mean(delays)) if delays.size else None,
            min_pet_s=float(min(pets)) if pets else None,
            advisories_received=self.counts.received,
            fallbacks=self.counts.own_fallbacks,
            fallback_advisories=self.counts.fallback_mode,
            rejected_advisories=self.counts.rejected,
            duration_s=float(self.world.t),
            timed_out=not self.world.all_out_of_zone(),
        )

    def progress(self) -> dict[str, int]:
        """Vehicles, cleared (out of the junction box), collisions, so far."""
        world = self.world
        return {
            "vehicles": world.n_vehicles,
            "cleared": int(np.sum(world.s >= world.box_exit_m)),
            "collisions": world.n_collisions,
        }
