"""Bearer tokens on the HTTP API and the WebSocket: 401 without or with an unknown
token, 403 without the scope, a vehicle's token for its own states only, health open,
refusals counted; and a token file that cannot be read stops the RSU with one line."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets

from service import messages as msg
from service.app import create_app
from service.auth import AuthError, TokenStore, new_token
from service.bus.memory import MemoryBus, MemoryHub
from solver.apg import APGPlanner
from tests.net import free_port
from tests.service.conftest import MAP, S_N, W_E, Server, memory_settings, state


@pytest.fixture
def tokens(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """A token file with a reader, two vehicles and an admin; the tokens by name."""
    made = {
        "ops": new_token("ops", ["read"]),
        "a": new_token("a", ["vehicle"], "a"),
        "b": new_token("b", ["vehicle"], "b"),
        "root": new_token("root", ["admin"]),
    }
    path = tmp_path / "tokens.json"
    path.write_text(json.dumps({"tokens": [m["entry"] for m in made.values()]}))
    return path, {name: m["token"] for name, m in made.items()}


def test_the_store_knows_each_token_by_its_digest_and_its_scopes(
    tokens: tuple[Path, dict[str, str]],
) -> None:
    path, tok = tokens
    assert tok["ops"] not in path.read_text()  # the file holds no token
    store = TokenStore.load(path)
    assert store.check(tok["ops"], "read").name == "ops"
    assert store.check(tok["root"], "vehicle").name == "root"  # admin may do anything
    assert store.check(tok["a"], "vehicle").vehicle_id == "a"
    refusals = [(None, "read", 401), ("", "read", 401), ("nope", "read", 401),
                (tok["ops"], "vehicle", 403), (tok["a"], "read", 403)]  # fmt: skip
    for token, scope, status in refusals:
        with pytest.raises(AuthError) as refused:
            store.check(token, scope)  # type: ignore[arg-type]
        assert refused.value.status == status


@pytest.mark.parametrize(
    ("doc", "why"),
    [
        ("not json", "token file"),
        ({"tokens": "x"}, '{"tokens": [...]}'),
        ({"tokens": [{"sha256": "0" * 64, "scopes": ["read"]}]}, "needs a name"),
        ({"tokens": [{"name": "n", "sha256": "xyz", "scopes": ["read"]}]}, "64 hex digits"),
        ({"tokens": [{"name": "n", "sha256": "0" * 64, "scopes": ["root"]}]}, "scopes must"),
        ({"tokens": [{"name": "n", "sha256": "0" * 64, "scopes": ["vehicle"]}]}, "vehicle_id"),
    ],
)
def test_a_bad_token_file_is_refused_with_what_is_wrong(tmp_path: Path, doc: Any, why: str) -> None:
    path = tmp_path / "t.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(ValueError) as bad:
        TokenStore.load(path)
    assert why in str(bad.value)


def _call(app: Any, *requests: tuple[str, str, str | None, Any]) -> list[httpx.Response]:
    async def main() -> list[httpx.Response]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://rsu") as http:
            out = []
            for method, url, token, body in requests:
                headers = {"Authorization": f"Bearer {token}"} if token else {}
                out.append(await http.request(method, url, headers=headers, json=body))
            return out

    return asyncio.run(main())


def test_every_route_asks_for_its_scope(tokens: tuple[Path, dict[str, str]]) -> None:
    path, tok = tokens
    app = create_app(memory_settings(http={"tokens_file": str(path)},
                                     registry={"stale_after_s": 60.0}),
                     MemoryBus(MemoryHub(), "t1"), imap=MAP, planner=APGPlanner(MAP))  # fmt: skip
    a = json.loads(msg.encode(state("a", S_N, 50.0, 8.0, 1)))
    b = json.loads(msg.encode(state("b", W_E, 50.0, 8.0, 1)))
    responses = _call(
        app,
        ("GET", "/v1/health", None, None),  # the liveness probe stays open
        ("GET", "/v1/vehicles", None, None),
        ("GET", "/v1/vehicles", "not-a-token", None),
        ("GET", "/v1/vehicles", tok["ops"], None),
        ("GET", "/metrics", None, None),
        ("GET", "/metrics", tok["ops"], None),
        ("POST", "/v1/states", tok["ops"], a),  # a reader cannot post
        ("POST", "/v1/states", tok["a"], a),  # a vehicle posts its own
        ("POST", "/v1/states", tok["a"], b),  # ...and not another's
        ("POST", "/v1/states", tok["a"], [{**a, "seq": 2}, {**b, "seq": 2}]),
        ("POST", "/v1/states", tok["root"], b),  # the admin posts anyone's
        ("GET", "/v1/intersection", tok["a"], None),  # a vehicle's token does not read
    )
    codes = [r.status_code for r in responses]
    assert codes == [200, 401, 401, 200, 401, 200, 403, 200, 422, 200, 200, 403], codes
    assert responses[1].headers["www-authenticate"] == "Bearer"
    assert "bearer token is required" in responses[1].json()["detail"]
    assert "no 'vehicle' scope" in responses[6].json()["detail"]
    assert responses[8].json()["detail"][0]["reason"] == "wrong_sender"
    batch = responses[9].json()
    assert batch["accepted"] == 1 and batch["rejected"][0]["reason"] == "wrong_sender"
    rsu = app.state.rsu
    assert rsu.metrics.auth_failures == {"401": 3, "403": 2}
    assert rsu.metrics.rejects == {"wrong_sender": 2}
    assert {v.state.vehicle_id for v in rsu.registry.vehicles()} == {"a", "b"}
    health = _call(app, ("GET", "/v1/health", None, None))[0].json()
    assert health["auth_failures"] == {"401": 3, "403": 2}
    spec = _call(app, ("GET", "/openapi.json", None, None))[0].json()
    assert "HTTPBearer" in spec["components"]["securitySchemes"]
    assert {"401", "403"} <= set(spec["paths"]["/v1/plan"]["get"]["responses"])


def test_the_websocket_wants_a_read_token_in_a_header_or_the_query(
    tokens: tuple[Path, dict[str, str]],
) -> None:
    path, tok = tokens
    app = create_app(memory_settings(http={"tokens_file": str(path)}),
                     MemoryBus(MemoryHub(), "t1"), imap=MAP, planner=APGPlanner(MAP))  # fmt: skip

    async def main(server: Server) -> list[Any]:
        url = server.url.replace("http", "ws") + "/v1/ws"
        out: list[Any] = []
        for target, headers in ((url, None), (f"{url}?access_token={tok['a']}", None),
                                (f"{url}?access_token={tok['ops']}", None),
                                (url, {"Authorization": f"Bearer {tok['ops']}"})):  # fmt: skip
            try:
                async with websockets.connect(target, additional_headers=headers,
                                              open_timeout=5) as ws:  # fmt: skip
                    out.append(json.loads(await asyncio.wait_for(ws.recv(), 5.0))["rsu_id"])
            except websockets.InvalidStatus as exc:
                out.append(exc.response.status_code)
        return out

    with Server(app) as server:
        got = asyncio.run(main(server))
    assert got == [403, 403, "t1", "t1"], got  # none, a vehicle's, then a reader's twice
    assert app.state.rsu.metrics.auth_failures == {"401": 1, "403": 1}


def test_an_unreadable_token_file_stops_the_rsu_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "tokens.json"
    bad.write_text('{"tokens": [{"name": "x"}]}')
    run = subprocess.run(
        [sys.executable, "-m", "apg", "rsu", "--rsu-id", "t1", "--redis-url", "none",
         "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--http-port", str(free_port()),
         "--http-tokens-file", str(bad), "--insecure"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 1
    errors = [line for line in run.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "sha256 must be 64 hex digits" in errors[0], run.stderr
