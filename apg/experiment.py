"""``apg experiment ablation|compare|replay|failures``: the paper's experiments (lab/)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

from apg.console import progress
from apg.options import float_list, rate
from solver.planning import METHODS

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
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
        "--rates", type=float_list, default=None, help="penetration rates (default the six)"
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
        "--rates", type=float_list, default=None, help="penetration rates (default the six)"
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
    rep.add_argument("--penetration", type=rate, required=True, help="CAV share in [0, 1]")
    rep.add_argument("--out", default="results/replay", help="output directory")
    rep.add_argument(
        "--planner",
        choices=(*METHODS, "none"),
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
    abl.set_defaults(run=_ablation)
    cmp_.set_defaults(run=_compare)
    rep.set_defaults(run=_replay)
    fail.set_defaults(run=_failures)


def _ablation(args: argparse.Namespace) -> int:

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
    started = time.monotonic()
    with progress("ablation cases", total) as advance:
        doc = ablation(args.trials, args.seed, args.workers, rates, progress=advance)
    doc["elapsed_s"] = round(time.monotonic() - started, 1)
    doc["workers"] = args.workers
    write_results(doc, args.out)
    print(json.dumps(public(doc), indent=2) if args.json else results_markdown(doc))
    return 0


def _compare(args: argparse.Namespace) -> int:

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
    started = time.monotonic()
    with progress("comparison cases", total) as advance:
        doc = compare(args.trials, args.seed, args.workers, rates, methods,
                      progress=advance, ticket_reach_m=reach)  # fmt: skip
    doc["elapsed_s"] = round(time.monotonic() - started, 1)
    doc["workers"] = args.workers
    write_compare(doc, args.out)
    print(json.dumps(public(doc), indent=2) if args.json else compare_markdown(doc))
    return 0


def _replay(args: argparse.Namespace) -> int:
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


def _failures(args: argparse.Namespace) -> int:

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
    with progress("failed cases", len(tasks)) as advance:
        found = failures(tasks, max(args.workers, 1), progress=advance)
    paired = paired_delays(args.cases)
    write_failures(found, args.out, paired)
    print(failures_markdown(found, paired), end="")
    return 0
