"""The RSU end to end on real parts on loopback: a real uvicorn server on a free port,
real Zenoh sessions (multicast scouting off), the real Redis (or a private one).

A test vehicle's states over Zenoh, or over Redis, produce its advisories on Zenoh, on
Redis pub/sub and on the WebSocket within a few ticks; ``GET /v1/plan`` returns them;
bad messages are rejected and counted while the tick goes on; a stale vehicle leaves
the plan; a planner over its budget yields fallback advisories.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Iterator
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect as ws_connect

from clients.wire import Link, state_message
from service import messages as msg
from service.app import create_app
from service.bus.redis import RedisLink
from service.bus.zenoh import ZenohLink
from service.config import Settings
from service.server import make_bus
from solver.geometry import default_map
from tests.helpers import SlowPlanner
from tests.net import Collector, delete_redis_keys, free_port, new_rsu_id
from tests.service.conftest import Server

MAP = default_map()
S_N = MAP.route_index("S", "N")
W_E = MAP.route_index("W", "E")
DEADLINE_S = 8.0


@pytest.fixture(scope="module", autouse=True)
def _compiled(compiled: None) -> None:
    """As `apg rsu` does before its first tick."""


@contextlib.contextmanager
def rsu(
    redis_url: str, *, planner: Any = None, **kw: Any
) -> Iterator[tuple[Settings, Server, str]]:
    """An RSU on Zenoh and Redis with its API; yields its settings, server, endpoint."""
    zport, hport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    settings = Settings(
        rsu_id=new_rsu_id(),
        zenoh={"listen": [endpoint]},
        redis={"url": redis_url},
        http={"port": hport},
        insecure=True,
        **kw,
    )
    app = create_app(settings, make_bus(settings), imap=MAP, planner=planner)
    try:
        with Server(app, hport) as server:
            yield settings, server, endpoint
    finally:
        delete_redis_keys(redis_url, settings.rsu_id)


@contextlib.asynccontextmanager
async def links(
    settings: Settings, endpoint: str, redis_url: str
) -> AsyncIterator[tuple[ZenohLink, RedisLink]]:
    zl = ZenohLink(settings.rsu_id, connect=[endpoint])
    rl = RedisLink(settings.rsu_id, redis_url)
    await zl.start()
    await rl.start()
    try:
        yield zl, rl
    finally:
        await zl.close()
        await rl.close()


def state(vid: str, path: int, s: float, seq: int, kind: str = "cav") -> bytes:
    return msg.encode(state_message(MAP, vid, kind, path, s, 8.0, 0.0, seq))


async def drive(
    link: Link, until: Any, *, hdv_too: bool = True, timeout_s: float = DEADLINE_S
) -> int:
    """Publish states of CAV "a" (south to north) and HDV "b" (west to east) at 10 Hz,
    moving at 8 m/s, until ``until()`` holds; returns the last seq."""
    deadline = time.monotonic() + timeout_s
    seq = 0
    while not until():
        if time.monotonic() > deadline:
            raise AssertionError("not met within the deadline")
        seq += 1
        await link.publish_state("a", state("a", S_N, 30.0 + 0.8 * seq, seq))
        if hdv_too:
            await link.publish_state("b", state("b", W_E, 28.0 + 0.8 * seq, seq, kind="hdv"))
        await asyncio.sleep(0.1)
    return seq


async def advisories_everywhere(
    settings: Settings, server: Server, zl: ZenohLink, rl: RedisLink, sender: Link
) -> None:
    on_zenoh, on_redis = Collector(), Collector()
    await zl.subscribe_advisories("a", on_zenoh)
    await rl.subscribe_advisories("a", on_redis)
    on_ws: list[dict[str, Any]] = []
    ws_url = server.url.replace("http", "ws") + "/v1/ws?vehicle_id=a"
    async with ws_connect(ws_url) as ws:

        async def read() -> None:
            async for text in ws:
                on_ws.append(json.loads(text))

        reader = asyncio.create_task(read())
        sent = await drive(sender, lambda: on_zenoh.items and on_redis.items and on_ws)
        reader.cancel()
    # within a few ticks, counted in states sent (one a tick): the first advisory on each
    # channel was planned from one of the first states, and all three had one by the 10th
    assert sent <= 10, f"{sent} states sent before advisories arrived on all three"
    for raw in (on_zenoh.items[0], on_redis.items[0]):
        first = msg.Advisory.model_validate_json(raw)
        assert first.state_seq is not None and first.state_seq <= 5, first.state_seq
    for raw in (on_zenoh.items[-1], on_redis.items[-1]):
        adv = msg.Advisory.model_validate_json(raw)
        assert adv.vehicle_id == "a" and adv.rsu_id == settings.rsu_id
    assert on_ws[-1]["vehicle_id"] == "a"
    async with httpx.AsyncClient(base_url=server.url) as http:
        plan = (await http.get("/v1/plan")).json()
        vehicles = {v["vehicle_id"]: v for v in (await http.get("/v1/vehicles")).json()}
    assert [a["vehicle_id"] for a in plan["advisories"]] == ["a"]  # the HDV gets none
    assert set(plan["hdv_actions"]) == {"b"} and set(plan["phi"]) == {"a", "b"}
    assert vehicles["a"]["route_id"] == MAP.paths[S_N].route_id and vehicles["b"]["kind"] == "hdv"


def test_states_over_zenoh_give_advisories_on_zenoh_redis_and_websocket(redis_url: str) -> None:
    with rsu(redis_url) as (settings, server, endpoint):

        async def main() -> None:
            async with links(settings, endpoint, redis_url) as (zl, rl):
                await advisories_everywhere(settings, server, zl, rl, sender=zl)

        asyncio.run(main())


def test_states_over_redis_give_advisories_on_zenoh_redis_and_websocket(redis_url: str) -> None:
    with rsu(redis_url) as (settings, server, endpoint):

        async def main() -> None:
            async with links(settings, endpoint, redis_url) as (zl, rl):
                await advisories_everywhere(settings, server, zl, rl, sender=rl)

        asyncio.run(main())


def test_bad_messages_are_rejected_and_counted_while_the_tick_goes_on(redis_url: str) -> None:
    good = json.loads(state("x", S_N, 40.0, 1))
    bad = {
        "malformed_json": b'{"vehicle_id": "x", "v": ',
        "invalid": json.dumps({**good, "v": float("nan")}).encode(),  # a NaN token
        "unknown approach": json.dumps({**good, "entry": "Q"}).encode(),
        "oversized": json.dumps({**good, "pad": "x" * 10_000}).encode(),
    }
    with rsu(redis_url) as (settings, server, endpoint):

        async def main() -> None:
            async with links(settings, endpoint, redis_url) as (zl, rl):
                on_zenoh = Collector()
                await zl.subscribe_advisories("a", on_zenoh)
                await drive(zl, lambda: on_zenoh.items)
                async with httpx.AsyncClient(base_url=server.url) as http:
                    tick0 = (await http.get("/v1/health")).json()["tick"]
                    for payload in bad.values():
                        await zl.publish_state("x", payload)
                        await rl.publish_state("x", payload)
                    await zl.publish_state("a", state("a", S_N, 30.0, 1))  # a replay
                    # stamped now (a state from before the RSU started is implausible), and
                    # well ahead of "a" (one on top of it would be a ghost)
                    good = json.loads(state("x", S_N, 60.0, 1))
                    posted = await http.post("/v1/states", json={**good, "exit": "S"})
                    assert posted.status_code == 422
                    assert "U-turn" in posted.text or "exit" in posted.text
                    huge = await http.post(
                        "/v1/states", content=b"[" + b" " * 1_100_000 + b"]",
                        headers={"content-type": "application/json"},
                    )  # fmt: skip
                    assert huge.status_code == 413
                    ok = await http.post("/v1/states", json=[good, {**good, "seq": 2}])
                    assert ok.status_code == 200 and ok.json()["accepted"] == 2
                    n_before = len(on_zenoh.items)
                    await drive(zl, lambda: len(on_zenoh.items) >= n_before + 5)
                    health = (await http.get("/v1/health")).json()
                    metrics = (await http.get("/metrics")).text
            rejects = health["rejects"]
            assert rejects.get("malformed_json", 0) >= 2 and rejects.get("oversized", 0) >= 3
            assert rejects.get("invalid", 0) >= 5 and rejects.get("stale_seq", 0) >= 1
            assert health["tick"] >= tick0 + 5  # the tick went on
            assert 'apg_rejects_total{reason="oversized"}' in metrics
            assert "apg_tick_duration_ms_bucket" in metrics
            assert health["bus"]["zenoh"]["states_received"] > 0
            assert 'apg_bus_states_dropped_total{transport="redis"}' in metrics

        asyncio.run(main())


def test_a_stale_vehicle_leaves_the_plan(redis_url: str) -> None:
    with rsu(redis_url, registry={"stale_after_s": 0.3}) as (settings, _server, endpoint):

        async def main() -> None:
            async with links(settings, endpoint, redis_url) as (zl, _rl):
                plans = Collector()
                await zl.subscribe_plans(plans)

                def has(vid: str) -> bool:
                    if not plans.items:
                        return False
                    last = json.loads(plans.items[-1])
                    return vid in last["phi"] or vid in last["hdv_actions"]

                seq = await drive(zl, lambda: has("b"))
                # "b" falls silent; "a" keeps sending
                deadline = time.monotonic() + DEADLINE_S
                while has("b"):
                    assert time.monotonic() < deadline, "b never left the plan"
                    seq += 1
                    await zl.publish_state("a", state("a", S_N, 30.0 + 0.8 * seq, seq))
                    await asyncio.sleep(0.1)
                assert has("a")

        asyncio.run(main())


def test_a_planner_over_budget_yields_fallback_advisories(redis_url: str) -> None:
    with rsu(redis_url, planner=SlowPlanner(MAP, 0.15), tick={"solve_budget_ms": 40.0}) as (
        settings, server, endpoint,
    ):  # fmt: skip

        async def main() -> None:
            async with links(settings, endpoint, redis_url) as (zl, _rl):
                on_zenoh = Collector()
                await zl.subscribe_advisories("a", on_zenoh)
                await drive(zl, lambda: len(on_zenoh.items) >= 5)
                async with httpx.AsyncClient(base_url=server.url) as http:
                    health = (await http.get("/v1/health")).json()
            advisories = [msg.Advisory.model_validate_json(r) for r in on_zenoh.items]
            assert all(a.mode == "fallback" for a in advisories)
            assert all(a.acceleration <= 0.0 for a in advisories)
            assert health["overruns"] >= len(advisories) - 1

        asyncio.run(main())


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_apg_rsu_runs_as_a_process_and_stops_cleanly_on_a_signal(sig: signal.Signals) -> None:
    port = free_port()
    cmd = [sys.executable, "-m", "apg", "rsu", "--rsu-id", new_rsu_id(),
           "--http-port", str(port), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
           "--redis-url", "none", "--log-interval-s", "0.5", "--insecure"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60.0
        health: dict[str, Any] = {}
        while time.monotonic() < deadline and proc.poll() is None:
            with contextlib.suppress(httpx.HTTPError):
                health = httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=1.0).json()
                if health.get("tick", 0) >= 3:
                    break
            time.sleep(0.1)  # polling a child process's readiness, with a deadline
        assert health.get("transports") == "zenoh" and health["tick"] >= 3, health
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err.decode()[-2000:]
    log = err.decode()
    assert "stopped after" in log and " Hz, " in log  # the once-a-second line


def test_the_rsu_runs_on_redis_alone(redis_url: str) -> None:
    hport = free_port()
    settings = Settings(
        rsu_id=new_rsu_id(),
        zenoh={"enabled": False},
        redis={"url": redis_url},
        http={"port": hport},
        insecure=True,
    )
    bus = make_bus(settings)
    assert bus.name == "redis"
    app = create_app(settings, bus, imap=MAP)
    try:
        with Server(app, hport) as server:

            async def main() -> None:
                rl = RedisLink(settings.rsu_id, redis_url)
                await rl.start()
                try:
                    got = Collector()
                    await rl.subscribe_advisories("a", got)
                    await drive(rl, lambda: got.items)
                finally:
                    await rl.close()
                async with httpx.AsyncClient(base_url=server.url) as http:
                    health = (await http.get("/v1/health")).json()
                assert health["transports"] == "redis" and health["states_accepted"] > 0

            asyncio.run(main())
    finally:
        delete_redis_keys(redis_url, settings.rsu_id)
