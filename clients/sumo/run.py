"""One SUMO case end to end: its route file, the bridge's run, SUMO's own figures."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from clients.scenario import Scenario
from clients.sumo.bridge import SumoBridge, sumo_command
from clients.sumo.demand import write_routes
from clients.sumo.inproc import InProcessRsu
from clients.sumo.kpis import read_ssm, read_tripinfo
from clients.sumo.net import NetMap
from clients.wire import Link
from solver.geometry import IntersectionMap
from solver.planning import Planner

__all__ = [
    "SIM_EPOCH",
    "CaseResult",
    "CaseRun",
    "case_trace",
    "collision_records",
    "load_api",
    "run_case",
    "run_case_traced",
    "sumo_binary",
]


def sumo_binary() -> str:
    import sumo  # the eclipse-sumo wheel

    return os.path.join(sumo.SUMO_HOME, "bin", "sumo")


def load_api(name: str) -> Any:
    """``traci`` (SUMO in its own process, over its socket) or ``libsumo`` (in this one)."""
    if name == "traci":
        import traci

        return traci
    if name == "libsumo":
        import libsumo

        return libsumo
    raise ValueError(f"api {name!r}: expected traci or libsumo")


@dataclass
class CaseResult:
    seed: int
    vehicles: int
    arrived: int
    collisions: int
    junction_collisions: int
    sim_time_s: float
    mean_time_loss_s: float | None
    mean_time_loss_cav_s: float | None
    mean_time_loss_human_s: float | None
    mean_waiting_s: float | None
    min_ttc_s: float | None
    min_pet_s: float | None
    max_drac_mps2: float | None
    conflicts: int
    advisories: int
    advised_steps: int
    own_steps: int
    late_steps: int
    pets: list[float]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


SIM_EPOCH = 1_800_000_000.0
"""The simulation's clock for an in-process run: this UNIX time plus SUMO's time [s]."""


@dataclass
class CaseRun:
    """A case's figures with what made them: the bridge (its ``trace`` when recorded,
    its ``routes``) and the in-process RSU (None over a transport)."""

    result: CaseResult
    bridge: SumoBridge
    inproc: InProcessRsu | None


def _steps(bridge: SumoBridge, vid: str, t_from: float = -1.0,
           t_to: float = float("inf")) -> list[list[Any]]:  # fmt: skip
    assert bridge.trace is not None and bridge.told is not None
    told = bridge.told.get(vid, {})
    return [[round(ts, 2), round(s_m, 2), round(v, 2), round(a, 2),
             told.get(round(ts - bridge.step_s, 2))]
            for ts, s_m, v, a in bridge.trace.get(vid, [])
            if t_from <= ts <= t_to + 1e-9]  # fmt: skip


def case_trace(imap: IntersectionMap, bridge: SumoBridge) -> dict[str, dict[str, Any]]:
    """Every vehicle of a recorded run: its kind, route and each step as
    :func:`collision_records` gives them (what an offline replay of the RSU's decision
    on the same states needs)."""
    if bridge.trace is None or bridge.told is None:
        raise ValueError("the bridge did not record (record=True)")
    return {vid: {"kind": bridge.result.kinds.get(vid, "hdv"),
                  "route": imap.paths[bridge.routes[vid]].route_id,
                  "steps": _steps(bridge, vid)}
            for vid in sorted(bridge.trace)}  # fmt: skip


def collision_records(imap: IntersectionMap, bridge: SumoBridge,
                      seconds: float = 3.0) -> list[dict[str, Any]]:  # fmt: skip
    """What each colliding pair of a recorded run was (the first step SUMO reported it):
    the pair (route, kind, the box's arc lengths) and the last ``seconds`` of both from
    the bridge's trace, each step as [SUMO time, arc length, speed, acceleration, told]
    with told the advisory it drove on ([mode, tick, age s, acceleration, states
    behind]) or None (SUMO's own driving; always None for a human)."""
    if bridge.trace is None or bridge.told is None:
        raise ValueError("the bridge did not record (record=True)")
    seen: set[frozenset[str]] = set()
    out: list[dict[str, Any]] = []
    for t, collider, victim, lane in bridge.collisions:
        if frozenset((collider, victim)) in seen:
            continue
        seen.add(frozenset((collider, victim)))
        pair = []
        for vid in (collider, victim):
            path = imap.paths[bridge.routes[vid]]
            steps = _steps(bridge, vid, t - seconds, t)
            pair.append({"vehicle_id": vid, "kind": bridge.result.kinds.get(vid, "hdv"),
                         "route": path.route_id,
                         "box": [round(path.box_entry_s, 2), round(path.box_exit_s, 2)],
                         "steps": steps})  # fmt: skip
        out.append({"t_s": round(t, 2), "lane": lane, "pair": pair})
    return out


async def run_case(
    imap: IntersectionMap,
    netmap: NetMap,
    scenario: Scenario,
    link: Link | None,
    out_dir: str | Path,
    **kw: Any,
) -> CaseResult:
    """:func:`run_case_traced`'s figures alone."""
    return (await run_case_traced(imap, netmap, scenario, link, out_dir, **kw)).result


async def run_case_traced(
    imap: IntersectionMap,
    netmap: NetMap,
    scenario: Scenario,
    link: Link | None,
    out_dir: str | Path,
    *,
    api: str = "traci",
    realtime: bool = True,
    compliance: float = 0.7,
    duration_s: float = 120.0,
    rsu_id: str | None = None,
    planner: Planner | None = None,
    record: bool = False,
    num_clients: int = 1,
    port: int | None = None,
) -> CaseRun:
    """Run ``scenario`` in SUMO over ``link`` (started and closed by the caller), or,
    with ``link`` None, against ``planner`` in this process on SUMO's clock
    (:class:`~clients.sumo.inproc.InProcessRsu`; as fast as it goes; None: no planner,
    every CAV on its own fallback); its files go to ``out_dir`` (``case<seed>.rou.xml``,
    ``.trip.xml``, ``.ssm.xml``); ``record`` keeps every vehicle's trace (the bridge's
    ``trace``).  With ``num_clients`` above 1, SUMO (over TraCI, on ``port``) waits for
    that many clients and steps when all have: this run is client 1, the others (a
    CARLA co-simulation, a logger) connect to ``port`` with orders 2, 3, ...."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"case{scenario.seed}"
    routes = write_routes(imap, netmap, scenario, f"{stem}.rou.xml")
    trip, ssm = f"{stem}.trip.xml", f"{stem}.ssm.xml"
    cmd = sumo_command(sumo_binary(), str(netmap.net_file), str(routes), seed=scenario.seed,
                       tripinfo=trip, ssm=ssm, num_clients=num_clients)  # fmt: skip
    sumo_api = load_api(api)
    inproc: InProcessRsu | None = None
    if link is None:

        def sim_clock() -> float:
            return SIM_EPOCH + float(sumo_api.simulation.getTime())

        inproc = InProcessRsu(imap, planner, sim_clock)
        bridge = SumoBridge(imap, netmap, sumo_api, cmd, inproc, realtime=False,
                            compliance=compliance, seed=scenario.seed, rsu_id=inproc.rsu_id,
                            clock=sim_clock, after_states=inproc.tick,
                            record=record, port=port)  # fmt: skip
    else:
        bridge = SumoBridge(imap, netmap, sumo_api, cmd, link, realtime=realtime,
                            compliance=compliance, seed=scenario.seed, rsu_id=rsu_id,
                            record=record, port=port)  # fmt: skip
    res = await bridge.run(duration_s)
    trips = read_tripinfo(trip)
    s = read_ssm(ssm)
    loss = [t.time_loss_s for t in trips]
    result = CaseResult(
        seed=scenario.seed, vehicles=res.vehicles, arrived=res.arrived,
        collisions=res.collisions, junction_collisions=res.junction_collisions,
        sim_time_s=res.sim_time_s, mean_time_loss_s=_mean(loss),
        mean_time_loss_cav_s=_mean([t.time_loss_s for t in trips if t.kind == "cav"]),
        mean_time_loss_human_s=_mean([t.time_loss_s for t in trips if t.kind != "cav"]),
        mean_waiting_s=_mean([t.waiting_s for t in trips]), min_ttc_s=s.min_ttc_s,
        min_pet_s=s.min_pet_s, max_drac_mps2=s.max_drac_mps2, conflicts=s.conflicts,
        advisories=res.advisories, advised_steps=res.advised_steps, own_steps=res.own_steps,
        late_steps=res.late_steps, pets=s.pets,
    )  # fmt: skip
    return CaseRun(result, bridge, inproc)
