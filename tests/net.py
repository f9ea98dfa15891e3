"""Network helpers shared by the tests on real servers: free ports, unique RSU ids,
a payload collector with deadlines, and a private ``redis-server`` when the shared one
at 127.0.0.1:6379 does not answer (without either, Redis tests skip; with ``CI=true``
they fail)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import redis

from service.process import free_port as free_port  # one helper for tests, bench and demo

DEADLINE_S = 5.0
SHARED_REDIS_URL = "redis://127.0.0.1:6379/0"


def child_pids(pid: int) -> list[int]:
    """The children of process ``pid``, from every thread of it (Linux's /proc)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(p) for p in (task / "children").read_text().split()]
    return out


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and has not exited (a zombie has)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):  # gone, or reaped while being read
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def new_rsu_id() -> str:
    """A unique id within ``[A-Za-z0-9_-]{1,32}``."""
    return "t" + uuid.uuid4().hex[:20]


class Collector:
    """A handler that records payloads (and, for states, the sender each came with) and
    wakes waiters on each one."""

    def __init__(self) -> None:
        self.items: list[bytes] = []
        self.senders: list[str | None] = []
        self._event = asyncio.Event()

    def __call__(self, payload: bytes, sender: str | None = None) -> None:
        self.items.append(payload)
        self.senders.append(sender)
        self._event.set()

    async def wait(self, predicate: Callable[[list[bytes]], bool], timeout: float) -> bool:
        """Wait until ``predicate(items)`` holds or ``timeout`` passes [s]."""
        deadline = time.monotonic() + timeout
        while not predicate(self.items):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._event.wait(), remaining)
        return True


def unavailable(reason: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"Redis is required in CI: {reason}")
    pytest.skip(reason)


def pings(url: str) -> bool:
    """Whether a Redis answers at ``url`` (one that asks for a password answers too)."""
    try:
        with redis.Redis.from_url(url, socket_connect_timeout=0.5, socket_timeout=0.5) as r:
            return bool(r.ping())
    except redis.AuthenticationError:
        return True
    except (redis.RedisError, OSError):
        return False


class RedisServer:
    """A private ``redis-server`` on a fixed port, which a test may kill and restart."""

    def __init__(self, executable: str, port: int, extra: list[str] | None = None) -> None:
        self.executable = executable
        self.port = port
        self.extra = list(extra or [])
        self.url = f"redis://127.0.0.1:{port}/0"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [
                self.executable,
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--save",
                "",
                "--appendonly",
                "no",
                *self.extra,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + DEADLINE_S
        while not pings(self.url):
            if self.proc.poll() is not None or time.monotonic() >= deadline:
                self.stop()
                unavailable(f"redis-server on port {self.port} did not come up")
            time.sleep(0.02)  # polling a child process's readiness, with a deadline

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is None:
            return
        proc.kill()
        proc.wait(timeout=DEADLINE_S)


def redis_server_executable() -> str:
    executable = shutil.which("redis-server")
    if executable is None:
        unavailable("no Redis answers at 127.0.0.1:6379 and redis-server is not on PATH")
    assert executable is not None
    return executable


def delete_redis_keys(url: str, rsu_id: str) -> None:
    """Remove every Redis key of ``rsu_id`` (a test's own)."""
    with redis.Redis.from_url(url) as r:
        found = list(r.scan_iter(match=f"apg:{rsu_id}:*"))
        if found:
            r.delete(*found)


@pytest.fixture(scope="session")
def redis_url() -> Iterator[str]:
    """The shared Redis at 127.0.0.1:6379, or a private one started for this session."""
    url = SHARED_REDIS_URL
    if pings(url):
        yield url
        return
    server = RedisServer(redis_server_executable(), free_port())
    server.start()
    try:
        yield server.url
    finally:
        server.stop()


_ROUTER = """
import json, sys, time, zenoh
config = zenoh.Config()
config.insert_json5("mode", '"router"')
config.insert_json5("scouting/multicast/enabled", "false")
config.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
session = zenoh.open(config)
print("up", flush=True)
time.sleep(3600)
"""


class ZenohRouter:
    """A Zenoh router in a process of its own on a fixed loopback port, which a test may
    kill and start again (the zenoh-python wheel has no ``zenohd``; a router-mode
    session routes as one does)."""

    def __init__(self, port: int) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", _ROUTER, self.endpoint],
                                     stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert self.proc.stdout is not None
        if self.proc.stdout.readline().strip() != "up":
            self.kill()
            raise RuntimeError("the Zenoh router did not come up")

    def kill(self) -> None:
        proc, self.proc = self.proc, None
        if proc is not None:
            proc.kill()
            proc.wait(timeout=DEADLINE_S)
            if proc.stdout is not None:
                proc.stdout.close()
