"""The whole system as separate programs on real transports: ``apg demo``, ``apg fleet``
and ``apg obu`` against ``apg rsu`` over Zenoh and over Redis, and an RSU restart in the
middle of a run.  Every process is real; Zenoh on loopback with scouting off, Redis the
shared server (or one the tests start)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from clients.fleet import Fleet
from clients.scenario import load_scenario, sample_scenario
from clients.wire import state_message
from service import messages as msg
from service.auth import new_token
from service.bus.zenoh import ZenohLink, ZenohTls
from service.process import RsuProcess
from service.signing import Signer
from solver.geometry import default_map
from tests.apg.fleet import TimedLink, drive_with_fault
from tests.net import child_pids, delete_redis_keys, free_port, new_rsu_id, process_alive

MAP = default_map()
APG = [sys.executable, "-m", "apg"]


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's signature and IHDR chunk (ValueError if not a PNG)."""
    head = path.read_bytes()[:24]
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a PNG")
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def test_the_demo_runs_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    cmd = [*APG, "demo", "--vehicles", "4", "--seed", "0", "--out", str(out), "--json",
           "--http-port", str(free_port()), "--zenoh-port", str(free_port())]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    doc = json.loads(done.stdout)
    assert doc["vehicles"] == 4 and doc["cleared"] == 4 and doc["collisions"] == 0
    # overruns depend on the machine's load: a benchmark's figure, not this test's
    assert doc["advisories_received"] > 0 and doc["ticks"] > 0 and doc["overruns"] >= 0
    width, height = png_size(out / "demo.png")
    assert width > 400 and height > 300
    assert json.loads((out / "summary.json").read_text())["ok"] is True
    assert "API at http://127.0.0.1:" in done.stderr


