"""Ground truth for closed-loop runs (DESIGN.md section 3, the paper's section 5).

The world steps every vehicle along its path at 0.1 s with piecewise-constant
acceleration (speed kept at or above zero), checks every step for collisions between
the true footprints, and keeps the trajectories, from which a run's measures follow:

* **Footprint**: a ``length x width`` rectangle centred on the vehicle's arc-length
  position ``s`` and aligned with the path's heading there (``s`` is the centre of the
  vehicle throughout the project: the conflict zones are widened by half a car length
  for it).
* **Collision**: two footprints overlapping with positive area (separating-axis test,
  vectorised over all pairs); footprints that only touch do not collide.
* **PET** per conflict-zone passage: for every pair of vehicles whose paths share a
  zone of the map's conflict table, the time from the first vehicle's centre leaving
  its zone interval to the second's entering its own. Negative when both were inside
  at once. High risk below 1 s.
* **Delay**: time to leave the cooperation zone minus the free-flow time over the same
  distance at the vehicle's desired speed.
* **Success**: no collision, and every vehicle out of the junction box within the time
  limit (40 s); a run that stalls is a failure and says so.
* **Arrivals**: a vehicle of a flow (its ``arrive_s`` > 0) waits off the map, standing
  far behind every other (:data:`PARKED_M`, seen by no driver, no sensor and no
  collision test) until its arrival time and until its lane has room for it at its
  speed (the scenario sampler's gap); its delay counts from its arrival time, so the
  time it waited to get in is delay too.  **Throughput**: vehicles out of the box per
  hour of the run.

The RSU of a closed-loop run (:meth:`World.advise`) is the daemon's tick without the
network: the snapshot of the vehicles in the cooperation zone, the planner's plan of
it, and the advice the RSU's own decision step makes of that plan
(:func:`solver.advice.decide`: the feasibility check and the braking fallback), so
the experiments measure what a vehicle is actually told.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from clients.drivers import CavDriver, ConnectedHdvDriver, Driver, DriverParams, Traffic
from clients.humans import POPULATIONS, Population
from clients.scenario import Scenario, safe_gap_m
from clients.sensing import Channel, Observer, Sensing
from solver.advice import AdviceConfig, Decision, WaitWatch, decide
from solver.geometry import IntersectionMap
from solver.planning import Planner, VehicleSnapshot

__all__ = [
    "PARKED_M",
    "PetEvent",
    "RunResult",
    "World",
    "crossing_time",
    "drivers_for",
    "footprints",
    "overlapping_pairs",
    "pet_events",
    "run_closed_loop",
]


def footprints(
    imap: IntersectionMap,
    path_index: np.ndarray,
    s_m: np.ndarray,
    length_m: float | None = None,
    width_m: float | None = None,
) -> np.ndarray:
    """Corners (N, 4, 2) [m] of each vehicle's rectangle, counter-clockwise."""
    path_index = np.asarray(path_index, dtype=np.intp)
    s_m = np.asarray(s_m, dtype=float)
    half_l = 0.5 * (imap.vehicle_length_m if length_m is None else length_m)
    half_w = 0.5 * (imap.vehicle_width_m if width_m is None else width_m)
    centre = np.empty((s_m.shape[0], 2))
    heading = np.empty(s_m.shape[0])
    for p in np.unique(path_index):
        on = path_index == p
        x, y, h = imap.paths[int(p)].pose(s_m[on])
        centre[on, 0], centre[on, 1], heading[on] = x, y, h
    local = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w]])
    c, s = np.cos(heading), np.sin(heading)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
    return centre[:, None, :] + np.einsum("nij,kj->nki", rot, local)


