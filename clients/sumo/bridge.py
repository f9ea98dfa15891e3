"""The co-simulation bridge: SUMO drives the humans, the RSU's advisories the CAVs.

:class:`SumoBridge` steps a SUMO simulation (through TraCI, or libsumo in this process:
the same API) every ``step_s`` and, in real time, is the vehicles' side of a transport
as the virtual fleet is:

* every vehicle SUMO has on the map publishes its :class:`~service.messages.VehicleState`
  each step: SUMO's own position (moved from its front bumper to the vehicle's centre,
  where the project puts a vehicle, and into the RSU's frame by the network's offset),
  heading (SUMO's degrees clockwise from north turned into radians counter-clockwise
  from east), speed and acceleration, and the
  approach, exit and lane of its route (:class:`~clients.sumo.net.NetMap`);
* each CAV acts on its latest valid advisory (the RSU's, ``valid_until`` not passed,
  :func:`clients.wire.advisory_problem` clear): its next speed is ``v + a * dt`` for
  the advisory's acceleration, set with a speed mode that ignores the junction's right
  of way (the RSU decides who goes first) but keeps SUMO's physics and its safe
  following distance.  Without one, it is SUMO's again (speed mode back to the default:
  it yields by the junction's rule), which is the CAV's own fallback here;
* a connected human (``chdv``) follows its advisory each step with probability
  ``compliance``, else drives as SUMO's human does; a human (``hdv``) is SUMO's alone.

Collisions come from SUMO (``--collision.check-junctions``; the bridge counts each
collision SUMO reports, and which of them were on the junction's internal lanes).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import random
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from clients.sumo.net import NetMap
from clients.wire import Link, advisory_problem
from service import messages as msg
from solver.geometry import IntersectionMap

__all__ = ["CAV_SPEED_MODE", "DEFAULT_SPEED_MODE", "BridgeResult", "SumoBridge", "sumo_command"]

log = logging.getLogger("apg.sumo")

CAV_SPEED_MODE = 0b100111
"""SUMO speed mode of a CAV under an advisory: safe speed, maximum acceleration and
deceleration kept (bits 0-2), the junction's right of way not (bit 3 off, bit 5 on)."""
DEFAULT_SPEED_MODE = 0b011111
"""SUMO's default: everything checked, right of way included."""


def sumo_command(
    binary: str,
    net_file: str,
    route_file: str,
    *,
    step_s: float = 0.1,
    seed: int = 0,
    tripinfo: str | None = None,
    ssm: str | None = None,
    num_clients: int = 1,
    extra: Sequence[str] = (),
) -> list[str]:
    """The ``sumo`` command line of a run: junction collisions checked (a collision is
    an overlap: ``--collision.mingap-factor 0``) and kept going (``warn``), no
    teleporting, tripinfo and SSM (TTC, DRAC, PET) output where asked; with
    ``num_clients`` above 1, SUMO waits for that many TraCI clients."""
    cmd = [binary, "-n", net_file, "-r", route_file, "--step-length", f"{step_s:g}",
           "--seed", str(seed), "--collision.check-junctions", "true",
           "--collision.action", "warn", "--collision.mingap-factor", "0",
           "--time-to-teleport", "-1", "--no-step-log", "true", "--no-warnings", "true",
           "--duration-log.disable", "true"]  # fmt: skip
    if num_clients < 1:
        raise ValueError(f"num_clients must be at least 1, not {num_clients}")
    if num_clients > 1:
        cmd += ["--num-clients", str(num_clients)]
    if tripinfo:
        cmd += ["--tripinfo-output", tripinfo]
    if ssm:
        cmd += ["--device.ssm.probability", "1", "--device.ssm.measures", "TTC DRAC PET",
                "--device.ssm.file", ssm, "--device.ssm.range", "50"]  # fmt: skip
    return [*cmd, *extra]


@dataclass
class BridgeResult:
    """What one run did."""

    steps: int = 0
    sim_time_s: float = 0.0
    vehicles: int = 0
    arrived: int = 0
    collisions: int = 0
    junction_collisions: int = 0
    states_sent: int = 0
    advisories: int = 0
    advisories_refused: int = 0
    advised_steps: int = 0  # CAV and C-HDV steps driven on an advisory
    own_steps: int = 0  # CAV steps on SUMO's own driving (no valid advisory)
    late_steps: int = 0  # steps that started more than a step late (real time)
    kinds: dict[str, str] = field(default_factory=dict)


