"""``apg experiment ablation|compare|stress|calibrate|replay|failures|verify|changes``: the
paper's experiments (lab/), every case run by the one trial runner
(:func:`lab.trial.run_trial`)."""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from collections.abc import Callable
from typing import Any

from apg.console import progress
from apg.options import float_list, humans, rate
from clients.sensing import SENSING
from solver.planning import METHODS

__all__ = ["add_parser"]

REACH_HELP = (
    "humans count a standing vehicle as first at the all-way stop only this close before "
    "its stop line (default: anywhere, "
)


def add_parser(sub: Any) -> None:
    exp = sub.add_parser("experiment", help="the paper's experiments")
    exp_sub = exp.add_subparsers(dest="experiment", required=True)
    for add in (_add_ablation, _add_compare, _add_stress, _add_calibrate, _add_diagnose,
                _add_replay, _add_failures, _add_verify, _add_changes):  # fmt: skip
        add(exp_sub)


def _sweep_arguments(
    p: argparse.ArgumentParser,
    out: str,
    *,
    trials: int = 100,
    per: str = "cell",
    rates: list[float] | None = None,
    by_rate: bool = True,
    conditions: bool = True,
) -> None:
    """What every sweep of cases shares: --trials (``trials`` per ``per``), --seed, the
    executor, --out, --json; with ``by_rate`` --rates (default ``rates``, None: the
    six), and the conditions (not where a stress cell or a calibration row names its
    own)."""
    p.add_argument("--trials", type=int, default=trials, help=f"cases per {per}")
    p.add_argument("--seed", type=int, default=0)
    _executor_arguments(p)
    p.add_argument("--out", default=out, help="output directory")
    if by_rate:
        shown = "the six" if rates is None else ",".join(f"{r:g}" for r in rates)
        p.add_argument("--rates", type=float_list, default=rates,
                       help=f"penetration rates (default {shown})")  # fmt: skip
    if conditions:
        _conditions_arguments(p)
    p.add_argument("--json", action="store_true", help="print the JSON document on stdout")
    p.add_argument("--journal", metavar="FILE",
                   help="record each finished case in FILE and, given it again, run only "
                   "the cases it lacks: a stopped run resumes (the same code only; "
                   "lab/journal.py)")  # fmt: skip


def _conditions_arguments(p: argparse.ArgumentParser) -> None:
    """The world a run drives in: --humans, --sensing, --cavs, --demand, --follow, --sim
    (lab.trial.Conditions)."""
    p.add_argument("--humans", type=humans, default="lawful", help=HUMANS_HELP)
    p.add_argument("--sensing", choices=tuple(SENSING), default="perfect", help=SENSING_HELP)
    p.add_argument("--cavs", choices=("guarded", "rsu-only"), default="guarded",
                   help="guarded (default): each CAV caps its advice by its own cruise "
                        "control; rsu-only: the RSU's advice alone")  # fmt: skip
    p.add_argument("--demand", type=_demand, default="8", help=DEMAND_HELP)
    p.add_argument("--follow", choices=("fixed", "rss"), default="fixed",
                   help="the APG's follow distance: fixed (default; car length + 2 m) "
                        "or rss, against the leader braking hard (docs/solver.md)")  # fmt: skip
    p.add_argument("--sim", choices=("builtin", "sumo"), default="builtin",
                   help="the world: the project's simulator (default), or SUMO's human "
                        "drivers with the RSU's CAVs (docs/sumo.md; the sumo extra)")  # fmt: skip


def _conditions(args: argparse.Namespace) -> Any:
    from lab.trial import Conditions

    return Conditions(args.humans, args.sensing, args.cavs, args.demand, args.follow,
                      getattr(args, "sim", "builtin"))  # fmt: skip


DEMAND_HELP = (
    "traffic per case: vehicles there at once (8, the paper's, 12, 16, 24) or a Poisson flow "
    "per approach, e.g. 600vph (over 120 s) or 600vph/180s"
)


def _demand(text: str) -> str:
    from clients.scenario import demand

    try:
        return demand(text).name
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


SENSING_HELP = (
    "what the RSU sees and how its advice travels: perfect (default, every committed "
    "table: the ground truth at once) or field (noise, latency, loss, estimated human "
    "accelerations and the 90 ms deadline; docs/simulator.md, 'Sensing')"
)
HUMANS_HELP = (
    "the human population: lawful (default, every committed table), paper, violators, "
    "heterogeneous, aggressive-50, aggressive-100, switching, or a .json file "
    "(docs/simulator.md, 'Human populations')"
)


