"""``apg demo``: the main job a newcomer runs first.

``apg rsu`` as a child process listening for Zenoh on loopback (no other server needed:
the RSU's own session is the peer the fleet connects to), its HTTP API on localhost,
and the fleet in this process; it waits until every vehicle has cleared or the
duration is out, then prints the summary and writes the trajectory plot (as
``apg experiment replay`` draws it)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import pathlib
import sys
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from apg.console import emit, fleet_line, stderr
from apg.options import scenario_arguments
from apg.vehicles import drive_fleet, make_link, scenario_of
from service.config import DEFAULT_HTTP_PORT
from service.process import RsuProcess, free_port, port_free

if TYPE_CHECKING:  # loaded when the demo runs, not for the parser
    from clients.fleet import FleetSummary
    from clients.scenario import Scenario
    from solver.geometry import IntersectionMap

__all__ = ["DemoResult", "add_parser", "run_demo"]

DEMO_ZENOH_PORT = 7447


def add_parser(sub: Any) -> None:
    demo = sub.add_parser(
        "demo",
        help="the RSU and a virtual fleet on an embedded Zenoh peer: no other server needed",
        description=(
            "Starts apg rsu (Zenoh on loopback, HTTP API on localhost) and a virtual fleet "
            "(the sampler's case, or --scenario FILE), runs until every vehicle has cleared "
            "or --duration, prints the summary and writes the trajectory plot to --out. "
            "Exits 1 on a collision or a vehicle that did not clear."
        ),
    )
    scenario_arguments(demo, duration=120.0)
    demo.add_argument(
        "--scenario",
        metavar="FILE",
        help="a scenario file instead of the sampler (e.g. scenarios/field_mixed.json)",
    )
    demo.add_argument("--out", default="demo-output", help="where the plot and summary go")
    demo.add_argument("--http-port", type=int, default=DEFAULT_HTTP_PORT, help="the RSU's API port")
    demo.add_argument(
        "--zenoh-port",
        type=int,
        default=DEMO_ZENOH_PORT,
        help="the RSU's Zenoh port (a free one if taken)",
    )
    demo.add_argument("--linger", type=float, default=0.0, metavar="S",
                      help="keep the RSU and its page up S seconds after the fleet is done "
                      "(Ctrl-C ends it early), to look at the page and replay the run")  # fmt: skip
    demo.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    demo.set_defaults(run=run)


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
    http_port: int = DEFAULT_HTTP_PORT,
    zenoh_port: int = DEMO_ZENOH_PORT,
    progress: bool = True,
    linger_s: float = 0.0,
) -> DemoResult:
    """The RSU in a child process, the fleet here; summary, health and the plot.  The
    RSU records the run (``recording.jsonl`` in ``out_dir``, for its page's replay) and
    stays up ``linger_s`` after the fleet is done."""
    console = stderr()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "recording.jsonl"
    if not port_free(http_port):
        raise RuntimeError(f"port {http_port} is taken: stop what runs there or pass --http-port")
    if not port_free(zenoh_port):
        zenoh_port = free_port()
    # open on loopback (--insecure): the RSU says so in its log and /v1/health
    rsu = RsuProcess("demo", http_port=http_port, zenoh_port=zenoh_port, insecure=True,
                     extra=["--record", str(recording.resolve())])  # fmt: skip
    rsu.start()
    try:
        with console.status("starting the RSU (the first run compiles the solver's kernels)"):
            rsu.wait_ready()
        console.print(
            f"RSU up: API at {rsu.url} (try {rsu.url}/v1/plan, {rsu.url}/docs), Zenoh at "
            f"{rsu.zenoh_endpoint}; advisories: apg obu --rsu-id demo --vehicle-id v0 "
            f"--via ws --url {rsu.url}"
        )
        console.print(f"Operator page: {rsu.url}/ (live: the vehicles, the plan, health)")
        console.print(
            "Open to anyone on this machine (--insecure, loopback only); a deployment "
            "gives each way in its credentials: docs/security.md"
        )
        link = make_link("zenoh", "demo", zenoh_connect=[rsu.zenoh_endpoint])
        _, summary, rep = asyncio.run(
            drive_fleet(imap, scenario, link, seed=seed, duration_s=duration_s, progress=progress)
        )
        health = rsu.health()
        if linger_s > 0:
            console.print(
                f"The fleet is done. The page stays up {linger_s:g} s (Ctrl-C ends it): "
                f"{rsu.url}/ ; to watch the run again, 'Replay a recording' there and pick "
                f"{recording}"
            )
            with contextlib.suppress(KeyboardInterrupt):
                time.sleep(linger_s)
    finally:
        rsu.close()
    ok = summary.collisions == 0 and summary.cleared == summary.vehicles
    verdict = "all cleared, no collision" if ok else "FAILED"
    title = (
        f"apg demo: {summary.vehicles} vehicles, seed {seed}, over Zenoh in real time: {verdict}"
    )
    from lab.replay import draw  # matplotlib and scipy: only for the plot

    plot = draw(rep, out / "demo.png", title=title)
    result = DemoResult(summary, health, plot, ok)
    (out / "summary.json").write_text(json.dumps(result.to_dict(), indent=2))
    return result


def run(args: argparse.Namespace) -> int:
    try:
        imap, scenario = scenario_of(args)
    except ValueError as exc:
        print(f"apg demo: {exc}", file=sys.stderr)
        return 2
    try:
        result = run_demo(
            imap, scenario, seed=args.seed, duration_s=args.duration, out_dir=args.out,
            http_port=args.http_port, zenoh_port=args.zenoh_port, linger_s=args.linger,
        )  # fmt: skip
    except RuntimeError as exc:
        print(f"apg demo: {exc}", file=sys.stderr)
        return 1
    doc = result.to_dict()
    emit(doc, args.json, lambda: fleet_line(doc) + "\n" + (
        f"RSU: {doc['ticks']} ticks, tick p99 {doc['tick_p99_ms']:.1f} ms, "
        f"{doc['overruns']} overruns; plot: {doc['plot']}"
    ))  # fmt: skip
    return 0 if result.ok else 1
