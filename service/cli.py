"""The ``apg`` command.

Subcommands: ``apg rsu`` (the daemon), ``apg fleet`` (virtual vehicles over the bus),
``apg obu`` (one vehicle's advisories), ``apg demo`` (the RSU and a fleet, no other
server needed), ``apg bench solver|tick`` and ``apg experiment ablation|replay``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

__all__ = ["main"]


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from exc
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError("vehicle counts must be positive")
    return values


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="apg", description="APG-RSU: the Adaptive Potential Game RSU"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    from service.config import PLANNERS, add_arguments

    rsu = sub.add_parser(
        "rsu",
        help="the RSU daemon: states in over Zenoh/Redis/HTTP, advisories out every tick",
        description=(
            "Gathers vehicle states over Zenoh and/or Redis (and POST /v1/states), runs the "
            "APG planner every tick, publishes advisories and plans, serves the REST and "
            "WebSocket API. Every option is also an APG_* environment variable; a flag wins."
        ),
    )
    add_arguments(rsu)
    _fleet_parsers(sub)
    bench = sub.add_parser("bench", help="benchmarks (not tests)")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    solver = bench_sub.add_parser(
        "solver",
        help="the paper's solver against scipy SLSQP on the same problems",
        description=(
            "Consecutive ticks of receding-horizon runs of seeded scenarios; both solvers get "
            "the same problem and warm start. Prints a table, or one JSON document with --json."
        ),
    )
    solver.add_argument("--vehicles", type=_int_list, default=[4, 8, 16, 32], help="e.g. 4,8,16,32")
    solver.add_argument("--trials", type=int, default=20, help="ticks per vehicle count")
    solver.add_argument("--seed", type=int, default=0)
    solver.add_argument(
        "--closed-loop-cases", type=int, default=30, help="all-CAV closed-loop cases (0: skip)"
    )
    solver.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    solver.add_argument("--plot", metavar="PNG", help="also write the results as a PNG plot")
    pls = bench_sub.add_parser(
        "planners",
        help="every method's tick time in the comparison's closed loop (the APG as baseline)",
        description=(
            "Runs --cases seeded cases per rate and vehicle count with each method and times "
            "every plan() call (no deadline). Prints a table, or one JSON document with --json."
        ),
    )
    pls.add_argument("--vehicles", type=_int_list, default=[8], help="e.g. 8,16")
    pls.add_argument("--rates", type=_float_list, default=[0.5, 1.0], help="e.g. 0.5,1.0")
    pls.add_argument("--cases", type=int, default=10, help="cases per rate")
    pls.add_argument("--seed", type=int, default=0)
    pls.add_argument("--methods", default=None, help="comma-separated (default all eight)")
    pls.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    pls.add_argument("--plot", metavar="PNG", help="also write box plots as a PNG")
    tick = bench_sub.add_parser(
        "tick",
        help="the RSU daemon under load: virtual CAVs at 10 Hz over Zenoh to apg rsu",
        description=(
            "Starts apg rsu on loopback per vehicle count and drives that many virtual CAVs "
            "over Zenoh; reports state-to-advisory latency, tick and solve times, overruns, "
            "and the maximum ingestion rate (at the largest count)."
        ),
    )
    tick.add_argument("--vehicles", type=_int_list, default=[8, 16, 32], help="e.g. 8,16,32")
    tick.add_argument("--seconds", type=float, default=30.0, help="per vehicle count")
    tick.add_argument("--tick-hz", type=float, default=10.0, help="the RSU's planning rate")
    tick.add_argument("--seed", type=int, default=0)
    tick.add_argument("--no-ingestion", action="store_true", help="skip the ingestion ramp")
    tick.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    exp = sub.add_parser("experiment", help="the paper's experiments")
    exp_sub = exp.add_subparsers(dest="experiment", required=True)
    abl = exp_sub.add_parser(
        "ablation",
        help="Table 1: the APG with and without its Shapley and preference updates",
        description=(
            "Every configuration on the same seeded mixed-traffic cases at each penetration "
            "rate; writes results.md, results.csv, results.json and PNG plots to --out."
        ),
    )
    abl.add_argument("--trials", type=int, default=100, help="cases per cell")
    abl.add_argument("--seed", type=int, default=0)
    abl.add_argument("--workers", type=int, default=2, help="worker processes")
    abl.add_argument("--out", default="results/ablation", help="output directory")
    abl.add_argument(
        "--rates", type=_float_list, default=None, help="penetration rates (default the six)"
    )
    abl.add_argument("--json", action="store_true", help="print the JSON document on stdout")
    cmp_ = exp_sub.add_parser(
        "compare",
        help="the paper's comparison: the APG against the baselines (Table 2 and figures)",
        description=(
            "Every method on the same seeded mixed-traffic cases at each penetration rate; "
            "writes results.md (collision rates laid out as the paper's Table 2), "
            "results.csv, results.json, cases.csv and PNG plots to --out."
        ),
    )
    cmp_.add_argument("--trials", type=int, default=100, help="cases per cell")
    cmp_.add_argument("--seed", type=int, default=0)
    cmp_.add_argument("--workers", type=int, default=2, help="worker processes")
    cmp_.add_argument("--out", default="results/compare", help="output directory")
    cmp_.add_argument(
        "--rates", type=_float_list, default=None, help="penetration rates (default the six)"
    )
    cmp_.add_argument("--methods", default=None, help="comma-separated (default all eight)")
    cmp_.add_argument(
        "--ticket-reach-m",
        type=float,
        default=None,
        help="humans count a standing vehicle as first at the all-way stop only this "
        "close before its stop line (default: anywhere, the committed tables' model)",
    )
    cmp_.add_argument("--json", action="store_true", help="print the JSON document on stdout")
    rep = exp_sub.add_parser(
        "replay",
        help="one case drawn: trajectories, speed and distance to exit per vehicle",
        description=(
            "Runs case --seed at --penetration exactly as the ablation and the comparison "
            "do and writes replay.png and replay.json to --out (replay.json: every "
            "vehicle's exit, and where each one still in stood when the run ended)."
        ),
    )
    rep.add_argument("--seed", type=int, required=True, help="the case (the ablation's case seed)")
    rep.add_argument("--penetration", type=_rate, required=True, help="CAV share in [0, 1]")
    rep.add_argument("--out", default="results/replay", help="output directory")
    rep.add_argument(
        "--planner",
        choices=(*PLANNERS, "none"),
        default="apg",
        help="the APG, a baseline of the comparison, or none: no RSU",
    )
    rep.add_argument("--no-shapley", action="store_true", help="every phi stays 1")
    rep.add_argument("--no-bp", action="store_true", help="HDV preferences stay at the prior")
    rep.add_argument(
        "--ticket-reach-m",
        type=float,
        default=None,
        help="humans count a standing vehicle as first at the all-way stop only this "
        "close before its stop line (default: anywhere, as the experiments ran)",
    )
    rep.add_argument("--json", action="store_true", help="print replay.json on stdout")
    fail = exp_sub.add_parser(
        "failures",
        help="how the comparison's failed cases failed: collision pairs, stall patterns",
        description=(
            "Replays every failed case of a comparison's cases.csv as the comparison ran "
            "it and writes failures.csv (one row per case: collision or stall, who was "
            "left, where, standing or not) and failures.md (per method, and each method's "
            "delay against the APG's on the cases both cleared) to --out."
        ),
    )
    fail.add_argument(
        "--cases", default="results/compare/cases.csv", help="apg experiment compare's cases.csv"
    )
    fail.add_argument("--methods", default=None, help="comma-separated (default all in the file)")
    fail.add_argument("--workers", type=int, default=2, help="worker processes")
    fail.add_argument(
        "--ticket-reach-m",
        type=float,
        default=None,
        help="the --ticket-reach-m the comparison ran with (default: anywhere)",
    )
    fail.add_argument("--out", default="results/compare", help="output directory")
    return parser


def _fleet_parsers(sub: Any) -> None:
    """``apg fleet``, ``apg obu`` and ``apg demo``."""
    fleet = sub.add_parser(
        "fleet",
        help="virtual vehicles in real time over Zenoh or Redis, driving on the advisories",
        description=(
            "Runs a scenario (the paper's sampler, or --scenario FILE) as virtual vehicles: "
            "each publishes its state at 10 Hz, CAVs apply their advisories (and brake to "
            "stop before the next conflict zone without a valid one), humans drive their "
            "models. Ends when every vehicle has left the cooperation zone or --duration; "
            "exits 1 on a collision or a vehicle that did not clear."
        ),
    )
    fleet.add_argument("--rsu-id", default="rsu1", help="the RSU to talk to (default rsu1)")
    fleet.add_argument("--bus", choices=("zenoh", "redis"), default="zenoh")
    fleet.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, repeatable (default tcp/127.0.0.1:7447)",
    )
    fleet.add_argument(
        "--zenoh-listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on"
    )
    fleet.add_argument("--redis-url", default="redis://127.0.0.1:6379/0", metavar="URL")
    fleet.add_argument("--map", metavar="PATH", help="intersection map JSON (default built in)")
    _scenario_arguments(fleet, duration=120.0)
    fleet.add_argument("--scenario", metavar="FILE", help="a scenario file instead of the sampler")
    fleet.add_argument(
        "--leave-id",
        action="append",
        default=[],
        metavar="ID",
        help="an id left to a real vehicle: the fleet simulates none by that id (repeatable)",
    )
    fleet.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    from clients.obu import VIAS

    obu = sub.add_parser(
        "obu",
        help="an on-board unit: one vehicle's advisories as JSON lines",
        description=(
            "Subscribes to --vehicle-id's advisories over Zenoh, Redis or the RSU's "
            "WebSocket and prints each as one JSON line (with age_ms, its age on "
            "arrival); reconnects when the RSU restarts."
        ),
    )
    obu.add_argument("--vehicle-id", required=True, metavar="ID")
    obu.add_argument("--via", choices=VIAS, default="zenoh")
    obu.add_argument("--rsu-id", default="rsu1")
    obu.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="repeatable (default tcp/127.0.0.1:7447)",
    )
    obu.add_argument("--redis-url", default="redis://127.0.0.1:6379/0", metavar="URL")
    obu.add_argument("--url", default="http://127.0.0.1:8000", help="the RSU's HTTP API (ws)")
    obu.add_argument("--count", type=int, metavar="N", help="exit after N advisories")
    demo = sub.add_parser(
        "demo",
        help="the RSU and a virtual fleet on an embedded Zenoh peer: no other server needed",
        description=(
            "Starts apg rsu (Zenoh on loopback, HTTP API on localhost) and a virtual fleet, "
            "runs until every vehicle has cleared or --duration, prints the summary and "
            "writes the trajectory plot to --out. Exits 1 on a collision or a vehicle that "
            "did not clear."
        ),
    )
    _scenario_arguments(demo, duration=120.0)
    demo.add_argument("--out", default="demo-output", help="where the plot and summary go")
    demo.add_argument("--http-port", type=int, default=8000, help="the RSU's API port")
    demo.add_argument(
        "--zenoh-port", type=int, default=7447, help="the RSU's Zenoh port (a free one if taken)"
    )
    demo.add_argument("--json", action="store_true", help="print the summary as one JSON document")


def _scenario_arguments(parser: argparse.ArgumentParser, *, duration: float) -> None:
    parser.add_argument("--vehicles", type=int, default=8, help="vehicles (default 8)")
    parser.add_argument(
        "--penetration", type=_rate, default=0.5, help="CAV share in [0, 1] (default 0.5)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the scenario's seed (default 0)")
    parser.add_argument(
        "--duration", type=float, default=duration, help=f"at most this long [s] ({duration:g})"
    )


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from exc
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError("a penetration rate lies in [0, 1]")
    return value


def _float_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not values or min(values) < 0 or max(values) > 1:
        raise argparse.ArgumentTypeError("penetration rates lie in [0, 1]")
    return values


def _experiment_ablation(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from lab.experiments import (
        CONFIGS,
        RATES,
        ablation,
        public,
        results_markdown,
        write_results,
    )

    if args.trials < 1 or args.workers < 1:
        print("apg: --trials and --workers must be at least 1", file=sys.stderr)
        return 2
    rates = tuple(args.rates) if args.rates else RATES
    total = len(CONFIGS) * len(rates) * args.trials
    columns = (*Progress.get_default_columns()[:1], BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())  # fmt: skip
    started = time.monotonic()
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("ablation cases", total=total)
        doc = ablation(
            args.trials, args.seed, args.workers, rates, progress=lambda: progress.advance(task)
        )
    doc["elapsed_s"] = round(time.monotonic() - started, 1)
    doc["workers"] = args.workers
    write_results(doc, args.out)
    print(json.dumps(public(doc), indent=2) if args.json else results_markdown(doc))
    return 0


def _experiment_compare(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from lab.compare import compare, compare_markdown, public, write_compare
    from lab.experiments import RATES
    from solver.planning import METHODS

    methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else METHODS
    unknown = [m for m in methods if m not in METHODS]
    reach = math.inf if args.ticket_reach_m is None else args.ticket_reach_m
    if args.trials < 1 or args.workers < 1 or unknown or reach < 0:
        why = f"unknown methods {unknown}" if unknown else "--trials and --workers must be >= 1"
        print(f"apg: {why if reach >= 0 else '--ticket-reach-m must be >= 0'}", file=sys.stderr)
        return 2
    rates = tuple(args.rates) if args.rates else RATES
    total = len(methods) * len(rates) * args.trials
    columns = (*Progress.get_default_columns()[:1], BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())  # fmt: skip
    started = time.monotonic()
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("comparison cases", total=total)
        doc = compare(args.trials, args.seed, args.workers, rates, methods,
                      progress=lambda: progress.advance(task), ticket_reach_m=reach)  # fmt: skip
    doc["elapsed_s"] = round(time.monotonic() - started, 1)
    doc["workers"] = args.workers
    write_compare(doc, args.out)
    print(json.dumps(public(doc), indent=2) if args.json else compare_markdown(doc))
    return 0


def _experiment_replay(args: argparse.Namespace) -> int:
    from clients.drivers import DriverParams
    from lab.replay import replay, summary, write_replay

    human = None
    if args.ticket_reach_m is not None:
        if args.ticket_reach_m < 0:
            print("apg: --ticket-reach-m must be >= 0", file=sys.stderr)
            return 2
        human = DriverParams(ticket_reach_m=args.ticket_reach_m)
    rep = replay(
        args.seed,
        args.penetration,
        planner=args.planner,
        shapley=not args.no_shapley,
        bp=not args.no_bp,
        human=human,
    )
    png, _ = write_replay(rep, args.out)
    doc = summary(rep)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        verdict = "success" if doc["success"] else "collision" if doc["collided"] else "not cleared"
        delay = doc["mean_delay_s"]
        print(
            f"case {args.seed} at {100 * args.penetration:g}% ({args.planner}): {verdict}, "
            f"last out of the box at {doc['time_s']:.1f} s, mean delay "
            f"{'n/a' if delay is None else f'{delay:.2f} s'}; wrote {png}"
        )
    return 0


def _experiment_failures(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from lab.failures import (
        failed_cases,
        failures,
        failures_markdown,
        paired_delays,
        write_failures,
    )

    methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
    try:
        found_cases = failed_cases(args.cases, methods)
    except (OSError, KeyError, ValueError) as exc:
        print(f"apg: cannot read {args.cases}: {exc}", file=sys.stderr)
        return 2
    reach = args.ticket_reach_m
    if reach is not None and reach < 0:
        print("apg: --ticket-reach-m must be >= 0", file=sys.stderr)
        return 2
    tasks = [t if reach is None else (*t, reach) for t in found_cases]
    columns = (*Progress.get_default_columns()[:1], BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("failed cases", total=len(tasks))
        found = failures(tasks, max(args.workers, 1), progress=lambda: progress.advance(task))
    paired = paired_delays(args.cases)
    write_failures(found, args.out, paired)
    print(failures_markdown(found, paired), end="")
    return 0


def _bench_solver(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import Progress

    from bench.solver import bench_solver, main_table, plot_doc

    if args.trials < 1:
        print("apg: --trials must be at least 1", file=sys.stderr)
        return 2
    console = Console(stderr=True)
    steps = len(args.vehicles) + (1 if args.closed_loop_cases else 0)
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("solver benchmark", total=steps)
        doc = bench_solver(
            args.vehicles,
            args.trials,
            args.seed,
            closed_loop_cases=args.closed_loop_cases,
            progress=lambda: progress.advance(task),
        )
    if args.plot:
        plot_doc(doc, args.plot)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(main_table(doc))
    return 0


def _bench_planners(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from bench.planners import bench_planners, format_table, plot_doc
    from solver.planning import METHODS

    methods = [m.strip() for m in args.methods.split(",")] if args.methods else list(METHODS)
    unknown = [m for m in methods if m not in METHODS]
    if unknown or args.cases < 1:
        why = f"unknown methods {unknown}" if unknown else "--cases must be at least 1"
        print(f"apg: {why}", file=sys.stderr)
        return 2
    total = len(methods) * len(args.vehicles) * len(args.rates) * args.cases
    columns = (*Progress.get_default_columns()[:1], BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("closed-loop cases", total=total)
        doc = bench_planners(methods, args.vehicles, args.rates, args.cases, args.seed,
                             progress=lambda: progress.advance(task))  # fmt: skip
    if args.plot:
        plot_doc(doc, args.plot)
    if args.json:
        print(json.dumps({**doc, "rows": [{k: v for k, v in r.items() if k != "ms"}
                                          for r in doc["rows"]]}, indent=2))  # fmt: skip
    else:
        print(format_table(doc), end="")
    return 0


def _bench_tick(args: argparse.Namespace) -> int:
    from rich.console import Console

    from bench.tick import bench_tick, format_table

    if args.seconds <= 0:
        print("apg: --seconds must be positive", file=sys.stderr)
        return 2
    console = Console(stderr=True)
    with console.status("apg bench tick") as status:
        doc = bench_tick(
            args.vehicles,
            args.seconds,
            tick_hz=args.tick_hz,
            seed=args.seed,
            ingestion=not args.no_ingestion,
            progress=lambda what: status.update(f"apg bench tick: {what}"),
        )
    print(json.dumps(doc, indent=2) if args.json else format_table(doc))
    return 0


def _rsu(args: argparse.Namespace) -> int:
    import logging

    from service.config import settings_from_args
    from service.errors import Fatal
    from service.rsu import serve

    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
        stream=sys.stderr,
    )
    try:
        return serve(settings_from_args(args))
    except Fatal as exc:
        print(f"apg rsu: {exc}", file=sys.stderr)
        return 1


def _scenario(args: argparse.Namespace) -> tuple[Any, Any]:
    from clients.fleet import load_scenario, make_scenario
    from solver.geometry import default_map, load_map

    imap = load_map(args.map) if getattr(args, "map", None) else default_map()
    if getattr(args, "scenario", None):
        return imap, load_scenario(imap, args.scenario)
    if args.vehicles < 1:
        raise ValueError("--vehicles must be at least 1")
    return imap, make_scenario(
        imap, vehicles=args.vehicles, penetration=args.penetration, seed=args.seed
    )


def _print_summary(doc: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(doc, indent=2))
        return
    delay, pet = doc["mean_delay_s"], doc["min_pet_s"]
    print(
        f"{doc['cleared']}/{doc['vehicles']} vehicles cleared, {doc['collisions']} collisions, "
        f"mean delay {'n/a' if delay is None else f'{delay:.2f} s'}, min PET "
        f"{'n/a' if pet is None else f'{pet:.2f} s'}, {doc['advisories_received']} advisories "
        f"received, {doc['fallbacks']} CAV steps on their own fallback, "
        f"in {doc['duration_s']:.1f} s"
    )


def _fleet(args: argparse.Namespace) -> int:
    import asyncio

    from service.bus import VehicleLink
    from service.demo import drive_fleet

    try:
        imap, scenario = _scenario(args)
    except ValueError as exc:
        print(f"apg fleet: {exc}", file=sys.stderr)
        return 2
    link: VehicleLink
    if args.bus == "zenoh":
        from service.bus.zenoh import ZenohLink

        connect = args.zenoh_connect or ([] if args.zenoh_listen else ["tcp/127.0.0.1:7447"])
        link = ZenohLink(args.rsu_id, listen=args.zenoh_listen or [], connect=connect)
    else:
        from service.bus.redis import RedisLink

        link = RedisLink(args.rsu_id, args.redis_url)
    try:
        _, summary, _ = asyncio.run(
            drive_fleet(
                imap,
                scenario,
                link,
                seed=args.seed,
                duration_s=args.duration,
                leave_ids=args.leave_id,
            )
        )
    except ValueError as exc:
        print(f"apg fleet: {exc}", file=sys.stderr)
        return 2
    _print_summary(summary.to_dict(), args.json)
    return 0 if summary.collisions == 0 and summary.cleared == summary.vehicles else 1


def _obu(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import logging

    from clients.obu import Obu, advisory_line

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    if args.via == "ws":
        obu = Obu(args.vehicle_id, url=args.url)
    elif args.via == "zenoh":
        from service.bus.zenoh import ZenohLink

        connect = args.zenoh_connect or ["tcp/127.0.0.1:7447"]
        obu = Obu(args.vehicle_id, link=ZenohLink(args.rsu_id, connect=connect))
    else:
        from service.bus.redis import RedisLink

        obu = Obu(args.vehicle_id, link=RedisLink(args.rsu_id, args.redis_url))

    def show(adv: Any) -> None:
        print(advisory_line(adv), flush=True)

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(obu.run(show, count=args.count))
    return 0


def _demo(args: argparse.Namespace) -> int:
    from service.demo import run_demo

    imap, scenario = _scenario(args)
    try:
        result = run_demo(
            imap, scenario, seed=args.seed, duration_s=args.duration, out_dir=args.out,
            http_port=args.http_port, zenoh_port=args.zenoh_port,
        )  # fmt: skip
    except RuntimeError as exc:
        print(f"apg demo: {exc}", file=sys.stderr)
        return 1
    doc = result.to_dict()
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        _print_summary(doc, False)
        print(
            f"RSU: {doc['ticks']} ticks, tick p99 {doc['tick_p99_ms']:.1f} ms, "
            f"{doc['overruns']} overruns; plot: {doc['plot']}"
        )
    return 0 if result.ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "rsu":
        return _rsu(args)
    if args.command == "fleet":
        return _fleet(args)
    if args.command == "obu":
        return _obu(args)
    if args.command == "demo":
        return _demo(args)
    if args.command == "bench" and args.bench == "solver":
        return _bench_solver(args)
    if args.command == "bench" and args.bench == "planners":
        return _bench_planners(args)
    if args.command == "bench" and args.bench == "tick":
        return _bench_tick(args)
    if args.command == "experiment" and args.experiment == "ablation":
        return _experiment_ablation(args)
    if args.command == "experiment" and args.experiment == "compare":
        return _experiment_compare(args)
    if args.command == "experiment" and args.experiment == "replay":
        return _experiment_replay(args)
    if args.command == "experiment" and args.experiment == "failures":
        return _experiment_failures(args)
    raise AssertionError("unreachable: argparse enforces the subcommands")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