SCHEDULER_HELP = (
    "run the cases on dask.distributed: 'local' (a LocalCluster of --workers processes) "
    "or a cluster's scheduler address, tcp://HOST:PORT (default: a process pool)"
)


def _executor_arguments(p: argparse.ArgumentParser) -> None:
    """Where the cases run: --workers processes, or dask.distributed by --scheduler."""
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--scheduler", default=None, help=SCHEDULER_HELP)


def _add_ablation(exp_sub: Any) -> None:
    abl = exp_sub.add_parser(
        "ablation",
        help="Table 1: the APG with and without its Shapley and preference updates",
        description=(
            "Every configuration on the same seeded mixed-traffic cases at each penetration "
            "rate; writes results.md, results.csv, results.json and PNG plots to --out."
        ),
    )
    _sweep_arguments(abl, "results/ablation")
    abl.set_defaults(run=_ablation)


def _add_stress(exp_sub: Any) -> None:
    from lab.stress import CELLS, DEFAULT_CELLS, STRESS_RATES

    st = exp_sub.add_parser(
        "stress",
        help="the ablation in worlds that can make it fail (humans, sensing, density)",
        description=(
            "The four configurations of Table 1 on the same cases in each named cell of "
            f"conditions ({', '.join(CELLS)}); writes one ablation report per cell and the "
            "study's results.md and failures.png to --out."
        ),
    )
    _sweep_arguments(st, "results/stress", rates=list(STRESS_RATES), conditions=False)
    st.add_argument("--cells", default=",".join(DEFAULT_CELLS),
                    help=f"comma-separated cells (default {','.join(DEFAULT_CELLS)})")  # fmt: skip
    st.set_defaults(run=_stress)


def _add_compare(exp_sub: Any) -> None:
    cmp_ = exp_sub.add_parser(
        "compare",
        help="the paper's comparison: the APG against the baselines (Table 2 and figures)",
        description=(
            "Every method on the same seeded mixed-traffic cases at each penetration rate; "
            "writes results.md (collision rates laid out as the paper's Table 2), "
            "results.csv, results.json, cases.csv and PNG plots to --out."
        ),
    )
    _sweep_arguments(cmp_, "results/compare")
    cmp_.add_argument("--methods", default=None, help="comma-separated (default all eight)")
    cmp_.add_argument("--ticket-reach-m", type=float, default=None,
                      help=REACH_HELP + "the committed tables' model)")  # fmt: skip
    cmp_.set_defaults(run=_compare)


def _add_calibrate(exp_sub: Any) -> None:
    cal = exp_sub.add_parser(
        "calibrate",
        help="the human populations on their own: all-human traffic, no RSU",
        description=(
            "Every population on the same seeded all-human cases with no RSU: collision, "
            "stall, PET < 1 s and delay with 95 % intervals, and what each is set "
            "against; writes results.md, results.csv, results.json, cases.csv and "
            "calibration.png to --out.  Run before any planner runs on a population."
        ),
    )
    cal.add_argument(
        "--humans", default="all", help="comma-separated populations or .json files (default all)"
    )
    _sweep_arguments(cal, "results/calibration", per="population", by_rate=False,
                     conditions=False)  # fmt: skip
    cal.set_defaults(run=_calibrate)


def _add_diagnose(exp_sub: Any) -> None:
    diag = exp_sub.add_parser(
        "diagnose",
        help="the preference update and the Shapley weights looked at directly",
        description=(
            "The full APG with BP on and off on the same cases: each human's estimated "
            "preferences over time against its true type, how well they separate the "
            "types (AUC), the prediction error of each human's position 1 s and 2 s ahead "
            "(paired, with intervals and the Wilcoxon test) and phi over time; writes "
            "results.md, results.json, estimates.png, prediction.png and phi.png to --out."
        ),
    )
    _sweep_arguments(diag, "results/diagnostics", trials=50, per="rate",
                     rates=[0.375, 0.625])  # fmt: skip
    diag.set_defaults(run=_diagnose)


def _add_replay(exp_sub: Any) -> None:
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
    rep.add_argument("--ticket-reach-m", type=float, default=None,
                     help=REACH_HELP + "as the experiments ran)")  # fmt: skip
    _conditions_arguments(rep)
    rep.add_argument("--json", action="store_true", help="print replay.json on stdout")
    rep.add_argument("--recording", metavar="FILE",
                     help="also write the run as a recording the RSU's page replays "
                     "(apg-recording/1, as apg rsu --record writes)")  # fmt: skip
    rep.set_defaults(run=_replay)