def overlapping_pairs(corners: np.ndarray, tol_m: float = 1e-9) -> np.ndarray:
    """Index pairs (P, 2), i < j, of rectangles that overlap with positive area.

    Separating-axis test on the two edge normals of each rectangle, all pairs at once;
    rectangles whose projections meet within ``tol_m`` on some axis only touch."""
    n = corners.shape[0]
    if n < 2:
        return np.zeros((0, 2), dtype=np.intp)
    iu, ju = np.triu_indices(n, k=1)
    a, b = corners[iu], corners[ju]  # (P, 4, 2)
    # broad phase: centres further apart than the two circumscribed circles
    ca, cb = a.mean(axis=1), b.mean(axis=1)
    ra = np.linalg.norm(a - ca[:, None], axis=2).max(axis=1)
    rb = np.linalg.norm(b - cb[:, None], axis=2).max(axis=1)
    near = np.linalg.norm(ca - cb, axis=1) < ra + rb
    a, b, iu, ju = a[near], b[near], iu[near], ju[near]
    edges = np.concatenate([a[:, 1:3] - a[:, 0:2], b[:, 1:3] - b[:, 0:2]], axis=1)  # (P, 4, 2)
    axes = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    pa = np.einsum("pkd,pad->pka", a, axes)  # (P, corners, axes)
    pb = np.einsum("pkd,pad->pka", b, axes)
    apart = (pa.max(axis=1) <= pb.min(axis=1) + tol_m) | (pb.max(axis=1) <= pa.min(axis=1) + tol_m)
    hit = ~apart.any(axis=1)
    return np.stack([iu[hit], ju[hit]], axis=1)


PARKED_M = -1000.0  # [m] where a vehicle of a flow waits to arrive: behind everyone, standing
# and how the drivers see it meanwhile: long gone and driving on, so that no rule of
# theirs (a leader, a conflict, an all-way-stop turn for a standing car) counts it
GONE_M, GONE_MPS = 1e4, 10.0


@dataclass(frozen=True)
class PetEvent:
    """One passage of two vehicles through their shared conflict zone."""

    first: int  # vehicle index that left its zone interval first
    second: int
    zone_row: int  # row of the map's conflict table
    first_out_s: float  # [s] when the first left
    second_in_s: float  # [s] when the second entered
    pet_s: float  # second_in - first_out; negative: both inside at once


def crossing_time(times: np.ndarray, s: np.ndarray, threshold: float) -> float:
    """First time the (non-decreasing) trajectory ``s`` reaches ``threshold``,
    interpolated within the step; NaN if it never does."""
    reached = s >= threshold
    if not reached.any():
        return float("nan")
    k = int(np.argmax(reached))
    if k == 0:
        return float(times[0])
    ds = s[k] - s[k - 1]
    frac = (threshold - s[k - 1]) / ds if ds > 0 else 1.0
    return float(times[k - 1] + frac * (times[k] - times[k - 1]))


def pet_events(
    imap: IntersectionMap, times: np.ndarray, s_traj: np.ndarray, path_index: np.ndarray
) -> list[PetEvent]:
    """PET of every zone passage completed by both vehicles in a trajectory
    ``s_traj`` (steps, N) sampled at ``times`` (steps,)."""
    ct = imap.conflicts
    n = s_traj.shape[1]
    events: list[PetEvent] = []
    for i in range(n):
        for j in range(i + 1, n):
            for r in ct.zones_for(int(path_index[i]), int(path_index[j])):
                t_in_i = crossing_time(times, s_traj[:, i], float(ct.zone_a_in[r]))
                t_out_i = crossing_time(times, s_traj[:, i], float(ct.zone_a_out[r]))
                t_in_j = crossing_time(times, s_traj[:, j], float(ct.zone_b_in[r]))
                t_out_j = crossing_time(times, s_traj[:, j], float(ct.zone_b_out[r]))
                if np.isnan([t_in_i, t_out_i, t_in_j, t_out_j]).any():
                    continue
                if t_out_i <= t_out_j:
                    events.append(PetEvent(i, j, int(r), t_out_i, t_in_j, t_in_j - t_out_i))
                else:
                    events.append(PetEvent(j, i, int(r), t_out_j, t_in_i, t_in_i - t_out_j))
    return events


