"""The app: nothing connects until its lifespan, the OpenAPI document describes every
endpoint and the WebSocket, and each error maps to its status code in one place."""

from __future__ import annotations

import asyncio
import json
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
    app = _app(http={"max_body_bytes": 4096}, registry={"stale_after_s": 60.0})
    good = json.loads(msg.encode(state("a", S_N, 50.0, 8.0, 1)))
    no_plan, unknown, ok, again, u_turn, batch, huge = _call(
        app,
        ("GET", "/v1/plan", {}),
        ("GET", "/v1/vehicles/nobody", {}),
        ("POST", "/v1/states", {"json": good}),
        ("POST", "/v1/states", {"json": good}),  # the same seq again
        ("POST", "/v1/states", {"json": {**good, "exit": "S"}}),
        ("POST", "/v1/states", {"json": [{**good, "seq": 2}, {**good, "seq": 2}]}),
        ("POST", "/v1/states", {"content": b"[" + b" " * 5000 + b"]",
                                "headers": {"content-type": "application/json"}}),
    )  # fmt: skip
    assert (no_plan.status_code, unknown.status_code) == (503, 404)
    assert ok.status_code == 200 and ok.json() == {"accepted": 1, "rejected": []}
    assert again.status_code == 422 and again.json()["detail"][0]["reason"] == "stale_seq"
    assert u_turn.status_code == 422
    assert batch.status_code == 200 and batch.json()["accepted"] == 1
    assert batch.json()["rejected"][0]["reason"] == "stale_seq"
    assert huge.status_code == 413
    rsu = app.state.rsu
    assert rsu.metrics.rejects == {"stale_seq": 2, "invalid": 1, "oversized": 1}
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
