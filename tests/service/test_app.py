"""The app: nothing connects until its lifespan, the OpenAPI document describes every
endpoint and the WebSocket, and each error maps to its status code in one place."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import socket
import time
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect as ws_connect

from service import messages as msg
from service.app import create_app, error_response
from service.bus import TransportError
from service.bus.memory import MemoryBus, MemoryHub
from service.errors import NoPlanYet, Rejected, UnknownVehicle
from solver.apg import APGPlanner
from tests.service.conftest import MAP, S_N, W_E, Server, memory_settings, state

PATHS = {"/v1/health", "/v1/intersection", "/v1/vehicles", "/v1/vehicles/{vehicle_id}",
         "/v1/plan", "/v1/plan/history", "/v1/states", "/metrics"}  # fmt: skip
SCHEMAS = {"Advisory", "HTTPValidationError", "Health", "Plan", "StatesAccepted",
           "ValidationError", "VehicleState", "VehicleView"}  # fmt: skip


def _app(**sections: Any) -> Any:
    return create_app(
        memory_settings(**sections), MemoryBus(MemoryHub(), "t1"), imap=MAP,
        planner=APGPlanner(MAP),
    )  # fmt: skip


def test_creating_the_app_connects_nothing() -> None:
    bus = MemoryBus(MemoryHub(), "t1")
    create_app(memory_settings(), bus, imap=MAP, planner=APGPlanner(MAP))
    with pytest.raises(TransportError, match="not started"):
        asyncio.run(bus.publish_plan(b"{}"))


def test_openapi_describes_every_endpoint_and_the_websocket() -> None:
    doc = _app(http={"ws_queue": 7}).openapi()
    assert set(doc["paths"]) == PATHS
    assert set(doc["components"]["schemas"]) >= SCHEMAS
    description = doc["info"]["description"]
    assert "/v1/ws" in description and "apg/t1/advisory/" in description
    assert "falls 7 messages behind" in description
    post = doc["paths"]["/v1/states"]["post"]
    assert {"200", "413", "422"} <= set(post["responses"])
    health = doc["components"]["schemas"]["Health"]["properties"]
    assert {"states_dropped", "bus", "ws_dropped", "skipped_slots"} <= set(health)


def _call(app: Any, *requests: tuple[str, str, dict[str, Any]]) -> list[httpx.Response]:
    """The requests against the app in-process (its lifespan not run: no tick)."""

    async def main() -> list[httpx.Response]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://rsu") as http:
            return [await http.request(method, url, **kw) for method, url, kw in requests]

    return asyncio.run(main())


def test_every_error_has_its_status_code_and_rejects_are_counted() -> None:
    # a vehicle stays fresh for the test's length, however loaded the machine
    app = _app(http={"max_body_bytes": 4096}, registry={"stale_after_s": 60.0},
               max_message_bytes=1024)  # fmt: skip
    good = json.loads(msg.encode(state("a", S_N, 50.0, 8.0, 1)))
    padded = json.dumps(good)[:-1].encode() + b" " * 1200 + b"}"  # valid, but over 1 KB
    no_plan, unknown, ok, again, u_turn, batch, huge, fat = _call(
        app,
        ("GET", "/v1/plan", {}),
        ("GET", "/v1/vehicles/nobody", {}),
        ("POST", "/v1/states", {"json": good}),
        ("POST", "/v1/states", {"json": good}),  # the same seq again
        ("POST", "/v1/states", {"json": {**good, "exit": "S"}}),
        ("POST", "/v1/states", {"json": [{**good, "seq": 2}, {**good, "seq": 2}]}),
        ("POST", "/v1/states", {"content": b"[" + b" " * 5000 + b"]",
                                "headers": {"content-type": "application/json"}}),
        # one state is held to --max-message-bytes, as on the buses
        ("POST", "/v1/states", {"content": padded,
                                "headers": {"content-type": "application/json"}}),
    )  # fmt: skip
    assert (no_plan.status_code, unknown.status_code) == (503, 404)
    assert ok.status_code == 200 and ok.json() == {"accepted": 1, "rejected": []}
    assert again.status_code == 422 and again.json()["detail"][0]["reason"] == "stale_seq"
    assert u_turn.status_code == 422
    assert batch.status_code == 200 and batch.json()["accepted"] == 1
    assert batch.json()["rejected"][0]["reason"] == "stale_seq"
    assert huge.status_code == 413 and fat.status_code == 413
    rsu = app.state.rsu
    assert rsu.metrics.rejects == {"stale_seq": 2, "invalid": 1, "oversized": 2}
    assert rsu.metrics.states_accepted == 2


def test_the_status_table() -> None:
    cases = [(Rejected("oversized", "x"), 413), (Rejected("off_map", "x"), 422),
             (UnknownVehicle("v"), 404), (NoPlanYet(), 503)]  # fmt: skip
    assert [error_response(exc).status_code for exc, _ in cases] == [code for _, code in cases]
    with pytest.raises(TypeError):
        error_response(ValueError("not the API's"))


@pytest.mark.usefixtures("compiled")
def test_the_websocket_streams_plans_or_one_vehicles_advisories() -> None:
    with Server(_app()) as server:

        async def main() -> tuple[msg.Advisory, msg.Plan, dict[str, Any]]:
            ws_url = server.url.replace("http", "ws") + "/v1/ws"
            async with httpx.AsyncClient(base_url=server.url) as http:

                async def report(seq: int) -> None:
                    for vid, path in (("a", S_N), ("b", W_E)):
                        body = json.loads(msg.encode(state(vid, path, 45.0 + seq, 8.0, seq)))
                        assert (await http.post("/v1/states", json=body)).status_code == 200

                await report(1)
                async with (
                    ws_connect(ws_url + "?vehicle_id=a") as mine,
                    ws_connect(ws_url) as every,
                ):
                    await report(2)
                    advisory = msg.Advisory.model_validate_json(
                        await asyncio.wait_for(mine.recv(), 5.0)
                    )
                    plan = msg.Plan.model_validate_json(await asyncio.wait_for(every.recv(), 5.0))
                    health = (await http.get("/v1/health")).json()
            return advisory, plan, health

        advisory, plan, health = asyncio.run(main())
    assert advisory.vehicle_id == "a" and advisory.rsu_id == "t1"
    assert {a.vehicle_id for a in plan.advisories} == {"a", "b"}
    assert health["ws_clients"] == 2 and health["ws_dropped"] == 0


def test_http_refuses_what_the_buses_refuse_and_a_batch_keeps_its_good_items() -> None:
    """The body goes through the buses' own decoder: a number as a string or a boolean,
    5.0 for an integer, an unknown field or another schema_version are each refused with
    the buses' reason; a batch keeps its good items; a chunked body with no length is
    cut off at the limit."""
    app = _app(http={"max_body_bytes": 4096}, registry={"stale_after_s": 60.0})
    good = json.loads(msg.encode(state("a", S_N, 50.0, 8.0, 1)))

    async def chunks() -> Any:
        for _ in range(100):
            yield b" " * 1000  # 100 kB in all, with no Content-Length

    responses = _call(
        app,
        ("POST", "/v1/states", {"json": {**good, "v": "5.0"}}),
        ("POST", "/v1/states", {"json": {**good, "v": True}}),
        ("POST", "/v1/states", {"json": {**good, "seq": 5.0}}),
        ("POST", "/v1/states", {"json": {**good, "colour": "red"}}),
        ("POST", "/v1/states", {"json": {**good, "schema_version": 2}}),
        ("POST", "/v1/states", {"json": [{**good, "seq": 3}, {**good, "seq": 4.0}, 7]}),
        ("POST", "/v1/states", {"content": chunks(),
                                "headers": {"content-type": "application/json"}}),
    )  # fmt: skip
    codes = [r.status_code for r in responses]
    assert codes == [422, 422, 422, 422, 422, 200, 413]
    reasons = [r.json()["detail"][0]["reason"] for r in responses[:5]]
    assert reasons == ["invalid", "invalid", "invalid", "invalid", "unsupported_version"]
    batch = responses[5].json()
    assert batch["accepted"] == 1
    assert [(r["index"], r["reason"]) for r in batch["rejected"]] == [
        (1, "invalid"), (2, "malformed_json")
    ]  # fmt: skip
    rsu = app.state.rsu
    assert rsu.metrics.rejects == {"invalid": 5, "unsupported_version": 1, "malformed_json": 1,
                                   "oversized": 1}  # fmt: skip
    assert rsu.metrics.states_accepted == 1


def _silent_ws_client(port: int, path: str) -> socket.socket:
    """A WebSocket client that does the handshake and then never reads: a raw socket
    with a small receive buffer, so that the server's sends back up soon."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    # small segments: the server's send buffer is sized from them (loopback's 64 kB MSS
    # would let it hold megabytes before a send blocks)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_MAXSEG, 536)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
        f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
        "Sec-WebSocket-Version: 13\r\n\r\n".encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)  # the 101 response, byte by byte: nothing after it is read
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock


