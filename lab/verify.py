"""Committed results still replay (``apg experiment verify``): re-run a seeded random
choice of the rows of a ``cases.csv`` through :func:`lab.trial.run_trial` and check
that each comes out the same, every column equal as written.

The file's columns say whose it is (the ablation's begin ``shapley,bp``, the
comparison's ``method``, the calibration's ``humans``); the human model a run drove
is its ``results.json``'s ``ticket_reach_m`` beside the file, unless the caller gives
one, and its conditions (humans, sensing, CAVs) that file's too.
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from clients.drivers import DriverParams
from lab.ablation import ABLATION
from lab.calibrate import CALIBRATION
from lab.compare import COMPARISON
from lab.report import CASE_COLUMNS, Layout, as_written, case_row, read_cases
from lab.trial import Conditions, Trial, TrialResult, map_cases, run_trial

__all__ = [
    "LAYOUTS",
    "layout_of",
    "recorded_conditions",
    "recorded_reach_m",
    "trials_of",
    "verify",
    "verify_lines",
]

LAYOUTS = (ABLATION, COMPARISON, CALIBRATION)


def layout_of(header: Sequence[str]) -> Layout:
    """The experiment whose ``cases.csv`` has these columns (a ``ValueError`` if none)."""
    for layout in LAYOUTS:
        if list(header) == [*layout.columns, *CASE_COLUMNS]:
            return layout
    raise ValueError(f"not an experiment's cases.csv: columns {', '.join(header)}")


def _recorded(cases_csv: str | pathlib.Path) -> dict[str, Any]:
    """The ``results.json`` beside ``cases_csv`` (empty without one)."""
    doc = pathlib.Path(cases_csv).with_name("results.json")
    return dict(json.loads(doc.read_text())) if doc.exists() else {}


def recorded_reach_m(cases_csv: str | pathlib.Path) -> float:
    """The ``ticket_reach_m`` in the ``results.json`` beside ``cases_csv`` (inf: none)."""
    reach = _recorded(cases_csv).get("ticket_reach_m")
    return math.inf if reach is None else float(reach)


def recorded_conditions(cases_csv: str | pathlib.Path) -> Conditions:
    """The conditions in the ``results.json`` beside ``cases_csv`` (the defaults, what
    every run before them drove, for what it does not name)."""
    return Conditions.of(_recorded(cases_csv))


def trials_of(layout: Layout, rows: Sequence[dict[str, str]], cases_csv: str | pathlib.Path,
              human: DriverParams) -> list[Trial]:  # fmt: skip
    """The trials of ``rows`` of ``cases_csv`` as its run ran them: the human model
    ``human`` and its run's conditions (a population the file names per row, as the
    calibration's does, stays the row's)."""
    cond = recorded_conditions(cases_csv)
    out = []
    for row in rows:
        trial = layout.trial_of(row, human)
        kept = trial.humans if "humans" in layout.columns else cond.humans
        out.append(replace(cond.apply(trial), humans=kept))
    return out


def _trial_doc(trial: Trial) -> dict[str, Any]:
    return {"method": trial.method, "options": dict(trial.options),
            "penetration": trial.penetration, "case_seed": trial.case_seed,
            **Conditions.of(vars(trial)).header()}  # fmt: skip


def _check(layout: Layout, line: int, row: dict[str, str], result: TrialResult) -> dict[str, Any]:
    """One row against its re-run: the columns that differ, as written then and now."""
    now = dict(zip([*layout.columns, *CASE_COLUMNS], as_written(case_row(layout, result)),
                   strict=True))  # fmt: skip
    differs = {k: [row[k], v] for k, v in now.items() if row[k] != v}
    return {"line": line, "trial": _trial_doc(result.trial), "reproduced": not differs,
            "differs": differs}  # fmt: skip


def verify(
    cases_csv: str | pathlib.Path,
    rows: int = 5,
    seed: int = 0,
    workers: int = 1,
    progress: Callable[[], None] | None = None,
    ticket_reach_m: float | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """Re-run ``rows`` rows of ``cases_csv`` chosen with ``seed``; the document
    ``--json`` prints (``"checked"``: per row its file line, its trial, whether it
    reproduced and the columns that differ as ``[written, now]``)."""
    header, table = read_cases(cases_csv)
    layout = layout_of(header)
    reach = recorded_reach_m(cases_csv) if ticket_reach_m is None else ticket_reach_m
    human = DriverParams(ticket_reach_m=reach)
    rng = np.random.default_rng(seed)
    picks = sorted(int(i) for i in rng.choice(len(table), min(rows, len(table)), replace=False))
    trials = trials_of(layout, [table[i] for i in picks], cases_csv, human)
    results = map_cases(run_trial, trials, workers, progress, scheduler=scheduler)
    checked = [_check(layout, i + 2, table[i], r) for i, r in zip(picks, results, strict=True)]
    return {"cases": str(cases_csv), "experiment": layout.name, "seed": seed,
            "ticket_reach_m": None if math.isinf(reach) else reach, "rows": len(checked),
            "reproduced": sum(c["reproduced"] for c in checked), "checked": checked}  # fmt: skip


def _relative(written: str, now: str) -> str:
    """`` (relative 7e-16)`` for two finite numbers, so a rounding shows as one."""
    try:
        a, b = float(written), float(now)
    except ValueError:
        return ""
    if not (math.isfinite(a) and math.isfinite(b)) or a == 0.0:
        return ""
    return f" (relative {abs(b - a) / abs(a):.0e})"


def verify_lines(doc: dict[str, Any]) -> list[str]:
    """The verdict in a few lines: per row, the trial and what differs."""
    lines = []
    for c in doc["checked"]:
        t = c["trial"]
        opts = ", ".join(f"{k}={v}" for k, v in t["options"].items())
        what = (f"line {c['line']}: {t['method']}{f' ({opts})' if opts else ''} at "
                f"{100 * t['penetration']:g}%, case {t['case_seed']}")  # fmt: skip
        diff = ", ".join(f"{k} {a} -> {b}{_relative(a, b)}" for k, (a, b) in c["differs"].items())
        lines.append(f"{what}: " + ("reproduced" if c["reproduced"] else f"differs ({diff})"))
    lines.append(f"{doc['reproduced']} of {doc['rows']} rows of {doc['cases']} reproduce exactly")
    return lines
