"""``apg fleet`` and ``apg demo``: the virtual fleet on a bus, and the one-command demo.

:func:`drive_fleet` runs a :class:`clients.fleet.Fleet` on a link with live progress on
stderr.  :func:`run_demo` is the main job a newcomer runs first: ``apg rsu`` as a child
process listening for Zenoh on loopback (no other server needed: the RSU's own session
is the peer the fleet connects to), its HTTP API on localhost, and the fleet in this
process; it waits until every vehicle has cleared or the duration is out, then prints
the summary and writes the trajectory plot (as ``apg experiment replay`` draws it).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import httpx

from clients.fleet import Fleet, FleetSummary
from clients.scenario import Scenario
from lab.replay import Replay, draw
from service.bus import VehicleLink
from solver.geometry import IntersectionMap

__all__ = ["DemoResult", "RsuProcess", "drive_fleet", "free_port", "port_free", "run_demo"]


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether nothing listens on ``host:port`` (TCP)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class RsuProcess:
    """``apg rsu`` as a child process on loopback (Zenoh only, or Zenoh and Redis)."""

    def __init__(
        self,
        rsu_id: str,
        *,
        http_port: int,
        zenoh_port: int,
        redis_url: str | None = None,
        extra: Sequence[str] = (),
    ) -> None:
        self.rsu_id = rsu_id
        self.http_port = http_port
        self.zenoh_endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        self.url = f"http://127.0.0.1:{http_port}"
        self._cmd = [sys.executable, "-m", "service.cli", "rsu", "--rsu-id", rsu_id,
                     "--zenoh-listen", self.zenoh_endpoint, "--redis-url", redis_url or "none",
                     "--http-port", str(http_port), "--log-interval-s", "10", *extra]  # fmt: skip
        self.log = tempfile.TemporaryFile()  # its log: a pipe nobody reads could fill up
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        self.proc = subprocess.Popen(self._cmd, stdout=subprocess.DEVNULL, stderr=self.log, env=env)

    def log_tail(self, chars: int = 2000) -> str:
        self.log.seek(0)
        return self.log.read().decode(errors="replace")[-chars:]

    def wait_ready(self, timeout_s: float = 180.0) -> None:
        """Until ``/v1/health`` answers with a tick run (the solver warmed up first)."""
        assert self.proc is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"apg rsu exited ({self.proc.returncode}): {self.log_tail(1500)}"
                )
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(self.url + "/v1/health", timeout=1.0).json()["tick"] >= 1:
                    return
            time.sleep(0.2)  # polling a child process's readiness, with a deadline
        raise RuntimeError(f"apg rsu did not come up within {timeout_s:.0f} s")

    def health(self) -> dict[str, Any]:
        result: dict[str, Any] = httpx.get(self.url + "/v1/health", timeout=5.0).json()
        return result

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def close(self) -> None:
        self.stop()
        self.log.close()


async def drive_fleet(
    imap: IntersectionMap,
    scenario: Scenario,
    link: VehicleLink,
    *,
    seed: int,
    duration_s: float,
    leave_ids: Sequence[str] = (),
    progress: bool = True,
) -> tuple[Fleet, FleetSummary, Replay]:
    """Run the fleet on ``link`` (started and closed here) with a live status line."""
    from rich.console import Console

    fleet = Fleet(imap, scenario, link, seed=seed, duration_s=duration_s,
                  leave_ids=frozenset(leave_ids))  # fmt: skip
    console = Console(stderr=True)
    await link.start()
    try:
        if progress:
            with console.status("fleet starting") as status:

                def show(f: Fleet) -> None:
                    p = f.progress()
                    status.update(
                        f"fleet t={f.world.t:5.1f} s  vehicles {p['vehicles']}  cleared "
                        f"{p['cleared']}  collisions {p['collisions']}  advisories "
                        f"{f.counts.received}"
                    )

                result = await fleet.run(show)
        else:
            result = await fleet.run()
    finally:
        await link.close()
    summary = fleet.summary(result)
    return fleet, summary, Replay(imap, fleet.scenario, result, "apg")


@dataclass
class DemoResult:
    summary: FleetSummary
    health: dict[str, Any]
    plot: pathlib.Path
    ok: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.summary.to_dict(),
            "tick_p99_ms": self.health.get("tick_ms_p99"),
            "solve_p99_ms": self.health.get("solve_ms_p99"),
            "overruns": self.health.get("overruns"),
            "ticks": self.health.get("tick"),
            "plot": str(self.plot),
            "ok": self.ok,
        }


def run_demo(
    imap: IntersectionMap,
    scenario: Scenario,
    *,
    seed: int,
    duration_s: float,
    out_dir: str | pathlib.Path,
    http_port: int = 8000,
    zenoh_port: int = 7447,
    progress: bool = True,
) -> DemoResult:
    """The RSU in a child process, the fleet here; summary, health and the plot."""
    from rich.console import Console

    from service.bus.zenoh import ZenohLink

    console = Console(stderr=True)
    if not port_free(http_port):
        raise RuntimeError(f"port {http_port} is taken: stop what runs there or pass --http-port")
    if not port_free(zenoh_port):
        zenoh_port = free_port()
    rsu = RsuProcess("demo", http_port=http_port, zenoh_port=zenoh_port)
    rsu.start()
    try:
        with console.status("starting the RSU (the first run compiles the solver's kernels)"):
            rsu.wait_ready()
        console.print(
            f"RSU up: API at {rsu.url} (try {rsu.url}/v1/plan, {rsu.url}/docs), Zenoh at "
            f"{rsu.zenoh_endpoint}; advisories: apg obu --rsu-id demo --vehicle-id v0 "
            f"--via ws --url {rsu.url}"
        )
        link = ZenohLink("demo", connect=[rsu.zenoh_endpoint])
        _, summary, rep = asyncio.run(
            drive_fleet(imap, scenario, link, seed=seed, duration_s=duration_s, progress=progress)
        )
        health = rsu.health()
    finally:
        rsu.close()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ok = summary.collisions == 0 and summary.cleared == summary.vehicles
    verdict = "all cleared, no collision" if ok else "FAILED"
    title = (
        f"apg demo: {summary.vehicles} vehicles, seed {seed}, over Zenoh in real time: {verdict}"
    )
    plot = draw(rep, out / "demo.png", title=title)
    result = DemoResult(summary, health, plot, ok)
    (out / "summary.json").write_text(json.dumps(result.to_dict(), indent=2))
    return result
