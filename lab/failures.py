"""How the comparison's failed cases failed (``apg experiment failures``).

A case fails by a collision or by not clearing the box within the time limit (a stall).
:func:`explain` replays one failed case of ``cases.csv`` exactly as the comparison ran
it (:func:`lab.trial.replay`) and reads off its shape: for a collision, the kinds
of the two vehicles; for a stall, who was still in when the run ended — CAVs, humans
(HDVs and connected HDVs, who drive themselves), where each stood (before its stop
line, between the line and the box, in the box) and whether it stood still.  The
patterns a stall falls into:

* ``cavs only``: every vehicle left is a CAV — the planner held its own vehicles (a
  cycle of mutual waiting, or a CAV kept waiting for nothing);
* ``humans only``: the CAVs all cleared, humans are left — a human waits for a human,
  or gave way to a CAV that is gone and has not yet gone itself;
* ``cavs and humans``: both — most often a CAV held for a human who is itself waiting
  for that CAV.

A cell's mean delay is over the cases its method cleared, so a method that fails the
hard cases looks faster than it is; :func:`paired_delays` compares each method with the
APG on the cases both cleared instead (no replay needed).
"""

from __future__ import annotations

import csv
import pathlib
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields

from clients.drivers import DriverParams
from lab.compare import COMPARISON, NAMES
from lab.replay import summary
from lab.report import read_cases
from lab.trial import Trial, map_cases, replay
from lab.verify import trials_of

__all__ = [
    "Failure",
    "explain",
    "failed_cases",
    "failures",
    "failures_markdown",
    "paired_delays",
    "read_failures",
    "write_failures",
]

PATTERNS = ("cavs only", "humans only", "cavs and humans")


@dataclass(frozen=True)
class Failure:
    method: str
    penetration: float
    case_seed: int
    mode: str  # "collision", "stall", or "success on replay" (a deadline's timing)
    pattern: str  # a stall's (PATTERNS); a collision's pair, e.g. "cav x hdv (aggressive)"
    stuck_cavs: int  # vehicles still in when the run ended, by kind
    stuck_humans: int
    in_box: int  # of those, inside the junction box
    standing: int  # of those, standing still at the end
    detail: str  # who was left, where and how, or who collided when


def _who(v: dict[str, object]) -> str:
    kind = str(v["kind"])
    return kind if kind == "cav" else f"{kind} ({v['driver_type']})"


def explain(trial: Trial) -> Failure:
    """Replay a failed case of the comparison and say how it failed."""
    method, rate, seed = trial.method, trial.penetration, trial.case_seed
    doc = summary(replay(trial))
    by_id = {v["vehicle_id"]: v for v in doc["vehicles"]}
    stuck = [v for v in doc["vehicles"] if "end" in v]
    n_cav = sum(v["kind"] == "cav" for v in stuck)
    in_box = sum(v["end"]["where"] == "in the box" for v in stuck)
    standing = sum(v["end"]["standing_since_s"] is not None for v in stuck)
    left = "; ".join(
        f"{v['vehicle_id']} {_who(v)} {v['route']} {v['end']['where']}"
        + (f", standing since {v['end']['standing_since_s']:.1f} s"
           if v["end"]["standing_since_s"] is not None else f" at {v['end']['v_mps']} m/s")
        for v in stuck
    )  # fmt: skip
    if doc["collided"]:
        first = min(doc["collisions"], key=lambda c: c["t_s"])
        pair = sorted((_who(by_id[first["a"]]), _who(by_id[first["b"]])))
        hit = "; ".join(
            f"{c['a']} {_who(by_id[c['a']])} {by_id[c['a']]['route']} x {c['b']} "
            f"{_who(by_id[c['b']])} {by_id[c['b']]['route']} at {c['t_s']:.1f} s"
            for c in doc["collisions"]
        )
        return Failure(method, rate, seed, "collision", " x ".join(pair), n_cav,
                       len(stuck) - n_cav, in_box, standing, hit)  # fmt: skip
    if doc["success"]:  # a run with a deadline (field sensing) depends on the wall clock
        why = "cleared when replayed: the run's outcome depended on its timing"
        return Failure(method, rate, seed, "success on replay", "", 0, 0, 0, 0, why)
    pattern = PATTERNS[0] if n_cav == len(stuck) else PATTERNS[1] if n_cav == 0 else PATTERNS[2]
    return Failure(method, rate, seed, "stall", pattern, n_cav, len(stuck) - n_cav, in_box,
                   standing, left)  # fmt: skip


def failed_cases(
    cases_csv: str | pathlib.Path,
    methods: Sequence[str] | None = None,
    human: DriverParams | None = None,
) -> list[Trial]:
    """The failed trials of a comparison's ``cases.csv``, with the human model ``human``
    the comparison ran (default ``DriverParams()``) and its population (recorded beside
    the file, :func:`lab.verify.trials_of`)."""
    _, rows = read_cases(cases_csv)
    wanted = [r for r in rows if methods is None or r["method"] in methods]
    failed = [r for r in wanted if r["success"] == "False"]
    return trials_of(COMPARISON, failed, cases_csv, human or DriverParams())