def _add_failures(exp_sub: Any) -> None:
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
    _executor_arguments(fail)
    fail.add_argument(
        "--ticket-reach-m",
        type=float,
        default=None,
        help="the --ticket-reach-m the comparison ran with (default: anywhere)",
    )
    fail.add_argument("--out", default="results/compare", help="output directory")
    fail.set_defaults(run=_failures)


def _add_verify(exp_sub: Any) -> None:
    ver = exp_sub.add_parser(
        "verify",
        help="committed results still replay: re-run rows of a cases.csv, compare exactly",
        description=(
            "Re-runs --rows rows of an ablation's or a comparison's cases.csv (chosen at "
            "random with --seed) through the trial runner and says which reproduce, every "
            "column equal as written; exit status 1 if any differs."
        ),
    )
    ver.add_argument("--cases", required=True, help="an ablation's or a comparison's cases.csv")
    ver.add_argument("--rows", type=int, default=5, help="rows to re-run (default 5)")
    ver.add_argument("--seed", type=int, default=0, help="the seed of the choice of rows")
    _executor_arguments(ver)
    ver.add_argument(
        "--ticket-reach-m",
        type=float,
        default=None,
        help="the human model's all-way-stop reach the run used (default: the "
        "ticket_reach_m of the results.json beside --cases, else anywhere)",
    )
    ver.add_argument("--json", action="store_true", help="print the JSON document on stdout")
    ver.set_defaults(run=_verify)


def _add_changes(exp_sub: Any) -> None:
    chg = exp_sub.add_parser(
        "changes",
        help="what changed between two runs of one experiment, or against one row, by case",
        description=(
            "Pairs the cases of two cases.csv of one experiment (an old run and a new), or "
            "with --against ROW every row of one cases.csv with that row, and says per "
            "method or configuration how many came out identical, which outcomes "
            "(success, stall, collision) moved, the success rates with Wilson 95 % "
            "intervals and the exact McNemar test, and the paired change of mean delay "
            "with its 95 % interval and the Wilcoxon signed-rank test."
        ),
    )
    chg.add_argument("old", help="the earlier run's cases.csv (with --against: the run's)")
    chg.add_argument("new", nargs="?", default=None, help="the later run's cases.csv")
    chg.add_argument("--against", default=None, metavar="ROW",
                     help="one run: each row against ROW (apg; True,True for the ablation's "
                          "full configuration)")  # fmt: skip
    chg.add_argument("--json", action="store_true", help="print the JSON document on stdout")
    chg.set_defaults(run=_changes)


def _changes(args: argparse.Namespace) -> int:
    from lab.changes import against, changes, changes_markdown

    if (args.new is None) == (args.against is None):
        return _refuse("give two cases.csv, or one and --against ROW")
    try:
        doc = changes(args.old, args.new) if args.new else against(args.old, args.against)
    except (OSError, KeyError, ValueError) as exc:
        return _refuse(str(exc))
    print(json.dumps(doc, indent=2) if args.json else changes_markdown(doc).rstrip("\n"))
    return 0


def _cluster_errors(run: Callable[[argparse.Namespace], int]) -> Callable[..., int]:
    """A command that may run on a cluster: a cluster that cannot be reached, or whose
    workers run other numerics, is a refusal with its reason, not a traceback.  With
    ``--journal``, its cases go through the journal (:mod:`lab.journal`); a journal of
    other code is a refusal too."""

    @functools.wraps(run)
    def wrapped(args: argparse.Namespace) -> int:
        from lab.journal import JournalMismatch, using
        from lab.sweep import NumericsMismatch

        try:
            with using(getattr(args, "journal", None)):
                return run(args)
        except JournalMismatch as exc:
            return _refuse(f"--journal: {exc}")
        except (NumericsMismatch, TimeoutError) as exc:
            return _refuse(f"--scheduler {args.scheduler}: {exc}")
        except OSError as exc:
            if args.scheduler is None:
                raise
            return _refuse(f"--scheduler {args.scheduler}: {exc}")

    return wrapped


def _refuse(why: str) -> int:
    print(f"apg: {why}", file=sys.stderr)
    return 2