@dataclass(frozen=True)
class RunResult:
    """What a run measured.  Times [s] from the start of the run."""

    success: bool
    collided: bool
    cleared: bool  # every vehicle out of the junction box within the time limit
    time_s: float  # when the last vehicle left the box (or the time limit)
    collisions: tuple[tuple[int, int, float], ...]  # (i, j, first time) per colliding pair
    box_exit_s: np.ndarray  # (N,) NaN for a vehicle still inside
    delay_s: np.ndarray  # (N,) NaN for a vehicle that never left the box
    pet: tuple[PetEvent, ...]
    times: np.ndarray = field(repr=False)
    s_m: np.ndarray = field(repr=False)  # (steps, N)
    v_mps: np.ndarray = field(repr=False)
    a_mps2: np.ndarray = field(repr=False)
    rsu_ticks: int = 0  # ticks on which the RSU advised anyone
    fallback_ticks: int = 0  # of those, ticks whose plan the decision step refused
    overrun_ticks: int = 0  # ticks whose solve missed the sensing profile's deadline
    # (N,) [s] when each vehicle got onto the map (NaN: never); 0 for a scenario's start
    entered_s: np.ndarray | None = field(default=None, repr=False)

    @property
    def mean_delay_s(self) -> float:
        return float(np.mean(self.delay_s)) if self.cleared else float("nan")

    @property
    def throughput_vph(self) -> float:
        """Vehicles out of the box per hour of the run (to the last exit, or the limit)."""
        out = int(np.count_nonzero(~np.isnan(self.box_exit_s)))
        return 3600.0 * out / self.time_s if self.time_s > 0 else float("nan")

    def high_risk_share(self, threshold_s: float = 1.0) -> float:
        """Share of PET events below ``threshold_s`` (NaN without events)."""
        if not self.pet:
            return float("nan")
        return float(np.mean([e.pet_s < threshold_s for e in self.pet]))


