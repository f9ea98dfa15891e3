"""What changed between two runs of one experiment (``apg experiment changes``): the
same cases read from an old and a new ``cases.csv``, paired, per row of the table
(a method, or an ablation's configuration).  And, within one run, each row against a
reference row on the same cases (``--against apg``: every baseline against the APG).

Per row: how many cases came out identical in every column; each case's outcome
(success, stall: not out of the box in time, collision) before and after, and which
outcomes turned into which; the success rates with Wilson 95 % intervals and the
exact McNemar test of the change; and the mean delay's paired change, with its 95 %
interval and the Wilcoxon signed-rank test, over the cases both succeeded in.  This is
how docs/results.md says which committed cases a change of the simulator moved, and
whether the table moved with it.
"""

from __future__ import annotations

import math
import pathlib
from collections import Counter
from typing import Any

from clients.drivers import DriverParams
from lab.report import count_ci, read_cases, table
from lab.stats import paired_outcomes, wilson
from lab.verify import layout_of

__all__ = ["OUTCOMES", "against", "changes", "changes_markdown", "outcome"]

OUTCOMES = ("success", "stall", "collision")


def outcome(row: dict[str, str]) -> str:
    """A ``cases.csv`` row's outcome: ``collision``, ``success``, or ``stall``."""
    if row["collided"] == "True":
        return "collision"
    return "success" if row["success"] == "True" else "stall"


def _cases(path: str | pathlib.Path) -> tuple[Any, dict[tuple[str, ...], dict[str, str]]]:
    header, rows = read_cases(path)
    layout = layout_of(header)
    ident = [*layout.columns, "penetration", "case_seed"]
    keyed = {tuple(r[c] for c in ident): r for r in rows}
    if len(keyed) != len(rows):
        raise ValueError(f"{path}: a case appears twice")
    return layout, keyed


def _row(layout: Any, pairs: list[tuple[dict[str, str], dict[str, str]]]) -> dict[str, Any]:
    key = layout.key(layout.trial_of(pairs[0][1], DriverParams()))  # the new side's row
    was = [outcome(a) for a, _ in pairs]
    now = [outcome(b) for _, b in pairs]
    moved = Counter(f"{a}->{b}" for a, b in zip(was, now, strict=True) if a != b)
    ok_old, ok_new, n = was.count("success"), now.count("success"), len(pairs)
    test = paired_outcomes([o == "success" for o in was], [o == "success" for o in now],
                           [float(a["mean_delay_s"]) for a, _ in pairs],
                           [float(b["mean_delay_s"]) for _, b in pairs])  # fmt: skip
    changed = [{"penetration": float(a["penetration"]), "case_seed": int(a["case_seed"]),
                "old": o, "new": w}
               for (a, _), o, w in zip(pairs, was, now, strict=True) if o != w]  # fmt: skip
    return {
        "key": list(key),
        "label": layout.label(key),
        "cases": n,
        "identical": sum(a == b for a, b in pairs),
        "outcomes_old": {o: was.count(o) for o in OUTCOMES},
        "outcomes_new": {o: now.count(o) for o in OUTCOMES},
        "moved": dict(sorted(moved.items())),
        "success_old": [ok_old, *wilson(ok_old, n)],
        "success_new": [ok_new, *wilson(ok_new, n)],
        "only_old": test["only_first"],
        "only_new": test["only_second"],
        "mcnemar_p": test["mcnemar_p"],
        "delay_pairs": test["delay_pairs"],
        "delay_change_s": test["delay_change_s"],
        "delay_wilcoxon_p": test["delay_wilcoxon_p"],
        "changed_cases": changed,
    }


def changes(old: str | pathlib.Path, new: str | pathlib.Path) -> dict[str, Any]:
    """The paired comparison of two runs' ``cases.csv`` (the document ``--json``
    prints); a ``ValueError`` if they are not of one experiment on the same cases."""
    layout, was = _cases(old)
    layout_new, now = _cases(new)
    if layout_new.name != layout.name:
        raise ValueError(f"{old} is the {layout.name}'s, {new} the {layout_new.name}'s")
    if was.keys() != now.keys():
        raise ValueError(f"{old} and {new} do not hold the same cases")
    groups: dict[tuple[str, ...], list[tuple[dict[str, str], dict[str, str]]]] = {}
    for ident, row in was.items():
        groups.setdefault(ident[: len(layout.columns)], []).append((row, now[ident]))
    return {"experiment": layout.name, "old": str(old), "new": str(new),
            "rows": [_row(layout, pairs) for pairs in groups.values()]}  # fmt: skip


def against(cases: str | pathlib.Path, reference: str = "apg") -> dict[str, Any]:
    """Within one run: every other row of the table paired with row ``reference`` on
    the same cases (``reference``: the row's columns as written, comma-separated, e.g.
    ``apg``, or ``True,True`` for the ablation's full configuration); "old" is the
    reference, "new" the other row."""
    layout, rows = _cases(cases)
    n = len(layout.columns)
    ref = tuple(reference.split(","))
    base = {ident[n:]: row for ident, row in rows.items() if ident[:n] == ref}
    if not base:
        raise ValueError(f"{cases} has no row {reference!r}")
    groups: dict[tuple[str, ...], list[tuple[dict[str, str], dict[str, str]]]] = {}
    for ident, row in rows.items():
        if ident[:n] != ref and ident[n:] in base:
            groups.setdefault(ident[:n], []).append((base[ident[n:]], row))
    ref_label = layout.label(layout.key(layout.trial_of(next(iter(base.values())),
                                                        DriverParams())))  # fmt: skip
    return {"experiment": layout.name, "old": ref_label, "new": "each other row",
            "against": reference, "cases": str(cases),
            "rows": [_row(layout, pairs) for pairs in groups.values()]}  # fmt: skip


def _rate(cell: list[float], n: int) -> str:
    return count_ci(int(cell[0]), n)


def _delay(cell: list[float]) -> str:
    mean, low, high = cell
    if math.isnan(mean):
        return "n/a"
    if math.isnan(low):
        return f"{mean:+.3f}"
    return f"{mean:+.3f} [{low:+.3f}, {high:+.3f}]"


def changes_markdown(doc: dict[str, Any]) -> str:
    """The document as a Markdown table, one line per row of the experiment."""
    head = ["", "identical", "success before [95 % CI]", "after", "exact McNemar p",
            "outcomes that moved", "delay change [s], both succeeded", "Wilcoxon p"]  # fmt: skip
    rows = [[r["label"], f"{r['identical']}/{r['cases']}", _rate(r["success_old"], r["cases"]),
             _rate(r["success_new"], r["cases"]), f"{r['mcnemar_p']:.3g}",
             ", ".join(f"{k} {v}" for k, v in r["moved"].items()) or "none",
             _delay(r["delay_change_s"]), f"{r['delay_wilcoxon_p']:.3g}"]
            for r in doc["rows"]]  # fmt: skip
    if "against" in doc:  # "identical" means nothing between two rows of one run
        head = [head[0], f"{doc['old']} success [95 % CI]", "the row's", *head[4:]]
        rows = [[r[0], *r[2:]] for r in rows]
        title = f"{doc['cases']}: each row against {doc['old']} on the same cases"
    else:
        title = f"{doc['old']} -> {doc['new']} ({doc['experiment']}, paired by case)"
    lines = [title, "", *table(head, 1, rows)]
    return "\n".join(lines) + "\n"