class SumoBridge:
    """One SUMO run against an RSU over ``link`` (see the module docstring).

    ``api`` is ``traci`` or ``libsumo`` (already imported); ``cmd`` its ``sumo`` command
    (:func:`sumo_command`).  ``realtime`` paces the steps at ``step_s`` of wall time, as
    a vehicle lives; without it the run goes as fast as SUMO and the RSU allow (for an
    in-process RSU only: a real RSU plans in wall time)."""

    def __init__(
        self,
        imap: IntersectionMap,
        netmap: NetMap,
        api: Any,
        cmd: Sequence[str],
        link: Link,
        *,
        step_s: float = 0.1,
        compliance: float = 0.7,
        seed: int = 0,
        realtime: bool = True,
        rsu_id: str | None = None,
        label: str | None = None,
        clock: Callable[[], float] = time.time,
        after_states: Callable[[], Awaitable[None]] | None = None,
        record: bool = False,
        port: int | None = None,
    ) -> None:
        if not 0.0 <= compliance <= 1.0:
            raise ValueError(f"compliance must lie in [0, 1], not {compliance}")
        self.imap = imap
        self.netmap = netmap
        self.api = api
        self.cmd = list(cmd)
        self.link = link
        self.step_s = step_s
        self.compliance = compliance
        self.rng = random.Random(seed)
        self.realtime = realtime
        self.rsu_id = rsu_id
        self.label = label
        self.port = port  # TraCI's port (SUMO's own choice when None)
        self.num_clients = int(cmd[cmd.index("--num-clients") + 1]) if "--num-clients" in cmd else 1
        if self.num_clients > 1 and getattr(api, "__name__", "") != "traci":
            raise ValueError("other TraCI clients need SUMO in its own process (api traci)")
        if self.num_clients > 1 and port is None:
            raise ValueError("other TraCI clients need a known port to connect to")
        self.clock = clock  # the vehicles' clock: the wall's, or the simulation's
        self.after_states = after_states  # e.g. an in-process RSU's tick
        self.result = BridgeResult()
        # with ``record``: per vehicle, (SUMO time [s], arc length of its centre on its
        # path [m], speed [m/s], acceleration [m/s^2]) each step, for the project's own
        # figures (PET per conflict zone, success) beside SUMO's
        self.trace: dict[str, list[tuple[float, float, float, float]]] | None = (
            {} if record else None
        )
        # with ``record``: per connected vehicle, what it drove on in the step that began
        # at each SUMO time: its advisory (mode, tick, age [s], acceleration, how many of
        # its own states it was behind) or None (SUMO's own driving); and every collision
        self.told: dict[str, dict[float, list[Any] | None]] | None = {} if record else None
        self.collisions: list[tuple[float, str, str, str]] = []  # (time, collider, victim, lane)
        self._latest: dict[str, msg.Advisory] = {}
        self._seq: dict[str, int] = {}
        self._route: dict[str, int] = {}
        self.routes = self._route  # each vehicle's map route, as first seen
        self._half = 0.5 * imap.vehicle_length_m

    # -- advisories ------------------------------------------------------------------
    def on_advisory(self, raw: bytes) -> None:
        try:
            adv = msg.Advisory.model_validate_json(raw)
        except ValidationError:
            self.result.advisories_refused += 1
            return
        if advisory_problem(adv, self.clock(), self.rsu_id):
            self.result.advisories_refused += 1
            return
        self.result.advisories += 1
        old = self._latest.get(adv.vehicle_id)
        if old is None or adv.t >= old.t:
            self._latest[adv.vehicle_id] = adv

    # -- one vehicle's state ---------------------------------------------------------
    def state_of(self, vid: str, now_wall: float) -> msg.VehicleState | None:
        """The state SUMO gives of ``vid``, or None for one off the map's routes."""
        api = self.api
        route = self._route.get(vid)
        if route is None:
            edges = api.vehicle.getRoute(vid)
            try:
                route = self.netmap.route_index(edges[0], edges[-1], api.vehicle.getLaneIndex(vid)
                                                if api.vehicle.getRoadID(vid) == edges[0]
                                                else None)  # fmt: skip
            except KeyError:
                return None
            self._route[vid] = route
        path = self.imap.paths[route]
        x, y = self.netmap.to_map(*api.vehicle.getPosition(vid))
        heading = math.radians(90.0 - api.vehicle.getAngle(vid))
        heading = (heading + math.pi) % (2.0 * math.pi) - math.pi
        # SUMO's position is the front bumper; the project's, the centre
        x -= self._half * math.cos(heading)
        y -= self._half * math.sin(heading)
        seq = self._seq.get(vid, 0) + 1
        self._seq[vid] = seq
        kind = self.result.kinds.get(vid, "hdv")
        v, a = max(api.vehicle.getSpeed(vid), 0.0), api.vehicle.getAcceleration(vid)
        if self.trace is not None:
            s_m, _ = path.project(x, y)
            self.trace.setdefault(vid, []).append((self.result.sim_time_s, s_m, v, a))
        return msg.VehicleState(
            vehicle_id=vid, kind=kind, x=x, y=y, heading=heading,  # type: ignore[arg-type]
            v=v, a=min(max(a, -15.0), 15.0),
            entry=path.entry, exit=path.exit, lane=path.lane_in,  # type: ignore[arg-type]
            t=now_wall, seq=seq,
        )  # fmt: skip

    # -- the loop --------------------------------------------------------------------
    async def run(
        self, duration_s: float = 120.0, on_step: Callable[[SumoBridge], None] | None = None
    ) -> BridgeResult:
        """Start SUMO, run until every vehicle has arrived or ``duration_s`` of
        simulated time, close SUMO; what happened."""
        api, res = self.api, self.result
        kwargs: dict[str, Any] = {} if self.label is None else {"label": self.label}
        if getattr(api, "__name__", "") == "traci":  # its own process: keep stdout ours
            kwargs["stdout"] = subprocess.DEVNULL
            if self.port is not None:
                kwargs["port"] = self.port
        with contextlib.redirect_stdout(sys.stderr):  # traci prints its retries
            api.start(self.cmd, **kwargs)
        try:
            if self.num_clients > 1:
                api.setOrder(1)  # this client steps first; SUMO waits for the others
            start = time.monotonic()
            while res.sim_time_s < duration_s:
                if self.realtime:
                    due = start + res.steps * self.step_s
                    delay = due - time.monotonic()
                    if delay > 0:
                        await asyncio.sleep(delay)
                    elif -delay > self.step_s:
                        res.late_steps += 1
                else:
                    await asyncio.sleep(0)  # the link's handlers run between steps
                await self._act()
                api.simulationStep()
                res.steps += 1
                res.sim_time_s = api.simulation.getTime()
                await self._after_step()
                if on_step is not None:
                    on_step(self)
                if api.simulation.getMinExpectedNumber() == 0:
                    break
        finally:
            api.close()
        return res

    async def _after_step(self) -> None:
        api, res = self.api, self.result
        for vid in api.simulation.getDepartedIDList():
            kind = api.vehicle.getTypeID(vid)
            kind = kind if kind in ("cav", "chdv", "hdv") else "hdv"
            res.kinds[vid] = kind
            res.vehicles += 1
            api.vehicle.setLaneChangeMode(vid, 0)  # the map's routes keep their lanes
            if kind != "hdv":
                await self.link.subscribe_advisories(vid, self.on_advisory)
        for vid in api.simulation.getArrivedIDList():
            res.arrived += 1
            self._latest.pop(vid, None)
            await self.link.leave(vid)
        for c in api.simulation.getCollisions():
            self.collisions.append((res.sim_time_s, str(c.collider), str(c.victim), str(c.lane)))
            res.collisions += 1
            res.junction_collisions += str(c.lane).startswith(":")
            log.warning("collision: %s into %s on %s (%s)", c.collider, c.victim, c.lane, c.type)
        now = self.clock()
        for vid in api.vehicle.getIDList():
            state = self.state_of(vid, now)
            if state is not None:
                await self.link.publish_state(vid, msg.encode(state))
                res.states_sent += 1
        if self.after_states is not None:
            await self.after_states()

    async def _act(self) -> None:
        """Each connected vehicle's speed for the coming step, from its advisory."""
        api, res = self.api, self.result
        now = self.clock()
        for vid in api.vehicle.getIDList():
            kind = res.kinds.get(vid, "hdv")
            if kind == "hdv":
                continue
            adv = self._latest.get(vid)
            valid = adv is not None and now <= adv.valid_until
            follow = valid and (kind == "cav" or self.rng.random() < self.compliance)
            if self.told is not None:
                self.told.setdefault(vid, {})[round(res.sim_time_s, 2)] = (
                    [adv.mode, adv.tick, round(now - adv.t, 3), round(adv.acceleration, 2),
                     None if adv.state_seq is None else self._seq.get(vid, 0) - adv.state_seq]
                    if follow and adv is not None else None
                )  # fmt: skip
            if follow:
                assert adv is not None
                v = api.vehicle.getSpeed(vid)
                api.vehicle.setSpeedMode(vid, CAV_SPEED_MODE if kind == "cav"
                                         else DEFAULT_SPEED_MODE)  # fmt: skip
                api.vehicle.setSpeed(vid, max(v + adv.acceleration * self.step_s, 0.0))
                res.advised_steps += 1
            else:
                api.vehicle.setSpeedMode(vid, DEFAULT_SPEED_MODE)
                api.vehicle.setSpeed(vid, -1.0)  # SUMO's own driving again
                res.own_steps += kind == "cav"
