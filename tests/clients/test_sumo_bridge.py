"""SUMO's humans with the RSU's CAVs: a case over TraCI against ``apg rsu`` as a real
process over Zenoh, and SUMO alone (no RSU) as its baseline."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from clients.scenario import sample_scenario
from service.process import RsuProcess
from solver.geometry import default_map
from solver.planning import make_planner
from tests.net import free_port, new_rsu_id

pytest.importorskip("traci", reason="the sumo extra is not installed")

from clients.sumo.net import load_route_table, write_network
from clients.sumo.run import run_case_traced

APG = [sys.executable, "-m", "apg"]


def test_apg_sumo_against_apg_rsu_over_zenoh(tmp_path: Path) -> None:
    """One case of 4 vehicles, half CAVs, SUMO in its own process (TraCI), the RSU a
    real process: nobody collides (SUMO checks the junction), everyone arrives, the
    CAVs drive on advisories, and the delays come from SUMO's tripinfo."""
    rsu_id = new_rsu_id()
    rsu = RsuProcess(rsu_id, http_port=free_port(), zenoh_port=free_port())
    rsu.start()
    try:
        rsu.wait_ready()
        png = tmp_path / "sumo.png"
        done = subprocess.run(
            [*APG, "sumo", "--cases", "1", "--vehicles", "4", "--penetration", "0.5",
             "--seed", "3", "--rsu-id", rsu_id, "--bus", "zenoh", "--zenoh-connect",
             rsu.zenoh_endpoint, "--api", "traci", "--out", str(tmp_path / "out"), "--json",
             "--plot", str(png)],
            capture_output=True, text=True, timeout=240,
        )  # fmt: skip
        health = rsu.health()
    finally:
        rsu.close()
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    doc = json.loads(done.stdout)
    s = doc["summary"]
    assert s["cases"] == 1 and s["vehicles"] == 4 and s["arrived"] == 4
    assert s["collisions"] == 0 and s["junction_collisions"] == 0
    assert s["advisories"] > 50 and health["states_accepted"] > 250
    assert health["rejects"].get("off_map", 0) == 0  # SUMO's poses match the map
    for r in doc["rows"]:
        assert r["advised_steps"] > 0  # its CAVs drove on the RSU's advice
        assert 0.0 <= r["mean_time_loss_s"] < 40.0
        assert r["min_ttc_s"] is None or r["min_ttc_s"] > 0.0
    assert png.stat().st_size > 10_000


