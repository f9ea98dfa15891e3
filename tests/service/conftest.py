"""Fixtures and builders of the daemon's tests: a real Redis (tests.net), settings of
an RSU on the in-memory bus, vehicle states, and an RSU run with a test body beside it."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
import uvicorn

from clients.wire import state_message
from service import messages as msg
from service.bus.memory import MemoryBus, MemoryHub, MemoryLink
from service.config import Settings
from service.rsu import Rsu
from service.worker import warm_up
from solver.geometry import default_map
from tests.net import free_port, redis_url

__all__ = ["MAP", "S_N", "W_E", "Server", "compiled", "crossing_pair_advisories",
           "memory_settings", "redis_url", "run_rsu", "state"]  # fmt: skip

DEADLINE_S = 8.0
START_DEADLINE_S = 120.0  # the lifespan first starts the planner's worker and compiles it

MAP = default_map()
S_N = MAP.route_index("S", "N")
W_E = MAP.route_index("W", "E")


def state(vid: str, path: int, s: float, v: float, seq: int, kind: str = "cav") -> msg.VehicleState:
    """A vehicle's state at arc length ``s`` [m] on ``path`` at ``v`` [m/s]."""
    return state_message(MAP, vid, kind, path, s, v, 0.0, seq)


def memory_settings(**sections: Any) -> Settings:
    """Settings of RSU ``t1`` for the in-memory bus (the transports' settings unused);
    keyword arguments are top-level settings or whole sections as dicts."""
    sections.setdefault("zenoh", {"enabled": False})
    sections.setdefault("redis", {"url": "redis://unused"})
    return Settings(rsu_id="t1", insecure=True, **sections)


def run_rsu(rsu: Rsu, hub: MemoryHub, body: Callable[[MemoryLink], Awaitable[None]]) -> None:
    """Start ``rsu`` as the app's lifespan does, run ``body`` with a vehicle link on the
    same hub, then stop it."""

    async def main() -> None:
        await rsu.start()
        link = MemoryLink(hub, rsu.settings.rsu_id)
        await link.start()
        try:
            await body(link)
        finally:
            await link.close()
            await rsu.stop()

    asyncio.run(main())


def crossing_pair_advisories(rsu: Rsu, hub: MemoryHub, wanted: int) -> list[msg.Advisory]:
    """Two crossing CAVs report at 10 Hz until ``wanted`` advisories to one have come."""
    got: list[msg.Advisory] = []

    async def body(link: MemoryLink) -> None:
        await link.subscribe_advisories(
            "a", lambda raw: got.append(msg.Advisory.model_validate_json(raw))
        )
        for seq in range(1, 40):
            await link.publish_state("a", msg.encode(state("a", S_N, 40 + 0.8 * seq, 8, seq)))
            await link.publish_state("b", msg.encode(state("b", W_E, 38 + 0.8 * seq, 8, seq)))
            await asyncio.sleep(0.1)  # the vehicles' own 10 Hz
            if len(got) >= wanted:
                break

    run_rsu(rsu, hub, body)
    return got


@pytest.fixture
def memory_rsu() -> Callable[..., tuple[Rsu, MemoryHub]]:
    """A factory of RSUs on a fresh in-memory hub: ``memory_rsu(**settings)``, with
    ``thread_planner`` a planner object run in a thread (else the settings' planner in
    a worker process)."""

    def make(*, thread_planner: Any = None, **sections: Any) -> tuple[Rsu, MemoryHub]:
        hub = MemoryHub()
        bus = MemoryBus(hub, "t1")
        return Rsu(memory_settings(**sections), bus, planner=thread_planner), hub

    return make


class Server:
    """A real uvicorn serving ``app`` on 127.0.0.1:``port`` in a thread of its own."""

    def __init__(self, app: Any, port: int | None = None) -> None:
        self.port = free_port() if port is None else port
        self.server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                           lifespan="on")
        )  # fmt: skip
        self.thread = threading.Thread(target=self.server.run, name="uvicorn", daemon=True)

    def __enter__(self) -> Server:
        self.thread.start()
        deadline = time.monotonic() + START_DEADLINE_S
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.01)  # polling the server thread's readiness, with a deadline
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=DEADLINE_S)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


@pytest.fixture(scope="session")
def compiled() -> None:
    """The solver's kernels compiled once, as `apg rsu` does before its first tick."""
    warm_up(MAP)