class World:
    """The ground truth of one scenario, stepped by the caller.

    ``step(accel)`` applies each vehicle's acceleration for one ``dt_s`` (the speed never
    goes below zero), checks for collisions, and records the state; ``result()`` measures
    the run.  ``v_desired_mps`` (scalar or per vehicle) is the free-flow speed of the
    delay measure.
    """

    def __init__(
        self,
        imap: IntersectionMap,
        scenario: Scenario,
        *,
        dt_s: float = 0.1,
        time_limit_s: float = 40.0,
        v_desired_mps: float | np.ndarray = 10.0,
    ) -> None:
        self.imap = imap
        self.dt_s = dt_s
        self.time_limit_s = time_limit_s
        veh = scenario.vehicles
        self.ids = tuple(v.vehicle_id for v in veh)
        self.kinds = tuple(v.kind for v in veh)
        self.path_index = np.array([v.path_index for v in veh], dtype=np.intp)
        self.arrive_s = np.array([v.arrive_s for v in veh], dtype=float)
        self._s0 = np.array([v.s_m for v in veh], dtype=float)  # where each gets on
        self._v0 = np.array([v.v_mps for v in veh], dtype=float)
        self.present = self.arrive_s <= 0.0  # on the map (a flow's vehicles arrive later)
        self.entered_s = np.where(self.present, 0.0, np.nan)
        self.s = np.where(self.present, self._s0, PARKED_M)
        self.v = np.where(self.present, self._v0, 0.0)
        self.a = np.zeros(len(veh))
        self.t = 0.0
        self.box_exit_m = np.array([imap.paths[p].box_exit_s for p in self.path_index])
        zones = [imap.cooperation_zone_m(int(p)) for p in self.path_index]
        self.zone_entry_m = np.array([z[0] for z in zones], dtype=float)
        self.zone_exit_m = np.array([z[1] for z in zones], dtype=float)
        self.v_desired = np.broadcast_to(np.asarray(v_desired_mps, dtype=float), self.s.shape)
        paths = imap.paths
        lanes = sorted({(p.entry, p.lane_in) for p in paths})
        self._lane = np.array([lanes.index((paths[p].entry, paths[p].lane_in))
                               for p in self.path_index], dtype=np.intp)  # fmt: skip
        self._admit()
        self._times = [0.0]
        self._s, self._v, self._a = [self.s.copy()], [self.v.copy()], [self.a.copy()]
        self._collisions: dict[tuple[int, int], float] = {}
        self._check_collisions()

    @property
    def n_vehicles(self) -> int:
        return self.s.shape[0]

    @property
    def n_collisions(self) -> int:
        """Colliding pairs so far."""
        return len(self._collisions)

    def all_out_of_box(self) -> bool:
        return bool(np.all(self.s >= self.box_exit_m))

    def all_out_of_zone(self) -> bool:
        return bool(np.all(self.s >= self.zone_exit_m))

    def on_map(self) -> np.ndarray:
        """Indices of the vehicles on the map and not yet out of the cooperation zone."""
        return np.flatnonzero(self.present & (self.s < self.zone_exit_m))

    def inside(self) -> np.ndarray:
        """Indices of the vehicles inside the cooperation zone (what an RSU covers)."""
        return np.flatnonzero(
            self.present & (self.s >= self.zone_entry_m - 1e-6) & (self.s < self.zone_exit_m)
        )

    def traffic(self) -> Traffic:
        """What the drivers perceive (:class:`clients.drivers.Traffic`): the ground truth,
        with every vehicle still to arrive out of everyone's way."""
        if self.present.all():
            return self
        return _Seen(self.imap, self.path_index, np.where(self.present, self.s, GONE_M),
                     np.where(self.present, self.v, GONE_MPS), self.kinds)  # fmt: skip

    def _admit(self) -> None:
        """Let in, lane by lane, the first vehicle due whose lane has room for it."""
        due = np.flatnonzero(~self.present & (self.arrive_s <= self.t + 1e-9))
        if due.size == 0:
            return
        done: set[int] = set()
        for k in due[np.argsort(self.arrive_s[due], kind="stable")]:
            lane = int(self._lane[k])
            if lane in done:
                continue
            done.add(lane)  # first come, first in: the rest of the lane waits behind it
            ahead = np.flatnonzero(self.present & (self._lane == lane) & (self.s >= self._s0[k]))
            if np.all(self.s[ahead] - self._s0[k] >= safe_gap_m(self._v0[k], self.v[ahead])):
                self.present[k] = True
                self.entered_s[k] = self.t
                self.s[k], self.v[k] = self._s0[k], self._v0[k]

    def done(self) -> bool:
        """Every vehicle has left the cooperation zone, or the time limit is reached."""
        return self.all_out_of_zone() or self.t >= self.time_limit_s - 1e-9

    def step(self, accel: np.ndarray) -> list[tuple[int, int]]:
        """Advance one ``dt_s`` with ``accel`` (N,) [m/s^2]; returns the pairs that
        collide after the step and did not before."""
        accel = np.asarray(accel, dtype=float)
        if accel.shape != self.s.shape or not np.all(np.isfinite(accel)):
            raise ValueError(f"accel must be {self.s.shape[0]} finite values")
        dt = self.dt_s
        accel = np.where(self.present, accel, 0.0)  # a vehicle still to arrive stands
        # a vehicle that would reverse stops within the step
        t_stop = np.where(accel < 0, np.minimum(-self.v / np.minimum(accel, -1e-12), dt), dt)
        ds = self.v * t_stop + 0.5 * accel * t_stop**2
        self.s = self.s + ds
        self.v = np.maximum(self.v + accel * t_stop, 0.0)
        self.a = accel
        self.t += dt
        self._admit()
        self._times.append(self.t)
        self._s.append(self.s.copy())
        self._v.append(self.v.copy())
        self._a.append(accel.copy())
        return self._check_collisions()

    def _check_collisions(self) -> list[tuple[int, int]]:
        """Among the vehicles still inside the cooperation zone (a vehicle that has left
        it is gone from the simulated area: its path ends soon after)."""
        here = self.on_map()
        pairs = overlapping_pairs(footprints(self.imap, self.path_index[here], self.s[here]))
        new = []
        for a, b in pairs:
            key = (int(here[a]), int(here[b]))
            if key not in self._collisions:
                self._collisions[key] = self.t
                new.append(key)
        return new

    def snapshot(self) -> tuple[np.ndarray, list[VehicleSnapshot]]:
        """What an RSU sees now: the indices of the vehicles inside the cooperation zone
        and their snapshot (path, arc length, speed, executed acceleration, kind)."""
        inside = self.inside()
        snap = [
            VehicleSnapshot(
                self.ids[k],
                self.kinds[k],
                int(self.path_index[k]),
                float(self.s[k]),
                float(self.v[k]),
                float(self.a[k]),
            )
            for k in inside
        ]
        return inside, snap

    def advise(
        self,
        planner: Planner,
        config: AdviceConfig | None = None,
        *,
        seen: tuple[np.ndarray, list[VehicleSnapshot]] | None = None,
        deadline_s: float | None = None,
        watch: WaitWatch | None = None,
    ) -> tuple[np.ndarray, Decision]:
        """One RSU tick: the snapshot (the ground truth's, or ``seen``: what a sensing
        profile let the RSU see, :class:`clients.sensing.Observer`), the planner's plan of
        it and the advice the RSU's decision step makes of it.  With no ``deadline_s``
        the planner stops on its own caps and a run replays from its seed; a solve longer
        than ``deadline_s`` of wall time is dropped for the fallback (cause
        ``overrun``), as ``apg rsu`` drops it.  ``watch``: the RSU's memory of who has
        crawled how long (:class:`solver.advice.WaitWatch`; None: no mutual wait is
        looked for).  Returns the snapshot's vehicle indices and the decision."""
        inside, snap = self.snapshot() if seen is None else seen
        plan, cause = None, ""
        if snap:
            started = time.perf_counter()
            deadline = None if deadline_s is None else time.monotonic() + deadline_s
            plan = planner.plan(snap, self.t, deadline)
            if deadline_s is not None and time.perf_counter() - started > deadline_s:
                plan, cause = None, "overrun"
        waits = None if watch is None else watch.waits(self.t, snap)
        decision = decide(self.imap, snap, plan, config=config, cause=cause, waits=waits)
        if watch is not None:
            watch.record(decision)
        return inside, decision

    def result(self) -> RunResult:
        times = np.array(self._times)
        s_traj = np.array(self._s)
        n = self.n_vehicles
        box_exit = np.array(
            [crossing_time(times, s_traj[:, k], self.box_exit_m[k]) for k in range(n)]
        )
        zone_exit = np.array(
            [crossing_time(times, s_traj[:, k], self.zone_exit_m[k]) for k in range(n)]
        )
        # a vehicle out of the box but not yet out of the zone finishes at its desired speed
        rest = np.maximum(self.zone_exit_m - self.s, 0.0) / self.v_desired
        zone_exit = np.where(np.isnan(zone_exit) & ~np.isnan(box_exit), self.t + rest, zone_exit)
        free = (self.zone_exit_m - self._s0) / self.v_desired
        delay = zone_exit - self.arrive_s - free
        cleared = bool(not np.isnan(box_exit).any() and np.nanmax(box_exit) <= self.time_limit_s)
        collided = bool(self._collisions)
        return RunResult(
            success=cleared and not collided,
            collided=collided,
            cleared=cleared,
            time_s=float(np.nanmax(box_exit)) if cleared else self.time_limit_s,
            collisions=tuple((i, j, t) for (i, j), t in sorted(self._collisions.items())),
            box_exit_s=box_exit,
            delay_s=delay,
            pet=tuple(pet_events(self.imap, times, s_traj, self.path_index)),
            times=times,
            s_m=s_traj,
            v_mps=np.array(self._v),
            a_mps2=np.array(self._a),
            entered_s=self.entered_s.copy(),
        )