def test_sumo_alone_is_the_baseline(tmp_path: Path) -> None:
    """No RSU (``--bus none``), in-process libsumo, as fast as SUMO goes: its humans
    and its CAVs (on SUMO's own driving) all arrive without a collision."""
    done = subprocess.run(
        [*APG, "sumo", "--cases", "3", "--vehicles", "8", "--bus", "none", "--api",
         "libsumo", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    s = json.loads(done.stdout)["summary"]
    assert s["arrived"] == s["vehicles"] == 24 and s["collisions"] == 0
    assert s["advisories"] == 0 and 0.0 < s["mean_time_loss_s"] < 40.0


def test_a_poisson_flow_as_sumo_demand(tmp_path: Path) -> None:
    """``--flow-vph``: the sampler's Poisson arrivals per approach, each departing at
    its arrival time; all of them arrive, none collides."""
    done = subprocess.run(
        [*APG, "sumo", "--cases", "1", "--bus", "none", "--api", "libsumo", "--flow-vph",
         "400", "--flow-duration", "40", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    s = json.loads(done.stdout)["summary"]
    # 400 veh/h on each of 4 approaches for 40 s: about 18 vehicles
    assert 6 <= s["vehicles"] <= 40 and s["arrived"] == s["vehicles"] and s["collisions"] == 0


def test_the_rsus_decision_in_process_on_sumos_clock(tmp_path: Path) -> None:
    """``--in-process apg``: libsumo in this process, the APG planner and the RSU's
    decision step on SUMO's clock, as fast as they go. A case of 8 vehicles, half
    CAVs: nobody collides, everyone arrives, the CAVs drive on advisories most of the
    time, and the delay from SUMO's tripinfo lies in a range a junction of this size
    gives (a vehicle crosses 200 m in about 20 s)."""
    done = subprocess.run(
        [*APG, "sumo", "--cases", "1", "--vehicles", "8", "--penetration", "0.5",
         "--in-process", "apg", "--api", "libsumo", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads(done.stdout)
    s = doc["summary"]
    assert doc["bus"] == "in-process apg"
    assert s["arrived"] == s["vehicles"] == 8 and s["collisions"] == 0
    assert 0.0 < s["mean_time_loss_s"] < 40.0
    for r in doc["rows"]:
        assert r["advised_steps"] > 5 * r["own_steps"]


def test_a_case_on_a_users_own_network(tmp_path: Path) -> None:
    """The route table's network (other ids, SUMO's origin 100 m off the RSU's), the
    RSU's decision in process: every state SUMO gives lands on the map (none refused),
    nobody collides, everyone arrives. ``apg sumo --net-table`` runs it, and refuses a
    table whose offset puts SUMO's lanes off the map, saying by how much."""
    from tests.clients.test_sumo_net import site_network

    table = site_network(default_map(), tmp_path)
    done = subprocess.run(
        [*APG, "sumo", "--net-table", str(tmp_path / "routes.json"), "--cases", "1",
         "--vehicles", "6", "--in-process", "apg", "--api", "libsumo", "--out",
         str(tmp_path / "out"), "--json"],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads(done.stdout)
    s = doc["summary"]
    assert doc["net"].endswith("site.net.xml") and doc["junction_type"] == "the network's own"
    assert s["arrived"] == s["vehicles"] == 6 and s["collisions"] == 0
    assert doc["rows"][0]["advised_steps"] > 0
    # the same case through the library: the in-process RSU refused no state
    imap = default_map()
    netmap = load_route_table(tmp_path / "routes.json", imap)
    sc = sample_scenario(imap, 0, 6, penetration=0.5)
    run = asyncio.run(run_case_traced(imap, netmap, sc, None, tmp_path / "lib", api="libsumo",
                                      planner=make_planner("apg", imap)))  # fmt: skip
    assert run.inproc is not None and run.inproc.rejected == 0 and run.inproc.advised_ticks > 20
    assert run.result.arrived == 6 and run.result.collisions == 0
    (tmp_path / "off.json").write_text(json.dumps({**table, "offset_m": [0.0, 0.0]}))
    off = subprocess.run([*APG, "sumo", "--net-table", str(tmp_path / "off.json"), "--bus",
                          "none", "--out", str(tmp_path / "o2")],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert off.returncode == 2 and "m from its SUMO lanes" in off.stderr, off.stderr


def test_another_traci_client_steps_with_the_bridge(tmp_path: Path) -> None:
    """``--num-clients 2``: SUMO waits for a second TraCI client (here a logger on a
    thread, as CARLA's co-simulation would be), which connects to the port with order
    2, sees the same vehicles and steps in lockstep until the case is done."""
    import traci

    port = free_port()
    seen: dict[str, Any] = {"steps": 0, "vehicles": set(), "error": None}

    def other() -> None:
        try:
            conn = traci.connect(port=port, numRetries=100)
            conn.setOrder(2)
            while conn.simulation.getMinExpectedNumber() > 0:
                conn.simulationStep()
                seen["steps"] += 1
                seen["vehicles"] |= set(conn.vehicle.getIDList())
            conn.close()
        except Exception as exc:  # reported below, not lost in the thread
            seen["error"] = repr(exc)

    imap = default_map()
    netmap = write_network(imap, tmp_path / "net")
    sc = sample_scenario(imap, 2, 4, penetration=0.5)
    thread = threading.Thread(target=other, daemon=True)
    thread.start()
    run = asyncio.run(run_case_traced(imap, netmap, sc, None, tmp_path, api="traci",
                                      planner=make_planner("apg", imap), num_clients=2,
                                      port=port))  # fmt: skip
    thread.join(30)
    assert seen["error"] is None and not thread.is_alive()
    assert run.result.arrived == 4 and run.result.collisions == 0
    assert seen["vehicles"] == {v.vehicle_id for v in sc.vehicles}
    assert abs(seen["steps"] - run.bridge.result.steps) <= 1


def test_a_recorded_run_keeps_what_each_vehicle_was_told(tmp_path: Path) -> None:
    """``record``: every vehicle's trace, with what each connected one drove on in each
    step (the advisory's mode, tick, age; None on SUMO's own driving, always for a human);
    a collision's record is the pair's last 3 s of it."""
    from clients.sumo.run import case_trace, collision_records

    imap = default_map()
    netmap = write_network(imap, tmp_path)
    sc = sample_scenario(imap, 3, 4, penetration=0.5)
    run = asyncio.run(run_case_traced(imap, netmap, sc, None, tmp_path, api="libsumo",
                                      planner=make_planner("apg", imap), record=True))  # fmt: skip
    assert run.result.collisions == 0 and not collision_records(imap, run.bridge)
    trace = case_trace(imap, run.bridge)
    assert len(trace) == 4 and {t["kind"] for t in trace.values()} == {"cav", "hdv"}
    for vid, t in trace.items():
        told = [step[4] for step in t["steps"]]
        assert len(t["steps"]) > 50 and t["route"] == imap.paths[run.bridge.routes[vid]].route_id
        if t["kind"] == "hdv":
            assert all(x is None for x in told)
        else:  # advised most of the way, on SUMO's clock at once (age 0), and never on
            # an expired one (the last is followed for its 0.5 s past the zone's end)
            advised = [x for x in told if x is not None]
            assert len(advised) > 0.8 * len(told)
            assert {x[0] for x in advised} <= {"optimal", "fallback"}
            assert all(x[2] <= 0.5 + 1e-9 for x in advised)
            assert sum(x[2] == 0.0 for x in advised) > 0.9 * len(advised)
    cav, hdv = (next(v for v, t in trace.items() if t["kind"] == k) for k in ("cav", "hdv"))
    t_hit = trace[cav]["steps"][40][0]
    run.bridge.collisions.append((t_hit, cav, hdv, ":C_0_0"))  # as SUMO would report it
    run.bridge.collisions.append((t_hit + 0.1, hdv, cav, ":C_0_0"))  # the same pair again
    (rec,) = collision_records(imap, run.bridge)
    assert rec["t_s"] == round(t_hit, 2) and [p["vehicle_id"] for p in rec["pair"]] == [cav, hdv]
    for p in rec["pair"]:
        times = [step[0] for step in p["steps"]]
        assert times[-1] == round(t_hit, 2) and times[-1] - times[0] <= 3.0 + 1e-9
        assert p["steps"] == [st for st in trace[p["vehicle_id"]]["steps"] if st[0] in times]