def _timed(doc: dict[str, Any], started: float, workers: int) -> dict[str, Any]:
    from lab.journal import active
    from lab.numerics import in_effect
    from lab.report import source

    doc["elapsed_s"] = round(time.monotonic() - started, 1)
    journal = active()
    if journal is not None:  # the run's time includes the earlier runs' that it reused
        doc["journal"] = journal.summary()
        doc["elapsed_s"] = round(doc["elapsed_s"] + journal.earlier_s, 1)
    doc["workers"] = workers
    doc["numerics"] = in_effect()
    doc["source"] = source()
    return doc


@_cluster_errors
def _ablation(args: argparse.Namespace) -> int:
    from lab.ablation import ABLATION, CONFIGS, ablation
    from lab.report import public, write_report
    from lab.trial import RATES

    if args.trials < 1 or args.workers < 1:
        return _refuse("--trials and --workers must be at least 1")
    rates = tuple(args.rates) if args.rates else RATES
    started = time.monotonic()
    with progress("ablation cases", len(CONFIGS) * len(rates) * args.trials) as advance:
        doc = ablation(args.trials, args.seed, args.workers, rates, progress=advance,
                       scheduler=args.scheduler, conditions=_conditions(args))  # fmt: skip
    _timed(doc, started, args.workers)
    write_report(ABLATION, doc, args.out)
    print(json.dumps(public(doc), indent=2) if args.json else ABLATION.markdown(doc))
    return 0


@_cluster_errors
def _stress(args: argparse.Namespace) -> int:
    from lab.ablation import CONFIGS
    from lab.report import public
    from lab.stress import CELLS, STRESS_RATES, stress, stress_markdown, write_stress

    cells = [c.strip() for c in args.cells.split(",") if c.strip()]
    unknown = [c for c in cells if c not in CELLS]
    if unknown or not cells:
        return _refuse(f"--cells: unknown {', '.join(unknown) or '(none given)'}; "
                       f"known: {', '.join(CELLS)}")  # fmt: skip
    if args.trials < 1 or args.workers < 1:
        return _refuse("--trials and --workers must be at least 1")
    rates = tuple(args.rates) if args.rates else STRESS_RATES
    started = time.monotonic()
    total = len(cells) * len(CONFIGS) * len(rates) * args.trials
    with progress("stress cases", total) as advance:
        doc = stress(cells, args.trials, args.seed, args.workers, rates, progress=advance,
                     scheduler=args.scheduler)  # fmt: skip
    _timed(doc, started, args.workers)
    write_stress(doc, args.out)
    if args.json:
        summary = {k: v for k, v in doc.items() if k != "cells"}
        summary["cells"] = {name: public(d) for name, d in doc["cells"].items()}
        print(json.dumps(summary, indent=2))
    else:
        print(stress_markdown(doc))
    return 0


@_cluster_errors
def _compare(args: argparse.Namespace) -> int:
    from lab.compare import COMPARISON, compare
    from lab.report import public, write_report
    from lab.trial import RATES

    methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else METHODS
    unknown = [m for m in methods if m not in METHODS]
    reach = math.inf if args.ticket_reach_m is None else args.ticket_reach_m
    if unknown:
        return _refuse(f"unknown methods {unknown}")
    if args.trials < 1 or args.workers < 1:
        return _refuse("--trials and --workers must be >= 1")
    if reach < 0:
        return _refuse("--ticket-reach-m must be >= 0")
    rates = tuple(args.rates) if args.rates else RATES
    started = time.monotonic()
    with progress("comparison cases", len(methods) * len(rates) * args.trials) as advance:
        doc = compare(args.trials, args.seed, args.workers, rates, methods,
                      progress=advance, ticket_reach_m=reach,
                      scheduler=args.scheduler, conditions=_conditions(args))  # fmt: skip
    _timed(doc, started, args.workers)
    write_report(COMPARISON, doc, args.out)
    print(json.dumps(public(doc), indent=2) if args.json else COMPARISON.markdown(doc))
    return 0


@_cluster_errors
def _calibrate(args: argparse.Namespace) -> int:
    from lab.calibrate import ALL, CALIBRATION, calibrate
    from lab.report import public, write_report

    names = ALL if args.humans == "all" else tuple(n.strip() for n in args.humans.split(","))
    if args.trials < 1 or args.workers < 1:
        return _refuse("--trials and --workers must be at least 1")
    try:
        for name in names:
            humans(name)
    except argparse.ArgumentTypeError as exc:
        return _refuse(str(exc))
    started = time.monotonic()
    with progress("all-human cases", len(names) * args.trials) as advance:
        doc = calibrate(names, args.trials, args.seed, args.workers, progress=advance,
                        scheduler=args.scheduler)  # fmt: skip
    _timed(doc, started, args.workers)
    write_report(CALIBRATION, doc, args.out)
    print(json.dumps(public(doc), indent=2) if args.json else CALIBRATION.markdown(doc))
    return 0


