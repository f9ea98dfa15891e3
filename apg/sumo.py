"""``apg sumo``: SUMO drives the humans, a running ``apg rsu`` the CAVs (clients/sumo).

Writes the SUMO network from the map (``--map``, the built-in one by default), or takes
a network of one's own with its route table (``--net-table``: which SUMO lanes carry
each route of the map, and the offset to the RSU's frame; docs/sumo.md), and runs
``--cases`` of the scenario sampler's cases one after another, each in real time
against the RSU over Zenoh or Redis (``--bus none``: no RSU at all, the CAVs on SUMO's
own driving, as a baseline).  Prints one row per case and the totals from SUMO's own
outputs (tripinfo, the SSM device, its collision check); ``--json`` one document,
``--plot`` the figures.  Exits 1 on a collision or a vehicle that did not arrive.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from apg.console import progress
from apg.options import rate
from service.config import DEFAULT_REDIS_URL, DEFAULT_ZENOH_CONNECT

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sumo",
        help="SUMO's human drivers and the RSU's CAVs: the sampler's cases in SUMO",
        description=__doc__.split("\n\n", 1)[1].replace("``", "") if __doc__ else None,
    )
    p.add_argument("--cases", type=int, default=5, help="cases (seeds --seed, --seed + 1, ...)")
    p.add_argument("--vehicles", type=int, default=8)
    p.add_argument("--penetration", type=rate, default=0.5, help="CAV share in [0, 1]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--flow-vph", type=float, metavar="VPH",
                   help="Poisson arrivals at this rate per approach instead of --vehicles at "
                   "once (the sampler's flows, clients.scenario.sample_flow)")  # fmt: skip
    p.add_argument("--flow-duration", type=float, default=120.0, metavar="S",
                   help="how long the flow arrives [s] (--duration must outlast it)")  # fmt: skip
    p.add_argument("--in-process", metavar="PLANNER",
                   help="no RSU process: plan in this process on SUMO's clock with PLANNER "
                   "(e.g. apg; the RSU's own decision step), as fast as it goes")  # fmt: skip
    p.add_argument("--rsu-id", default="rsu1")
    p.add_argument("--bus", choices=("zenoh", "redis", "none"), default="zenoh")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help=f"repeatable (default {DEFAULT_ZENOH_CONNECT})")  # fmt: skip
    p.add_argument("--redis-url", default=DEFAULT_REDIS_URL, metavar="URL")
    p.add_argument("--map", metavar="PATH", help="intersection map JSON (default built in)")
    p.add_argument("--record", action="store_true",
                   help="keep every vehicle's trace and what each connected vehicle drove on; "
                   "a case with a collision writes case<seed>.collisions.json into --out (the "
                   "pair's last 3 s: arc length, speed, acceleration, the advisory's mode, "
                   "tick, age) and case<seed>.trace.json (every vehicle, the whole "
                   "case)")  # fmt: skip
    p.add_argument("--net-table", metavar="JSON",
                   help="your own SUMO network: its route table (format apg-sumo-routes/1, "
                   "docs/sumo.md) instead of the network written from the map")  # fmt: skip
    p.add_argument("--max-deviation-m", type=float, default=0.5, metavar="M",
                   help="refuse a network whose lanes stray further than this from the map's "
                   "paths (default 0.5 m): the RSU plans on the map")  # fmt: skip
    p.add_argument("--num-clients", type=int, default=1, metavar="N",
                   help="SUMO waits for N TraCI clients (this run is the first; others, e.g. "
                   "CARLA's co-simulation, connect to --port with orders 2..N)")  # fmt: skip
    p.add_argument("--port", type=int, metavar="PORT",
                   help="TraCI's port (needed with --num-clients above 1)")  # fmt: skip
    p.add_argument("--api", choices=("traci", "libsumo"), default="traci",
                   help="SUMO in its own process over TraCI (default), or in this one")  # fmt: skip
    p.add_argument("--compliance", type=rate, default=0.7,
                   help="how often a connected human follows its advisory")  # fmt: skip
    p.add_argument("--junction-type", default="right_before_left",
                   choices=("right_before_left", "allway_stop", "priority", "unregulated"),
                   help="SUMO's rule for its humans at the junction")  # fmt: skip
    p.add_argument("--duration", type=float, default=120.0, help="per case, simulated [s]")
    p.add_argument("--out", default="sumo-output", help="network, routes and SUMO's outputs")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.add_argument("--plot", metavar="PNG", help="also write the figures as a PNG")
    p.set_defaults(run=run)


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def mean(key: str) -> float | None:
        vals = [r[key] for r in rows if r[key] is not None]
        return sum(vals) / len(vals) if vals else None

    def least(key: str) -> float | None:
        vals = [r[key] for r in rows if r[key] is not None]
        return min(vals) if vals else None

    return {
        "cases": len(rows), "vehicles": sum(r["vehicles"] for r in rows),
        "arrived": sum(r["arrived"] for r in rows),
        "collisions": sum(r["collisions"] for r in rows),
        "junction_collisions": sum(r["junction_collisions"] for r in rows),
        "mean_time_loss_s": mean("mean_time_loss_s"),
        "mean_time_loss_cav_s": mean("mean_time_loss_cav_s"),
        "mean_time_loss_human_s": mean("mean_time_loss_human_s"),
        "min_ttc_s": least("min_ttc_s"), "min_pet_s": least("min_pet_s"),
        "max_drac_mps2": max((r["max_drac_mps2"] for r in rows
                              if r["max_drac_mps2"] is not None), default=None),
        "advisories": sum(r["advisories"] for r in rows),
    }  # fmt: skip


def _f(value: float | None, fmt: str = "{:.2f}") -> str:
    return "-" if value is None else fmt.format(value)


def format_table(doc: dict[str, Any]) -> str:
    s = doc["summary"]
    lines = [
        f"apg sumo: {s['cases']} cases, {doc['vehicles_per_case']} vehicles, penetration "
        f"{doc['penetration']:g}, RSU over {doc['bus']}; SUMO's humans ({doc['junction_type']})",
        "",
        "| case | arrived | collisions (junction) | mean time loss s (CAV / human) "
        "| min TTC s | min PET s | max DRAC m/s2 | advisories |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in doc["rows"]:
        lines.append(
            f"| {r['seed']} | {r['arrived']}/{r['vehicles']} | {r['collisions']} "
            f"({r['junction_collisions']}) | {_f(r['mean_time_loss_s'])} "
            f"({_f(r['mean_time_loss_cav_s'])} / {_f(r['mean_time_loss_human_s'])}) "
            f"| {_f(r['min_ttc_s'])} | {_f(r['min_pet_s'])} | {_f(r['max_drac_mps2'])} "
            f"| {r['advisories']} |"
        )
    lines += [
        "",
        f"All: {s['arrived']}/{s['vehicles']} arrived, {s['collisions']} collisions "
        f"({s['junction_collisions']} at the junction), mean time loss "
        f"{_f(s['mean_time_loss_s'])} s (CAVs {_f(s['mean_time_loss_cav_s'])}, humans "
        f"{_f(s['mean_time_loss_human_s'])}), min TTC {_f(s['min_ttc_s'])} s, min PET "
        f"{_f(s['min_pet_s'])} s, max DRAC {_f(s['max_drac_mps2'])} m/s2.",
    ]
    return "\n".join(lines) + "\n"


def plot_doc(doc: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = doc["rows"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    seeds = [str(r["seed"]) for r in rows]
    cav = [r["mean_time_loss_cav_s"] or 0.0 for r in rows]
    hum = [r["mean_time_loss_human_s"] or 0.0 for r in rows]
    x = range(len(rows))
    ax1.bar([k - 0.2 for k in x], cav, width=0.4, label="CAVs")
    ax1.bar([k + 0.2 for k in x], hum, width=0.4, label="humans (SUMO)")
    ax1.set(xticks=list(x), xticklabels=seeds, xlabel="case (seed)",
            ylabel="mean time loss [s]", title="Delay, from SUMO's tripinfo")  # fmt: skip
    ax1.legend()
    pets = [p for r in rows for p in r["pets"]]
    ax2.hist(pets, bins=20, color="tab:green")
    ax2.set(xlabel="PET [s]", ylabel="conflicts",
            title=f"Post-encroachment times, SUMO's SSM device ({len(pets)})")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.cases < 1 or args.vehicles < 1 or (args.flow_vph is not None and args.flow_vph <= 0):
        print("apg sumo: --cases and --vehicles must be at least 1, --flow-vph positive",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.num_clients < 1 or (args.num_clients > 1 and (args.port is None
                                                          or args.api != "traci")):  # fmt: skip
        print("apg sumo: --num-clients above 1 needs --port and --api traci", file=sys.stderr)
        return 2
    from apg.vehicles import make_link
    from clients.scenario import sample_flow, sample_scenario
    from clients.sumo.net import load_route_table, network_deviation, write_network
    from clients.sumo.run import case_trace, collision_records, run_case_traced
    from service.bus.memory import MemoryHub, MemoryLink
    from solver.geometry import default_map, load_map
    from solver.planning import METHODS, make_planner

    imap = load_map(args.map) if args.map else default_map()
    out = Path(args.out)
    if args.net_table:
        try:
            netmap = load_route_table(args.net_table, imap)
            strays = network_deviation(imap, netmap)
        except ValueError as exc:
            print(f"apg sumo: {exc}", file=sys.stderr)
            return 2
        worst = max(strays, key=strays.__getitem__)
        if strays[worst] > args.max_deviation_m:
            print(f"apg sumo: route {worst!r} of map {imap.name!r} lies {strays[worst]:.2f} m "
                  f"from its SUMO lanes (at most {args.max_deviation_m:g} m: "
                  "--max-deviation-m); check the table's lanes and offset_m",
                  file=sys.stderr)  # fmt: skip
            return 2
        out.mkdir(parents=True, exist_ok=True)
    else:
        netmap = write_network(imap, out, junction_type=args.junction_type)
    rows: list[dict[str, Any]] = []

    if args.in_process and args.in_process not in METHODS:
        print(f"apg sumo: --in-process {args.in_process!r}: expected one of "
              f"{', '.join(METHODS)}", file=sys.stderr)  # fmt: skip
        return 2

    async def one(seed: int) -> dict[str, Any]:
        if args.in_process:
            link: Any = None
        elif args.bus == "none":
            link = MemoryLink(MemoryHub(), args.rsu_id)
        else:
            link = make_link(args.bus, args.rsu_id, zenoh_connect=args.zenoh_connect,
                             redis_url=args.redis_url)  # fmt: skip
        if link is not None:
            await link.start()
        try:
            if args.flow_vph:
                sc = sample_flow(imap, seed, args.flow_vph, args.flow_duration,
                                 penetration=args.penetration)  # fmt: skip
            else:
                sc = sample_scenario(imap, seed, args.vehicles, penetration=args.penetration)
            planner = make_planner(args.in_process, imap) if args.in_process else None
            run = await run_case_traced(imap, netmap, sc, link, out, api=args.api,
                                        compliance=args.compliance, duration_s=args.duration,
                                        realtime=args.bus != "none",  # a real RSU: real time
                                        rsu_id=None if args.bus == "none" else args.rsu_id,
                                        planner=planner, num_clients=args.num_clients,
                                        port=args.port, record=args.record)  # fmt: skip
        finally:
            if link is not None:
                await link.close()
        if args.record and run.bridge.collisions:
            (out / f"case{seed}.collisions.json").write_text(
                json.dumps(collision_records(imap, run.bridge), indent=1)
            )
            (out / f"case{seed}.trace.json").write_text(json.dumps(case_trace(imap, run.bridge)))
        return run.result.to_dict()

    with progress("SUMO cases", args.cases) as advance:
        for k in range(args.cases):
            rows.append(asyncio.run(one(args.seed + k)))
            advance()
    per_case = f"{args.flow_vph:g} veh/h per approach" if args.flow_vph else args.vehicles
    bus = f"in-process {args.in_process}" if args.in_process else args.bus
    doc = {"bus": bus, "penetration": args.penetration, "vehicles_per_case": per_case,
           "junction_type": "the network's own" if args.net_table else args.junction_type,
           "api": args.api, "compliance": args.compliance,
           "net": str(netmap.net_file), "rows": rows, "summary": _summary(rows)}  # fmt: skip
    if args.plot:
        plot_doc(doc, args.plot)
    (out / "summary.json").write_text(json.dumps(doc, indent=1))
    print(json.dumps(doc, indent=2) if args.json else format_table(doc), end="")
    s = doc["summary"]
    return 0 if s["collisions"] == 0 and s["arrived"] == s["vehicles"] else 1
