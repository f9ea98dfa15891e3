"""``apg field``: the paper's field tests (section 5.4) as scenario files run in the
closed-loop simulator (:mod:`lab.field`): figures of one run per planner, and the runs
over seeds and, with a connected human, over its compliance."""

from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import sys
import time
from typing import Any

from apg.console import progress
from apg.options import humans

__all__ = ["add_parser"]

PLANNER_HELP = (
    "comma-separated planners: apg, a baseline of the comparison (fcfs, pidm, idfst, cgame, "
    "mcts, tsc, mapf), or none (no RSU: CAVs stop before their conflict zones); default apg"
)


def _compliances(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not values or min(values) < 0 or max(values) > 1:
        raise argparse.ArgumentTypeError("a compliance lies in [0, 1]")
    return values


def add_parser(sub: Any) -> None:
    fld = sub.add_parser(
        "field",
        help="the paper's field tests: a scenario file run per planner, figures, compliance sweep",
        description=(
            "Runs --scenario (e.g. scenarios/field_deadlock.json, scenarios/field_mixed.json "
            "in the repository) in the closed-loop simulator with each --planner: one run "
            "of the file as written, drawn as <planner>.png (paths, speed and distance to "
            "the stop line per vehicle, order into the junction box), then --seeds runs "
            "per planner of the drivers' noise and, when the scenario has a connected human "
            "(chdv), at each --compliance (each connected human decides once per run "
            "whether it follows every advisory). Writes field.json, results.md and, with a "
            "sweep, compliance.png to --out."
        ),
    )
    fld.add_argument("--scenario", required=True, metavar="FILE", help="a scenario file")
    fld.add_argument("--planner", default="apg", help=PLANNER_HELP)
    fld.add_argument("--seeds", type=int, default=20, help="runs per point (default 20)")
    fld.add_argument(
        "--compliance",
        type=_compliances,
        default=None,
        help="compliances swept for a scenario with a chdv (default 0,0.25,0.5,0.75,1)",
    )
    fld.add_argument("--humans", type=humans, default="lawful",
                     help="the population whose rules the humans drive by (lawful, the "
                          "default; paper, violators, ... or a .json file); the file's "
                          "driver types are kept")  # fmt: skip
    fld.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    fld.add_argument("--out", required=True, help="output directory")
    fld.add_argument("--json", action="store_true", help="print field.json on stdout")
    fld.set_defaults(run=run)


def _refuse(why: str) -> int:
    print(f"apg field: {why}", file=sys.stderr)
    return 2


def _command(args: argparse.Namespace, planners: list[str], compliances: list[float]) -> str:
    """The command that writes this run, spelled out (for results.md)."""
    words = ["apg", "field", "--scenario", args.scenario, "--planner", ",".join(planners),
             "--seeds", str(args.seeds)]  # fmt: skip
    if args.compliance is not None:
        words += ["--compliance", ",".join(f"{p:g}" for p in compliances)]
    if args.humans != "lawful":
        words += ["--humans", args.humans]
    return shlex.join([*words, "--out", args.out])


def run(args: argparse.Namespace) -> int:
    from clients.scenario import load_scenario
    from lab.field import COMPLIANCES, field, has_connected, write_field
    from lab.numerics import in_effect
    from lab.report import source
    from solver.geometry import default_map

    planners = [p.strip() for p in args.planner.split(",") if p.strip()]
    compliances = list(args.compliance) if args.compliance is not None else list(COMPLIANCES)
    if args.seeds < 1 or args.workers < 1:
        return _refuse("--seeds and --workers must be at least 1")
    try:
        scenario = load_scenario(default_map(), args.scenario)
    except ValueError as exc:
        return _refuse(str(exc))
    try:
        description = json.loads(pathlib.Path(args.scenario).read_text()).get("description", [])
    except (OSError, ValueError, AttributeError):
        description = []
    description = [description] if isinstance(description, str) else list(description)
    points = len(compliances) if has_connected(scenario) else 1
    started = time.monotonic()
    try:
        with progress("field runs", len(planners) * (1 + points * args.seeds)) as advance:
            doc, runs = field(
                scenario, planners, seeds=args.seeds, compliances=compliances,
                workers=args.workers, progress=advance, humans=args.humans,
                name=pathlib.Path(args.scenario).name, scenario_file=args.scenario,
                description=description, command=_command(args, planners, compliances),
            )  # fmt: skip
    except ValueError as exc:
        return _refuse(str(exc))
    doc["elapsed_s"] = round(time.monotonic() - started, 1)
    doc["numerics"] = in_effect()
    doc["source"] = source()
    written = write_field(doc, runs, args.out)
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    for planner, t in doc["runs"].items():
        order = ", ".join(t["order"]) or "nobody"
        verdict = "success" if t["success"] else "collision" if t["collided"] else "not cleared"
        print(f"{planner}: {verdict}; into the box: {order}")
    for c in doc["cells"]:
        at = "" if c["compliance"] is None else f" at compliance {c['compliance']:g}"
        delay = "n/a" if c["mean_delay_s"] is None else f"{c['mean_delay_s']:.2f} s"
        print(f"{c['planner']}{at}: {100 * c['success']:.0f}% success, "
              f"{100 * c['collision']:.0f}% collision, mean delay {delay} "
              f"({c['runs']} runs)")  # fmt: skip
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0