def failures(
    trials: Sequence[Trial],
    workers: int = 1,
    progress: Callable[[], None] | None = None,
    scheduler: str | None = None,
) -> list[Failure]:
    """:func:`explain` every trial, in worker processes when ``workers > 1`` (on
    dask.distributed with a ``scheduler``)."""
    return map_cases(explain, trials, workers, progress, scheduler=scheduler)


def paired_delays(
    cases_csv: str | pathlib.Path, against: str = "apg"
) -> list[dict[str, float | str | int]]:
    """Per method and rate: the mean delay [s] of the method and of ``against`` on the
    cases both cleared, and how many those are."""
    _, rows = read_cases(cases_csv)
    delay = {(r["method"], r["penetration"], r["case_seed"]): float(r["mean_delay_s"])
             for r in rows if r["cleared"] == "True"}  # fmt: skip
    out: list[dict[str, float | str | int]] = []
    for m in dict.fromkeys(r["method"] for r in rows):
        if m == against:
            continue
        for rate in dict.fromkeys(r["penetration"] for r in rows):
            both = [
                k for k in delay if k[0] == m and k[1] == rate and (against, k[1], k[2]) in delay
            ]
            if both:
                mine = sum(delay[k] for k in both) / len(both)
                theirs = sum(delay[(against, k[1], k[2])] for k in both) / len(both)
                out.append({"method": m, "penetration": float(rate), "cases": len(both),
                            "delay_s": mine, "against_delay_s": theirs})  # fmt: skip
    return out


def read_failures(path: str | pathlib.Path) -> list[Failure]:
    """A ``failures.csv`` back as records."""
    with pathlib.Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [
        Failure(
            r["method"],
            float(r["penetration"]),
            int(r["case_seed"]),
            r["mode"],
            r["pattern"],
            int(r["stuck_cavs"]),
            int(r["stuck_humans"]),
            int(r["in_box"]),
            int(r["standing"]),
            r["detail"],
        )
        for r in rows
    ]


def _paired_markdown(paired: Sequence[dict[str, float | str | int]]) -> list[str]:
    rates = list(dict.fromkeys(float(p["penetration"]) for p in paired))
    lines = [
        "",
        "Mean delay [s] on the cases both the method and the APG cleared: the method's "
        "(the APG's) [cases].",
        "",
        "| method | " + " | ".join(f"{100 * r:g}%" for r in rates) + " |",
        "|---|" + "---:|" * len(rates),
    ]
    for m in dict.fromkeys(str(p["method"]) for p in paired):
        cells = []
        for r in rates:
            at = [p for p in paired if p["method"] == m and p["penetration"] == r]
            cells.append(
                f"{at[0]['delay_s']:.2f} ({at[0]['against_delay_s']:.2f}) [{at[0]['cases']}]"
                if at else "-"
            )  # fmt: skip
        lines.append(f"| {NAMES.get(m, m)} | " + " | ".join(cells) + " |")
    return lines


def failures_markdown(
    found: Sequence[Failure], paired: Sequence[dict[str, float | str | int]] = ()
) -> str:
    """Per method: the failed cases, collisions by the pair's kinds, stalls by pattern
    (with how many left a vehicle inside the box), those that cleared when replayed (a
    deadline's run depends on its timing); then, given ``paired``
    (:func:`paired_delays`), the delays against the APG's on the same cases."""
    lines = [
        "| method | failed | collisions | stalls: cavs only | humans only | cavs and humans "
        "| stalls with a vehicle in the box | cleared on replay | collision pairs |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    methods = list(dict.fromkeys(f.method for f in found))
    for m in methods:
        mine = [f for f in found if f.method == m]
        stalls = [f for f in mine if f.mode == "stall"]
        by = Counter(f.pattern for f in stalls)
        pairs = Counter(f.pattern for f in mine if f.mode == "collision")
        lines.append(
            f"| {NAMES.get(m, m)} | {len(mine)} | {sum(pairs.values())} | "
            + " | ".join(str(by[p]) for p in PATTERNS)
            + f" | {sum(f.in_box > 0 for f in stalls)}"
            + f" | {sum(f.mode == 'success on replay' for f in mine)} | "
            + (", ".join(f"{p}: {n}" for p, n in pairs.most_common()) or "-")
            + " |"
        )
    if paired:
        lines += _paired_markdown(paired)
    return "\n".join(lines) + "\n"


def write_failures(
    found: Sequence[Failure],
    out_dir: str | pathlib.Path,
    paired: Sequence[dict[str, float | str | int]] = (),
) -> list[pathlib.Path]:
    """``failures.csv`` (one row per failed case) and ``failures.md`` into ``out_dir``."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows, table = out / "failures.csv", out / "failures.md"
    with rows.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=[f.name for f in fields(Failure)])
        w.writeheader()
        for f in found:
            w.writerow(asdict(f))
    table.write_text(failures_markdown(found, paired))
    return [rows, table]
