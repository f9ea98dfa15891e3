"""The ``apg`` command.

Subcommands so far: ``apg bench solver`` (the solver benchmark).  The daemon, the fleet
and the demo arrive with their issues; until then ``make demo`` runs the benchmark on a
small case.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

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
    return parser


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


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "bench" and args.bench == "solver":
        return _bench_solver(args)
    raise AssertionError("unreachable: argparse enforces the subcommands")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