@pytest.mark.usefixtures("compiled")
def test_a_websocket_client_that_never_reads_is_dropped_and_closed() -> None:
    """A client that never reads, beside one that does: with a queue it never fills
    (the full queue's drop is `tests/service/test_hub.py`'s), the silent one is dropped
    once a send to it has not gone out for 2 s, counted, and its connection closed by
    the server, while the reading one gets every plan throughout."""
    app = _app(http={"ws_queue": 100_000}, registry={"stale_after_s": 600.0})
    with Server(app) as server:
        rsu = app.state.rsu
        for k, path in enumerate([S_N, W_E] * 4):  # eight vehicles: plans of some kB
            lo, _ = MAP.cooperation_zone_m(path)
            s_m = lo + 5.0 + 8.0 * (k // 2)
            body = json.loads(msg.encode(state(f"v{k}", path, s_m, 0.0, 1)))
            assert httpx.post(server.url + "/v1/states", json=body).status_code == 200
        silent = _silent_ws_client(server.port, "/v1/ws")

        async def read_along() -> int:
            got = 0
            async with ws_connect(server.url.replace("http", "ws") + "/v1/ws") as reader:
                for _ in range(900):  # at most 90 s of plans
                    await asyncio.wait_for(reader.recv(), 5.0)
                    got += 1
                    if rsu.metrics.ws_dropped:
                        break
            return got

        got = asyncio.run(read_along())
        size = len(msg.encode(rsu.ticker.current))
        assert rsu.metrics.ws_dropped == 1, f"the silent client was never dropped ({size} B)"
        deadline = time.monotonic() + 20.0
        while rsu.metrics.ws_clients and time.monotonic() < deadline:
            time.sleep(0.05)  # the reader's own close is on its way
        assert rsu.metrics.ws_clients == 0
        # the server ends the connection: what it had sent, then the end (or a reset)
        silent.settimeout(30.0)
        with contextlib.suppress(ConnectionResetError):
            while silent.recv(1 << 16):
                pass
        silent.close()
    assert got > 5  # the reading client was served throughout
