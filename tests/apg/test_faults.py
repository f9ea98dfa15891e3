"""Faults with a fleet running: a real ``apg rsu`` process, a virtual fleet driving
against it over Zenoh on loopback, and one part of the RSU failing mid-run.  Each
test asserts the same three things: nobody collides, advisories resume by themselves,
and ``/v1/health`` tells the truth throughout (sampled every 100 ms)."""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from clients.scenario import sample_scenario
from service.process import RsuProcess
from solver.geometry import default_map
from tests.apg.fleet import drive_with_fault
from tests.net import child_pids, free_port, new_rsu_id

MAP = default_map()


def the_planner_worker(rsu_pid: int) -> int:
    """The pid of the RSU's planner worker: its spawned child that is no resource
    tracker (Linux's /proc)."""
    for pid in child_pids(rsu_pid):
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
            return pid
    raise LookupError("the RSU has no planner worker")


class HealthLog:
    """``/v1/health`` every 100 ms in a thread, until stopped."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.samples: list[tuple[float, dict[str, Any]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(timeout=2.0) as client:
            while not self._stop.wait(0.1):
                try:
                    self.samples.append((time.time(), client.get(self.url + "/v1/health").json()))
                except httpx.HTTPError:
                    self.samples.append((time.time(), {"status": "unreachable"}))

    def __enter__(self) -> HealthLog:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


@dataclass
class Watched:
    """What a fleet run against an RSU process left: what ``drive`` returned, health
    every 100 ms, health 2 s after it (the degraded window passed), the RSU's exit code
    on SIGTERM and its log's tail."""

    result: Any
    samples: list[tuple[float, dict[str, Any]]]
    final: dict[str, Any]
    code: int | None
    log: str


def watched(rsu: RsuProcess, drive: Callable[[], Any]) -> Watched:
    """Wait for the started ``rsu``, run ``drive`` while sampling its health, then stop
    and close it (whatever happened)."""
    try:
        rsu.wait_ready()
        with HealthLog(rsu.url) as health:
            result = drive()
            time.sleep(2.0)  # the degraded window after the last fallback passes
            final = rsu.health()
    finally:
        code = rsu.stop()
        log = rsu.log_tail(4000)
        rsu.close()
    return Watched(result, health.samples, final, code, log)


def test_the_planner_killed_mid_run(record_property: Any) -> None:
    """SIGKILL of the planner's worker 2 s in: the RSU sends fallback advisories at once
    (cause planner_down) and says degraded with the reason while the worker is gone,
    starts a new one by itself, and then plans again and says ok.  (A solve starved of
    the CPU for 2 s by the tests around it would be taken for a hang, a second failure
    this test is not about: the hang time is 10 s here.)"""
    rsu = RsuProcess(new_rsu_id(), http_port=free_port(), zenoh_port=free_port(),
                     extra=["--tick-degraded-window-s", "1",
                            "--tick-planner-hang-s", "10"])  # fmt: skip
    rsu.start()
    killed_at: list[float] = []

    def kill() -> None:
        time.sleep(2.0)
        assert rsu.proc is not None
        os.kill(the_planner_worker(rsu.proc.pid), signal.SIGKILL)
        killed_at.append(time.time())

    run = watched(rsu, lambda: drive_with_fault(
        rsu.zenoh_endpoint, rsu.rsu_id, sample_scenario(MAP, 3, 6, penetration=1.0),
        seed=3, duration_s=30.0, fault=kill,
    ))  # fmt: skip
    (fleet, arrivals, _), final, code, log = run.result, run.final, run.code, run.log
    assert killed_at, "the worker was not killed"
    assert fleet.world.n_collisions == 0, log
    samples = [doc for t, doc in run.samples if t > killed_at[0]]
    down = [doc for doc in samples if doc.get("planner", {}).get("state") == "down"]
    assert down, "health never showed the planner down"
    assert all(d["status"] == "degraded" and "planner_down" in d["degraded"] for d in down)
    assert all(d["status"] != "unreachable" for _, d in run.samples)  # the API kept serving
    planner = final["planner"]
    assert planner["state"] == "up" and planner["restarts"] == 1, (planner, log)
    assert planner["failures"] == {"died": 1}, (planner, log)
    assert final["fallback_causes"].get("planner_down", 0) > 0
    # ok again, or degraded only by what a loaded machine does (a late tick, an overrun)
    assert not [r for r in final["degraded"] if "planner" in r], final["degraded"]
    back = max(t for t, doc in run.samples if doc.get("planner", {}).get("state") == "down")
    assert sum(t > back for t in arrivals) > 10  # advisories came again once it was back
    assert code == 0, log
    # the figures, for the record (pytest --junitxml); the asserts above are the test
    first_down = min(t for t, doc in run.samples if doc.get("planner", {}).get("state") == "down")
    record_property("health_down_after_kill_s", round(first_down - killed_at[0], 2))
    record_property("planner_down_s", round(back - killed_at[0], 2))
    record_property("fallback_ticks_planner_down", final["fallback_causes"]["planner_down"])
    record_property("advisories_after", sum(t > back for t in arrivals))
    record_property("collisions", fleet.world.n_collisions)
    record_property("all_cleared", fleet.world.all_out_of_zone())