@dataclass
class _Seen:
    """The drivers' view of a world whose flow has vehicles still to arrive."""

    imap: IntersectionMap
    path_index: np.ndarray
    s: np.ndarray
    v: np.ndarray
    kinds: tuple[str, ...]


def drivers_for(
    scenario: Scenario,
    seed: int,
    *,
    latency_ticks: int = 0,
    loss: float = 0.0,
    compliance: float = 0.7,
    human: DriverParams | None = None,
    compliance_per_run: bool = False,
    humans: Population | None = None,
    cavs_guarded: bool = True,
) -> list[Driver]:
    """One driver per vehicle of ``scenario``: CAVs follow their advisories, HDVs drive as
    their type (with the human model's numbers ``human``, default ``DriverParams()``),
    as the population ``humans`` makes them (default ``lawful``; its type mix is the
    caller's to apply, :meth:`clients.humans.Population.retype`), connected HDVs follow
    with their scenario entry's compliance, else ``compliance``: per tick, or with
    ``compliance_per_run`` decided once for the run from a stream of their own
    (:class:`clients.drivers.ConnectedHdvDriver`); ``cavs_guarded=False``: CAVs without
    their own cruise control (the RSU's advice alone); all noise from ``seed``."""
    out: list[Driver] = []
    pop = humans or POPULATIONS["lawful"]
    for k, veh in enumerate(scenario.vehicles):
        rng = np.random.default_rng([seed, 2, k])
        if veh.kind == "cav":
            out.append(CavDriver(latency_ticks=latency_ticks, loss=loss, rng=rng,
                                 guarded=cavs_guarded))  # fmt: skip
            continue
        hdv = pop.driver(veh.driver_type or "normal", k, seed, rng, human or DriverParams())
        if veh.kind != "chdv":
            out.append(hdv)
            continue
        p = compliance if veh.compliance is None else veh.compliance
        decide = np.random.default_rng([seed, 3, k]) if compliance_per_run else None
        out.append(ConnectedHdvDriver(hdv, p, per_run=compliance_per_run, rng=decide))
    return out