@pytest.mark.parametrize("bus", ["zenoh", "redis"])
def test_fleet_rsu_and_obu_as_three_processes(bus: str, redis_url: str) -> None:
    rsu_id = new_rsu_id()
    rsu = RsuProcess(rsu_id, http_port=free_port(), zenoh_port=free_port(), redis_url=redis_url)
    rsu.start()
    try:
        rsu.wait_ready()
        where = (
            ["--zenoh-connect", rsu.zenoh_endpoint]
            if bus == "zenoh"
            else ["--redis-url", redis_url]
        )
        obu = subprocess.Popen(
            [
                *APG,
                "obu",
                "--rsu-id",
                rsu_id,
                "--vehicle-id",
                "v0",
                "--via",
                bus,
                "--count",
                "5",
                *where,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(1.0)  # the OBU subscribes before the first advisory goes out
        fleet = subprocess.run(
            [*APG, "fleet", "--rsu-id", rsu_id, "--bus", bus, "--vehicles", "4",
             "--penetration", "1", "--seed", "1", "--duration", "60", "--json", *where],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        out, err = obu.communicate(timeout=30)
    finally:
        rsu.close()
        delete_redis_keys(redis_url, rsu_id)
    assert fleet.returncode == 0, fleet.stderr[-2000:]
    doc = json.loads(fleet.stdout)
    assert doc["vehicles"] == 4 and doc["cleared"] == 4 and doc["collisions"] == 0
    assert doc["advisories_received"] > 0
    assert obu.returncode == 0, err[-2000:]
    lines = [json.loads(line) for line in out.splitlines()]
    assert len(lines) == 5 and all(a["vehicle_id"] == "v0" and a["rsu_id"] == rsu_id for a in lines)
    assert all(a["mode"] in ("optimal", "fallback") and "age_ms" in a for a in lines)


def test_an_rsu_killed_mid_run_leaves_nothing_behind_and_a_new_one_takes_over(
    record_property: Any,
) -> None:
    """The RSU is killed (SIGKILL) 1.5 s into the run and a new one started on the same
    ports: the killed one's planner worker and resource tracker go with it (no orphans),
    the fleet sees the RSU's liveliness token vanish at once and its CAVs drive on their
    own fallback while no RSU is there, advisories come again
    once the new one is up (to the fleet over Zenoh and to an OBU over the WebSocket,
    which reconnects), nobody collides and the new RSU exits cleanly on SIGTERM."""
    http_port, zenoh_port = free_port(), free_port()
    rsu_id = new_rsu_id()
    first = RsuProcess(rsu_id, http_port=http_port, zenoh_port=zenoh_port)
    first.start()
    first.wait_ready()
    second = RsuProcess(rsu_id, http_port=http_port, zenoh_port=zenoh_port)
    back_at: list[float] = []
    killed_at: list[float] = []
    presence: list[tuple[float, bool]] = []
    orphans: list[int] = []

    def bounce() -> None:
        time.sleep(1.5)
        assert first.proc is not None
        children = child_pids(first.proc.pid)
        killed_at.append(time.time())
        first.proc.kill()
        first.proc.wait()
        deadline = time.monotonic() + 5.0
        while [p for p in children if process_alive(p)] and time.monotonic() < deadline:
            time.sleep(0.05)  # polling other processes' exit, with a deadline
        orphans.extend(p for p in children if process_alive(p))
        for pid in orphans:  # not to leave them behind if the test fails
            os.kill(pid, signal.SIGKILL)
        second.start()
        second.wait_ready()
        back_at.append(time.time())

    obu = subprocess.Popen(
        [
            *APG,
            "obu",
            "--rsu-id",
            rsu_id,
            "--vehicle-id",
            "v0",
            "--via",
            "ws",
            "--count",
            "1000",
            "--url",
            first.url,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        fleet, arrivals, _ = drive_with_fault(
            first.zenoh_endpoint, rsu_id, sample_scenario(MAP, 2, 4, penetration=1.0),
            seed=2, duration_s=25.0, fault=bounce, presence=presence,
        )  # fmt: skip
        time.sleep(1.0)
    finally:
        obu.terminate()
        out, err = obu.communicate(timeout=10)
        code = second.stop()
        first.close()
        second.close()
    assert back_at, "the RSU did not come back"
    assert orphans == [], "processes of the killed RSU outlived it"
    assert code == 0  # SIGTERM: a clean exit
    assert fleet.world.n_collisions == 0
    assert fleet.counts.own_fallbacks > 0  # CAVs braked on their own while it was gone
    # the fleet saw the RSU's liveliness token go with it, long before its last
    # advisories expired (0.5 s), and come back with the new one
    assert [alive for _, alive in presence] == [True, False, True], presence
    lost_after = presence[1][0] - killed_at[0]
    assert 0 <= lost_after < 0.5, lost_after
    assert presence[2][0] >= killed_at[0] and fleet.counts.rsu_lost == 1
    after = [t for t in arrivals if t > back_at[0]]
    assert len(after) > 10  # and drove on advisories again once it was back
    lines = [json.loads(line) for line in out.splitlines()]
    assert any(a["t"] > back_at[0] for a in lines)  # the WebSocket OBU reconnected
    assert "reconnecting" in err
    # the figures, for the record (pytest --junitxml); the asserts above are the test
    record_property("rsu_lost_seen_after_s", round(lost_after, 3))
    record_property("without_rsu_s", round(back_at[0] - killed_at[0], 2))
    record_property("first_advisory_after_back_s", round(min(after) - back_at[0], 3))
    record_property("own_fallback_steps", fleet.counts.own_fallbacks)
    record_property("collisions", fleet.world.n_collisions)
    record_property("all_cleared", fleet.world.all_out_of_zone())


def test_a_scenario_file_and_left_ids(tmp_path: Path) -> None:
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps({"seed": 4, "vehicles": [
        {"vehicle_id": "a1", "kind": "cav", "entry": "S", "exit": "N", "distance_m": 40,
         "v_mps": 8},
        {"vehicle_id": "h1", "kind": "hdv", "entry": "E", "exit": "W", "distance_m": 35,
         "v_mps": 7, "driver_type": "aggressive"},
        {"vehicle_id": "cav-real", "kind": "cav", "entry": "W", "exit": "E", "s_m": 30.0,
         "v_mps": 9},
    ]}))  # fmt: skip
    sc = load_scenario(MAP, path)
    assert [v.vehicle_id for v in sc.vehicles] == ["a1", "h1", "cav-real"]
    s_n = MAP.route_index("S", "N")
    assert sc.vehicles[0].path_index == s_n
    assert sc.vehicles[0].s_m == pytest.approx(MAP.paths[s_n].stop_line_s - 40)
    assert sc.vehicles[1].driver_type == "aggressive" and sc.vehicles[2].s_m == 30.0
    fleet = Fleet(MAP, sc, TimedLink(ZenohLink("t1"), []), leave_ids=frozenset({"cav-real"}))
    assert fleet.world.ids == ("a1", "h1")
    assert np.all(fleet.world.v > 0)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"vehicles": [{"vehicle_id": "x", "entry": "S", "exit": "Q",
                                              "distance_m": 40, "v_mps": 8}]}))  # fmt: skip
    with pytest.raises(ValueError, match="scenario file"):
        load_scenario(MAP, bad)


def test_a_fleet_on_a_gateway_certificate_drives_through_an_intruder(tmp_path: Path) -> None:
    """Every ingress with its credentials, no --insecure: ``apg fleet`` drives its four
    CAVs on one gateway certificate (``apg pki --gateway fleet=v0,...``) while another
    vehicle's certificate publishes the probe's attack: a ghost standing in the box
    under the fleet's ids with seq 10^12, on their keys and on its own. The access rules
    drop the first, the RSU rejects the second as wrong_sender, and the fleet clears."""
    imap = default_map()
    rsu_id = new_rsu_id()
    scenario = sample_scenario(imap, 1, 4, penetration=1.0)
    ids = [v.vehicle_id for v in scenario.vehicles]
    pki = tmp_path / "pki"
    made = subprocess.run([*APG, "pki", "--out", str(pki), "--rsu-id", rsu_id, "--vehicles",
                           "intruder", "--gateway", "fleet=" + ",".join(ids), "--days", "1"],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert made.returncode == 0, made.stderr
    reader = new_token("test", ["read"])
    (tmp_path / "tokens.json").write_text(json.dumps({"tokens": [reader["entry"]]}))
    tls = ["--zenoh-tls-ca", str(pki / "ca.pem")]
    rsu = RsuProcess(rsu_id, http_port=free_port(), zenoh_port=free_port(), zenoh_scheme="tls",
                     insecure=False, token=reader["token"],
                     extra=[*tls, "--zenoh-tls-cert", str(pki / "rsu.pem"), "--zenoh-tls-key",
                            str(pki / "rsu.key"), "--zenoh-access-file", str(pki / "access.json"),
                            "--http-tokens-file", str(tmp_path / "tokens.json")])  # fmt: skip
    rsu.start()
    try:
        rsu.wait_ready()
        fleet = subprocess.Popen(
            [*APG, "fleet", "--rsu-id", rsu_id, "--bus", "zenoh", "--zenoh-connect",
             rsu.zenoh_endpoint, *tls, "--zenoh-tls-cert", str(pki / "fleet.pem"),
             "--zenoh-tls-key", str(pki / "fleet.key"), "--vehicles", "4", "--penetration",
             "1", "--seed", "1", "--duration", "60", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip

        async def attack() -> None:
            link = ZenohLink(rsu_id, connect=[rsu.zenoh_endpoint], mode="client",
                             tls=ZenohTls(str(pki / "ca.pem"), str(pki / "intruder.pem"),
                                          str(pki / "intruder.key")))  # fmt: skip
            await link.start()
            try:
                path = imap.route_index("S", "N")
                p = imap.paths[path]
                lo, hi = p.box_entry_s, p.box_exit_s
                while fleet.poll() is None:
                    for vid in ids:
                        ghost = state_message(imap, vid, "cav", path, 0.5 * (lo + hi), 0.0,
                                              0.0, 10**12)  # fmt: skip
                        await link.publish_state(vid, msg.encode(ghost))  # its key: dropped
                        await link.publish_state("intruder", msg.encode(ghost))  # wrong_sender
                    await asyncio.sleep(0.1)
            finally:
                await link.close()

        asyncio.run(attack())
        out, err = fleet.communicate(timeout=30)
        health = rsu.health()
    finally:
        rsu.close()
    assert fleet.returncode == 0, (out, err[-2000:], health)
    doc = json.loads(out)
    assert doc["vehicles"] == 4 and doc["cleared"] == 4 and doc["collisions"] == 0
    assert doc["advisories_received"] > 0 and doc["rejected_advisories"] == 0
    assert health["open_ingresses"] == [] and health["rejects"].get("wrong_sender", 0) > 10
    assert set(health["rejects"]) == {"wrong_sender"}  # the ghosts on the fleet's keys never came


def test_signatures_tell_vehicles_apart_on_redis_and_refuse_forged_advisories(
    tmp_path: Path, redis_url: str
) -> None:
    """The gap Redis's ACL users leave (one stream for every vehicle's states, any
    holder of a password may publish on any channel), closed by signatures: the RSU
    signs its advisories and takes only signed states; ``apg fleet --bus redis`` signs
    with its gateway key and checks the RSU's. An attacker with Redis access adds the
    probe's ghosts (unsigned, and signed with its own key under the fleet's ids) and
    publishes a forged advisory (full throttle, valid for 3 s) on every CAV's channel 10
    times a second: the RSU refuses the ghosts, the fleet the forgeries, and it clears."""
    import redis

    imap = default_map()
    rsu_id = new_rsu_id()
    ids = [v.vehicle_id for v in sample_scenario(imap, 1, 4, penetration=1.0).vehicles]
    pki = tmp_path / "pki"
    make = [*APG, "pki", "--out", str(pki), "--rsu-id", rsu_id, "--vehicles", "intruder",
            "--gateway", "fleet=" + ",".join(ids), "--days", "1"]  # fmt: skip
    assert subprocess.run(make, capture_output=True, timeout=60).returncode == 0
    rsu = RsuProcess(rsu_id, http_port=free_port(), zenoh_port=free_port(), redis_url=redis_url,
                     extra=["--no-zenoh", "--signing-key", str(pki / "rsu.jwk"),
                            "--signing-state-keys", str(pki / "state-keys.jwks")])  # fmt: skip
    rsu.start()
    client = redis.Redis.from_url(redis_url)
    try:
        rsu.wait_ready()
        fleet = subprocess.Popen(
            [*APG, "fleet", "--rsu-id", rsu_id, "--bus", "redis", "--redis-url", redis_url,
             "--signing-key", str(pki / "fleet.jwk"), "--rsu-key", str(pki / "rsu.pub.jwk"),
             "--vehicles", "4", "--penetration", "1", "--seed", "1", "--duration", "60",
             "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        intruder = Signer.load(pki / "intruder.jwk")
        path = imap.route_index("S", "N")
        p = imap.paths[path]
        # the probe's forgery, well-formed: only its signature (none) gives it away
        forged = {"rsu_id": rsu_id, "tick": 1, "t": time.time(), "valid_until": time.time() + 3,
                  "mode": "optimal", "acceleration": 3.0, "target_speed": 15.0,
                  "planned_s": [1.0], "planned_v": [15.0], "dt": 0.5}  # fmt: skip
        while fleet.poll() is None:
            for vid in ids:
                ghost = msg.encode(state_message(imap, vid, "cav", path,
                                                 0.5 * (p.box_entry_s + p.box_exit_s), 0.0, 0.0,
                                                 10**12))  # fmt: skip
                stream = f"apg:{rsu_id}:state"
                client.xadd(stream, {b"data": ghost})
                client.xadd(stream, {b"data": intruder.sign(ghost)})
                now = time.time()
                fake = msg.Advisory(**{**forged, "vehicle_id": vid, "t": now,
                                       "valid_until": now + 3.0})  # fmt: skip
                client.publish(f"apg:{rsu_id}:advisory:{vid}", msg.encode(fake))
            time.sleep(0.1)
        out, err = fleet.communicate(timeout=30)
        health = rsu.health()
    finally:
        rsu.close()
        client.close()
        delete_redis_keys(redis_url, rsu_id)
    assert fleet.returncode == 0, (out, err[-2000:], health)
    doc = json.loads(out)
    assert doc["vehicles"] == 4 and doc["cleared"] == 4 and doc["collisions"] == 0
    assert doc["advisories_received"] > 0 and doc["unverified_advisories"] > 20
    rejects = health["rejects"]
    assert rejects.get("unsigned", 0) > 20 and rejects.get("wrong_sender", 0) > 20, rejects
    assert set(rejects) == {"unsigned", "wrong_sender"}, rejects  # the fleet's own all taken