@_cluster_errors
def _diagnose(args: argparse.Namespace) -> int:
    from lab.diagnostics import diagnose, diagnostics_markdown, write_diagnostics

    if args.trials < 1 or args.workers < 1:
        return _refuse("--trials and --workers must be at least 1")
    if getattr(args, "sim", "builtin") != "builtin":
        return _refuse("diagnose traces the project's simulator only, not --sim sumo")
    started = time.monotonic()
    with progress("diagnosed runs", 2 * len(args.rates) * args.trials) as advance:
        doc = diagnose(args.trials, args.seed, tuple(args.rates), args.workers, advance,
                       args.scheduler, _conditions(args))  # fmt: skip
    _timed(doc, started, args.workers)
    write_diagnostics(doc, args.out)
    public = {k: v for k, v in doc.items() if k != "cases"}
    print(json.dumps(public, indent=2) if args.json else diagnostics_markdown(doc), end="")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from clients.drivers import DriverParams
    from lab.replay import summary, write_recording, write_replay
    from lab.trial import Trial, replay

    reach = math.inf if args.ticket_reach_m is None else args.ticket_reach_m
    if reach < 0:
        return _refuse("--ticket-reach-m must be >= 0")
    if getattr(args, "sim", "builtin") != "builtin":
        return _refuse("replay draws the project's simulator; a SUMO case: apg sumo --in-process")
    options = (("use_shapley", not args.no_shapley), ("use_bp", not args.no_bp))
    rep = replay(_conditions(args).apply(Trial(args.planner, args.penetration, args.seed,
                 options if args.planner == "apg" else (),
                 DriverParams(ticket_reach_m=reach))))  # fmt: skip
    png, _ = write_replay(rep, args.out)
    if args.recording:
        write_recording(rep, args.recording)
    doc = summary(rep)
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    verdict = "success" if doc["success"] else "collision" if doc["collided"] else "not cleared"
    delay = "n/a" if doc["mean_delay_s"] is None else f"{doc['mean_delay_s']:.2f} s"
    print(
        f"case {args.seed} at {100 * args.penetration:g}% ({args.planner}): {verdict}, "
        f"last out of the box at {doc['time_s']:.1f} s, mean delay {delay}; wrote {png}"
    )
    return 0


@_cluster_errors
def _failures(args: argparse.Namespace) -> int:
    from clients.drivers import DriverParams
    from lab.failures import (
        failed_cases,
        failures,
        failures_markdown,
        paired_delays,
        write_failures,
    )

    methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
    reach = math.inf if args.ticket_reach_m is None else args.ticket_reach_m
    if reach < 0:
        return _refuse("--ticket-reach-m must be >= 0")
    try:
        trials = failed_cases(args.cases, methods, DriverParams(ticket_reach_m=reach))
    except (OSError, KeyError, ValueError) as exc:
        return _refuse(f"cannot read {args.cases}: {exc}")
    with progress("failed cases", len(trials)) as advance:
        found = failures(trials, max(args.workers, 1), progress=advance,
                         scheduler=args.scheduler)  # fmt: skip
    paired = paired_delays(args.cases)
    write_failures(found, args.out, paired)
    print(failures_markdown(found, paired), end="")
    return 0


@_cluster_errors
def _verify(args: argparse.Namespace) -> int:
    from lab.verify import verify, verify_lines

    if args.rows < 1 or args.workers < 1:
        return _refuse("--rows and --workers must be at least 1")
    if args.ticket_reach_m is not None and args.ticket_reach_m < 0:
        return _refuse("--ticket-reach-m must be >= 0")
    try:
        with progress("verified rows", args.rows) as advance:
            doc = verify(args.cases, args.rows, args.seed, args.workers, advance,
                         args.ticket_reach_m, scheduler=args.scheduler)  # fmt: skip
    except (OSError, KeyError, ValueError) as exc:
        return _refuse(f"cannot verify {args.cases}: {exc}")
    print(json.dumps(doc, indent=2) if args.json else "\n".join(verify_lines(doc)))
    return 0 if doc["reproduced"] == doc["rows"] else 1
