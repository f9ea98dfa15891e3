"""A trial among SUMO's human drivers: the same case, planner and decision step as the
project's closed loop, with SUMO as the world (``--sim sumo``; docs/sumo.md).

The case is the demand's own (``sample_scenario`` or a flow, by ``trial.demand``), its
vehicles SUMO's (``clients.sumo.demand``: SUMO's Krauss humans; the CAVs on the
advisories), run in this process on SUMO's clock with the trial's planner behind the
RSU's decision step (``clients.sumo.inproc``).  The figures a table reads:

* ``success``: no collision (SUMO's own check, at the junction too) and every vehicle
  out of the junction box within the demand's time limit; ``collided``, ``cleared``;
* ``mean_delay_s``: SUMO's ``timeLoss`` averaged over the case's vehicles (the time lost
  against driving the whole trip at the speed limit; the project's own simulator
  measures delay over the cooperation zone instead, so the two are compared as
  differences between methods, not as values);
* ``pet_s``: the post-encroachment time of every passage of two vehicles through a
  conflict zone of the map, from the vehicles' traces (as the project's simulator
  measures it: ``clients.world.pet_events``);
* the CAVs' RMS jerk from SUMO's accelerations, the RSU's ticks and fallback ticks, the
  throughput.

One SUMO network per process, written once into a temporary directory.
"""

from __future__ import annotations

import asyncio
import atexit
import math
import shutil
import tempfile

import numpy as np

from clients.scenario import demand as parse_demand
from clients.sumo.net import NetMap, write_network
from clients.sumo.run import CaseRun, run_case_traced
from clients.world import pet_events
from lab.trial import NO_RSU, Trial, TrialResult
from service.bus.memory import MemoryHub, MemoryLink
from solver.geometry import IntersectionMap, default_map

__all__ = ["run_sumo_trial", "sumo_case"]

_NET: dict[str, tuple[IntersectionMap, NetMap]] = {}


def _network() -> tuple[IntersectionMap, NetMap]:
    if "default" not in _NET:
        imap = default_map()
        where = tempfile.mkdtemp(prefix="apg-sumo-")
        atexit.register(shutil.rmtree, where, True)
        _NET["default"] = (imap, write_network(imap, where))
    return _NET["default"]


def sumo_case(trial: Trial) -> CaseRun:
    """Run the trial's case in SUMO with its planner, traces kept."""
    if not trial.human_guard:
        raise ValueError("a SUMO trial runs the decision step with its human guard on")
    imap, netmap = _network()
    wanted = parse_demand(trial.demand)
    scenario = wanted.scenario(imap, trial.case_seed, trial.penetration)
    planner = trial.planner(imap)
    # no RSU: no advisory at all, every CAV on SUMO's own driving (a silent link)
    link = MemoryLink(MemoryHub(), "none") if trial.method == NO_RSU else None

    async def main(out: str) -> CaseRun:
        if link is not None:
            await link.start()
        try:
            return await run_case_traced(imap, netmap, scenario, link, out, api="libsumo",
                                         planner=planner, duration_s=wanted.time_limit_s,
                                         record=True, realtime=False)  # fmt: skip
        finally:
            if link is not None:
                await link.close()

    with tempfile.TemporaryDirectory(prefix="apg-sumo-case-") as out:
        return asyncio.run(main(out))


def run_sumo_trial(trial: Trial) -> TrialResult:
    """Run ``trial`` among SUMO's humans and measure it (see the module docstring)."""
    imap, _ = _network()
    run = sumo_case(trial)
    res, bridge = run.result, run.bridge
    trace = bridge.trace or {}
    ids = sorted(trace)
    routes = np.array([bridge.routes[v] for v in ids], dtype=int)
    times = np.unique(np.concatenate([[t for t, *_ in trace[v]] for v in ids])) if ids else (
        np.zeros(0))  # fmt: skip
    s_traj = np.full((len(times), len(ids)), np.nan)
    for k, vid in enumerate(ids):
        rows = trace[vid]
        idx = np.searchsorted(times, [t for t, *_ in rows])
        s_traj[idx, k] = [s for _, s, _, _ in rows]
        last = idx[-1] if len(idx) else -1
        s_traj[last + 1 :, k] = imap.paths[routes[k]].length_m + 1e3  # gone: past its end
    pets = tuple(e.pet_s for e in pet_events(imap, times, s_traj, routes)) if ids else ()
    box_exit = [imap.paths[r].box_exit_s for r in routes]
    out_of_box = all(np.nanmax(s_traj[:, k]) >= box_exit[k] for k in range(len(ids)))
    cleared = out_of_box and res.arrived == res.vehicles and res.vehicles > 0
    collided = res.collisions > 0
    cav = [v for v in ids if bridge.result.kinds.get(v) == "cav"]
    jerks = []
    for vid in cav:
        t = np.array([r[0] for r in trace[vid]])
        a = np.array([r[3] for r in trace[vid]])
        if len(t) > 1:
            jerks.append(np.diff(a) / np.maximum(np.diff(t), 1e-9))
    jerk = np.concatenate(jerks) if jerks else np.zeros(0)
    inproc = run.inproc
    return TrialResult(
        trial, success=cleared and not collided, collided=collided, cleared=cleared,
        mean_delay_s=res.mean_time_loss_s if cleared and res.mean_time_loss_s is not None
        else math.nan, pet_s=pets,
        cav_rms_jerk=float(np.sqrt(np.mean(jerk**2))) if jerk.size else math.nan,
        rsu_ticks=0 if inproc is None else inproc.advised_ticks,
        fallback_ticks=0 if inproc is None else inproc.fallback_ticks,
        throughput_vph=3600.0 * res.arrived / res.sim_time_s if res.sim_time_s else math.nan,
    )  # fmt: skip