def test_redis_frozen_then_killed_and_restarted_mid_run(record_property: Any) -> None:
    """An RSU on Zenoh and a Redis of the test's own; the fleet drives over Zenoh. Redis
    is frozen (SIGSTOP) for 3 s, then killed, then started again 3 s later. Zenoh's
    advisories never stop (the stalled transport holds up neither the tick nor the
    other), health says ``redis_down`` while it is gone, and once Redis is back the
    RSU reads and sends on it again by itself."""
    from service.bus.redis import RedisLink
    from tests.net import RedisServer, redis_server_executable

    redis = RedisServer(redis_server_executable(), free_port())
    redis.start()
    rsu = RsuProcess(new_rsu_id(), http_port=free_port(), zenoh_port=free_port(),
                     redis_url=redis.url, extra=["--tick-degraded-window-s", "1"])  # fmt: skip
    rsu.start()
    marks: dict[str, float] = {}

    def fault() -> None:
        time.sleep(2.0)
        assert redis.proc is not None
        redis.proc.send_signal(signal.SIGSTOP)
        marks["frozen"] = time.time()
        time.sleep(3.0)
        redis.proc.send_signal(signal.SIGCONT)
        marks["thawed"] = time.time()
        time.sleep(1.0)
        redis.stop()
        marks["killed"] = time.time()
        time.sleep(3.0)
        redis.start()
        marks["back"] = time.time()

    async def on_redis_after() -> list[bytes]:
        """A client of Redis, once it is back: the plans come on it again."""
        await asyncio.sleep(1.0)  # the reader back on its feet
        got: list[bytes] = []
        link = RedisLink(rsu.rsu_id, redis.url)
        await link.start()
        try:
            await link.subscribe_plans(got.append)
            for _ in range(50):
                if got:
                    break
                await asyncio.sleep(0.1)
        finally:
            await link.close()
        return got

    try:
        run = watched(rsu, lambda: drive_with_fault(
            rsu.zenoh_endpoint, rsu.rsu_id, sample_scenario(MAP, 4, 6, penetration=1.0),
            seed=4, duration_s=25.0, fault=fault, after=on_redis_after,
        ))  # fmt: skip
    finally:
        redis.stop()
    (fleet, arrivals, redis_got), final, code, log = run.result, run.final, run.code, run.log
    assert set(marks) == {"frozen", "thawed", "killed", "back"}
    assert fleet.world.n_collisions == 0, log
    # Zenoh's advisories kept coming while Redis was frozen and while it was gone
    frozen = [t for t in arrivals if marks["frozen"] + 0.5 < t < marks["thawed"]]
    gone = [t for t in arrivals if marks["killed"] + 0.5 < t < marks["back"]]
    assert len(frozen) > 10 and len(gone) > 10, (len(frozen), len(gone))
    during = [d for t, d in run.samples if marks["killed"] + 1.5 < t < marks["back"]]
    assert during and all(d["bus"]["redis"]["state"] == "down" for d in during)
    assert all("redis_down" in d["degraded"] and d["status"] == "degraded" for d in during)
    assert all(d["bus"]["zenoh"]["state"] == "up" for _, d in run.samples)
    assert redis_got, "no plan on Redis after it came back"
    assert final["bus"]["redis"]["state"] == "up"
    assert not [r for r in final["degraded"] if r.startswith("redis")], final["degraded"]
    assert final["publish_errors"] > 0  # the sends Redis failed were counted
    assert code == 0, log
    record_property("zenoh_advisories_while_frozen_3s", len(frozen))
    record_property("zenoh_advisories_while_gone_3s", len(gone))
    record_property("health_redis_down_samples", len(during))
    record_property("publish_errors", final["publish_errors"])
    record_property("collisions", fleet.world.n_collisions)
    record_property("all_cleared", fleet.world.all_out_of_zone())