def run_closed_loop(
    imap: IntersectionMap,
    scenario: Scenario,
    planner: Planner | None,
    drivers: list[Driver],
    *,
    dt_s: float = 0.1,
    time_limit_s: float = 40.0,
    advice_config: AdviceConfig | None = None,
    sensing: Sensing | None = None,
) -> RunResult:
    """One case: every 0.1 s the planner sees what an RSU would (states of the vehicles
    in the cooperation zone, their kinds, no driver types), its plan becomes advice
    through the RSU's own decision step (:func:`solver.advice.decide`: the feasibility
    check and the braking fallback), each driver acts on its advice (or on its own),
    and the world steps.  ``planner=None``: no RSU.  ``sensing``: what the RSU sees and
    how its advice travels (:mod:`clients.sensing`; default ``perfect``, the ground
    truth at once), its draws from the scenario's seed: the planner sees the
    :class:`clients.sensing.Observer`'s snapshot, a solve past the profile's deadline
    is dropped (:meth:`World.advise`) and every advisory travels through a
    :class:`clients.sensing.Channel`."""
    # the delay measure's free-flow speed: each driver's own desired speed
    v_des = np.array([getattr(d, "desired_speed_mps", 10.0) for d in drivers], dtype=float)
    world = World(imap, scenario, dt_s=dt_s, time_limit_s=time_limit_s, v_desired_mps=v_des)
    observer: Observer | None = None
    channel: Channel | None = None
    deadline_s = None
    if sensing is not None and not sensing.perfect:
        observer = Observer(sensing, np.random.default_rng([scenario.seed, 7]), dt_s=dt_s)
        channel = Channel(sensing.advisory_latency_ticks, sensing.advisory_loss,
                          np.random.default_rng([scenario.seed, 8]))  # fmt: skip
        deadline_s = sensing.deadline_s
    if planner is not None:
        planner.reset()
    watch = WaitWatch(advice_config)
    tick = rsu_ticks = fallback_ticks = overrun_ticks = 0
    while not world.done():
        advice: dict[int, float] = {}
        if observer is not None:
            observer.measure(tick, world.s, world.v, world.a, world.kinds, world.present)
        if planner is not None:
            seen = None
            if observer is not None:
                seen = observer.snapshot(tick, world.inside(), world.ids, world.kinds,
                                         world.path_index)  # fmt: skip
            rows, decision = world.advise(planner, advice_config, seen=seen,
                                          deadline_s=deadline_s, watch=watch)  # fmt: skip
            advice = {int(rows[r]): a for r, a in decision.accel_by_row().items()}
            rsu_ticks += bool(decision.advice)
            fallback_ticks += bool(decision.advice) and decision.mode == "fallback"
            overrun_ticks += decision.cause == "overrun"
        if channel is not None:
            channel.send(tick, advice)
            advice = channel.receive(tick)
        seen_by_drivers = world.traffic()
        accel = np.array([drv.act(k, seen_by_drivers, advice.get(k), tick)
                          if world.present[k] else 0.0
                          for k, drv in enumerate(drivers)])  # fmt: skip
        world.step(accel)
        tick += 1
    return replace(world.result(), rsu_ticks=rsu_ticks, fallback_ticks=fallback_ticks,
                   overrun_ticks=overrun_ticks)  # fmt: skip