def test_the_zenoh_router_between_the_rsu_and_the_fleet_killed_and_restarted(
    record_property: Any,
) -> None:
    """The RSU and the fleet meet only through a Zenoh router (as across a city: the
    fleet a client of it, as docs/deploy.md has vehicles), which is killed 2 s in and
    started again 3 s later on the same port. The fleet sees the
    RSU's token vanish at once and its CAVs fall back; the RSU's health says its Zenoh
    transport is down while it has nobody to talk to; once the router is back both
    sessions reconnect by themselves and advisories come again."""
    from tests.net import ZenohRouter

    router = ZenohRouter(free_port())
    router.start()
    rsu = RsuProcess(new_rsu_id(), http_port=free_port(), zenoh_port=free_port(),
                     extra=["--zenoh-connect", router.endpoint,
                            "--tick-degraded-window-s", "1"])  # fmt: skip
    rsu.start()
    marks: dict[str, float] = {}
    presence: list[tuple[float, bool]] = []

    def fault() -> None:
        time.sleep(2.0)
        marks["killed"] = time.time()  # taken before the kill: nothing can see it earlier
        router.kill()
        time.sleep(3.0)
        router.start()
        marks["back"] = time.time()

    try:
        run = watched(rsu, lambda: drive_with_fault(
            router.endpoint, rsu.rsu_id, sample_scenario(MAP, 5, 6, penetration=1.0),
            seed=5, duration_s=25.0, fault=fault, presence=presence, mode="client",
        ))  # fmt: skip
    finally:
        router.kill()
    (fleet, arrivals, _), final, code, log = run.result, run.final, run.code, run.log
    assert set(marks) == {"killed", "back"}
    assert fleet.world.n_collisions == 0, log
    assert [alive for _, alive in presence][:3] == [True, False, True], presence
    lost, found = presence[1][0], presence[2][0]
    assert 0 <= lost - marks["killed"] < 1.0 and found >= marks["back"], (marks, presence)
    during = [d for t, d in run.samples if marks["killed"] + 0.5 < t < marks["back"]]
    assert during and all(d["bus"]["zenoh"]["state"] == "down" for d in during)
    assert all("zenoh_down" in d["degraded"] for d in during)
    assert not [t for t in arrivals if marks["killed"] + 0.2 < t < marks["back"]]
    assert sum(t > found for t in arrivals) > 10  # advisories came again by themselves
    assert final["bus"]["zenoh"]["state"] == "up"
    assert code == 0, log
    record_property("rsu_lost_seen_after_s", round(lost - marks["killed"], 3))
    record_property("rsu_found_after_router_back_s", round(found - marks["back"], 3))
    record_property("first_advisory_after_found_s",
                    round(min(t for t in arrivals if t > found) - found, 3))  # fmt: skip
    record_property("collisions", fleet.world.n_collisions)
    record_property("all_cleared", fleet.world.all_out_of_zone())
