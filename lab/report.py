"""The one report writer of the experiments: the cells of a table, its document, and the
files ``results.md``, ``results.csv``, ``results.json``, ``cases.csv`` and the plots.

An experiment's table has one row per configuration (the ablation) or per method (the
comparison) and one cell per penetration rate; a cell is its trials' success rate,
collision rate, mean delay over the cleared cases, share of high-risk conflict events
(PET < 1 s, pooled) and the CAVs' RMS jerk, each but the jerk with its 95 % interval.
What differs between experiments — how a trial falls into a row, how a row is named,
its Markdown and its figures — is its :class:`Layout`; everything else is written
here once.
"""

from __future__ import annotations

import csv
import io
import json
import pathlib
import subprocess
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from clients.drivers import DriverParams
from lab.stats import bootstrap_mean_ci, bootstrap_ratio_ci, paired_outcomes, wilson
from lab.trial import RATES, Trial, TrialResult

__all__ = [
    "CASE_COLUMNS",
    "CELL_INTERVALS",
    "CELL_KEYS",
    "Layout",
    "as_written",
    "case_row",
    "cell",
    "cells_table",
    "count_ci",
    "document",
    "paired_table",
    "paper_at",
    "pct",
    "public",
    "pyplot",
    "rate_plots",
    "read_cases",
    "table",
    "took",
    "with_ci",
    "world",
    "write_report",
]

Key = tuple[Any, ...]  # a row of a table: (use_shapley, use_bp) or (method,)
Doc = dict[str, Any]

CELL_KEYS = ("penetration", "trials", "success", "collision", "delay_s", "high_risk_pet",
             "cav_rms_jerk", "throughput_vph")  # fmt: skip
# each figure's 95 % interval: Wilson for the rates, a bootstrap over the cases for the
# mean delay (of the cleared cases) and for the PET share pooled over a cell's events
CELL_INTERVALS = ("success_ci", "collision_ci", "delay_ci_s", "high_risk_pet_ci")
# cases.csv: a row's own columns (Layout.columns), then these
CASE_COLUMNS = ("penetration", "case_seed", "success", "collided", "cleared", "mean_delay_s",
                "min_pet_s", "pet_events", "cav_rms_jerk")  # fmt: skip


@dataclass(frozen=True)
class Layout:
    """What one experiment's report has of its own."""

    name: str  # "ablation" | "compare"
    rows_key: str  # the document's list of rows: "configs" | "methods"
    fields: tuple[str, ...]  # a row's key in the document, e.g. ("shapley", "bp")
    columns: tuple[str, ...]  # and in results.csv and cases.csv, e.g. ("method",)
    key: Callable[[Trial], Key]  # the row a trial belongs to
    trial_of: Callable[[dict[str, str], DriverParams], Trial]  # a cases.csv row's trial
    label: Callable[[Key], str]  # a row in a plot's legend
    style: Callable[[Key], str]  # and its line
    markdown: Callable[[Doc], str]  # results.md
    figures: Callable[[Doc, pathlib.Path], list[pathlib.Path]]  # the PNG plots


def cell(results: Sequence[TrialResult]) -> dict[str, Any]:
    """One cell of a table: the summary of its trials (all at one penetration rate),
    each rate and the delay with its 95 % interval (:data:`CELL_INTERVALS`)."""
    delays = [r.mean_delay_s for r in results if r.cleared]
    jerk = np.array([r.cav_rms_jerk for r in results])  # NaN for a case with no CAV
    flow = np.array([r.throughput_vph for r in results])  # NaN in a result from before it
    n = len(results)
    ok, hit = sum(r.success for r in results), sum(r.collided for r in results)
    # the PET share pooled over the cell's events, its interval resampling whole cases
    low = [float(sum(p < 1.0 for p in r.pet_s)) for r in results]
    pet_share, *pet_ci = bootstrap_ratio_ci(low, [float(len(r.pet_s)) for r in results])
    return {
        "penetration": results[0].penetration,
        "trials": n,
        "success": ok / n,
        "collision": hit / n,
        "delay_s": float(np.mean(delays)) if delays else float("nan"),
        "high_risk_pet": pet_share,
        "cav_rms_jerk": float(np.nanmean(jerk)) if np.isfinite(jerk).any() else float("nan"),
        "throughput_vph": float(np.nanmean(flow)) if np.isfinite(flow).any() else float("nan"),
        "success_ci": list(wilson(ok, n)),
        "collision_ci": list(wilson(hit, n)),
        "delay_ci_s": list(bootstrap_mean_ci(delays)[1:]),
        "high_risk_pet_ci": pet_ci,
    }


def document(
    layout: Layout,
    results: Sequence[TrialResult],
    keys: Sequence[Key],
    rates: Sequence[float],
    **header: Any,
) -> Doc:
    """The experiment's document: ``header``, one row per key with one cell per rate,
    and the per-case records under ``"cases"``."""
    rows = []
    for key in keys:
        mine = [r for r in results if layout.key(r.trial) == key]
        cells = [cell([r for r in mine if r.penetration == rate]) for rate in rates]
        rows.append({**dict(zip(layout.fields, key, strict=True)), "rates": cells})
    return {**header, layout.rows_key: rows, "cases": list(results)}


def public(doc: Doc) -> Doc:
    """The document without its per-case records (what ``--json`` prints)."""
    return {k: v for k, v in doc.items() if k != "cases"}


def pct(x: float) -> str:
    return "n/a" if np.isnan(x) else f"{100 * x:.0f}%"


def paper_at(values: Sequence[float] | None, rate: float) -> float | None:
    """The paper's figure at ``rate`` of a row given at :data:`RATES` (None: none)."""
    at = [k for k, r in enumerate(RATES) if abs(r - rate) < 1e-9]
    return values[at[0]] if values is not None and at else None


def world(doc: Doc) -> str:
    """The sentence naming a run's conditions (humans, sensing, the CAVs' own layer),
    when not the defaults every committed table ran."""
    out = ""
    if doc.get("humans", "lawful") != "lawful":
        out += f" Human population: {doc['humans']} (--humans)."
    if doc.get("sensing", "perfect") != "perfect":
        out += f" Sensing: {doc['sensing']} (--sensing)."
    if doc.get("cavs", "guarded") != "guarded":
        out += " CAVs without their own safety layer: the RSU's advice alone (--cavs)."
    if str(doc.get("demand", "8")) != "8":
        out += f" Demand: {doc['demand']} (--demand)."
    if doc.get("follow", "fixed") != "fixed":
        out += f" The APG keeps the {doc['follow']} follow distance (--follow)."
    return out


def source() -> dict[str, Any] | None:
    """The commit of the tree this code runs from and whether that tree has uncommitted
    changes outside ``results/`` (None outside a git checkout, or without git): a
    committed table names the code that made it, so that it can be replayed after the
    code has moved on.  The results of an earlier command of the same study, written
    into the same tree, are not a change of the code."""
    root = pathlib.Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                "--", ".", ":(exclude)results"],
                               cwd=root, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head, "dirty": bool(dirty)}


def took(doc: Doc) -> str:
    """The sentence saying how long the run took, when the command timed it, and from
    which commit."""
    if "elapsed_s" not in doc:
        return ""
    out = f" Took {doc['elapsed_s'] / 60:.1f} min on {doc['workers']} worker processes"
    runs = doc.get("journal", {}).get("earlier_runs", 0)
    if runs:
        out += f" in {runs + 1} runs (resumed from its journal)"
    src = doc.get("source")
    if src:
        out += f", from commit {src['commit'][:10]}"
        out += " with uncommitted changes" if src["dirty"] else ""
    return out + "."


def table(head: Sequence[str], left: int, rows: Iterable[Sequence[str]]) -> list[str]:
    """A Markdown table: ``left`` left-aligned label columns, the rest right-aligned."""
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * left + "---:|" * (len(head) - left),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def with_ci(value: float, ci: Sequence[float] | None, fmt: Callable[[float], str]) -> str:
    """``value`` and, when known, its interval in brackets: ``12% [7, 20]``."""
    if np.isnan(value):
        return "n/a"
    if ci is None or np.isnan(ci[0]):
        return fmt(value)
    return f"{fmt(value)} [{fmt(ci[0]).rstrip('%')}, {fmt(ci[1]).rstrip('%')}]"


def _pct1(x: float) -> str:
    return f"{100 * x:.0f}%" if x in (0.0, 1.0) else f"{100 * x:.1f}%"


_CELL_TEXT: dict[str, Callable[[dict[str, Any]], str]] = {
    "penetration": lambda c: f"{100 * c['penetration']:g}%",
    "success": lambda c: with_ci(c["success"], c.get("success_ci"), _pct1),
    "collision": lambda c: with_ci(c["collision"], c.get("collision_ci"), _pct1),
    "delay": lambda c: with_ci(c["delay_s"], c.get("delay_ci_s"), lambda x: f"{x:.2f}"),
    "PET < 1 s": lambda c: with_ci(c["high_risk_pet"], c.get("high_risk_pet_ci"), _pct1),
    "jerk": lambda c: f"{c['cav_rms_jerk']:.2f}",
}


Labelled = tuple[Sequence[str], dict[str, Any]]  # a row's labels and one of its cells


def cells_table(head: Sequence[str], rows: Iterable[Labelled], columns: Sequence[str]) -> list[str]:
    """The per-cell table: each row's labels (under ``head``), then ``columns`` of its
    cell (``penetration``, ``success``, ``collision``, ``delay``, ``PET < 1 s``, ``jerk``)."""
    body = ([*labels, *(_CELL_TEXT[k](c) for k in columns)] for labels, c in rows)
    return table([*head, *columns], len(head), body)


def paired_table(layout: Layout, doc: Doc, reference: Key) -> list[str]:
    """Every other row of the table against row ``reference`` on the same cases (the
    document's per-case records): success of each with Wilson 95 % intervals and the
    exact McNemar test, and the paired change of mean delay over the cases both
    succeeded in, with its 95 % t interval and the Wilcoxon signed-rank test.  Empty
    without the per-case records or without the reference row."""
    cases = doc.get("cases") or []
    ident = {(layout.key(r.trial), r.penetration, r.trial.case_seed): r for r in cases}
    base = {(rate, seed): r for (key, rate, seed), r in ident.items() if key == reference}
    if not base:
        return []
    others = sorted({key for key, _, _ in ident if key != reference}, key=str)
    head = ["", f"{layout.label(reference)} success [95 % CI]", "the row's", "exact McNemar p",
            "delay change [s], both succeeded [95 % CI]", "Wilcoxon p"]  # fmt: skip
    rows = []
    for key in others:
        pairs = [(base[(rate, seed)], r) for (k, rate, seed), r in ident.items()
                 if k == key and (rate, seed) in base]  # fmt: skip
        n = len(pairs)
        ok_ref, ok = sum(a.success for a, _ in pairs), sum(b.success for _, b in pairs)
        test = paired_outcomes([a.success for a, _ in pairs], [b.success for _, b in pairs],
                               [a.mean_delay_s for a, _ in pairs],
                               [b.mean_delay_s for _, b in pairs])  # fmt: skip
        mean, low, high = test["delay_change_s"]
        delay = "n/a" if np.isnan(mean) else f"{mean:+.2f}" + (
            "" if np.isnan(low) else f" [{low:+.2f}, {high:+.2f}]")  # fmt: skip
        rows.append([layout.label(key), count_ci(ok_ref, n), count_ci(ok, n),
                     f"{test['mcnemar_p']:.3g}", delay,
                     f"{test['delay_wilcoxon_p']:.3g}"])  # fmt: skip
    return table(head, 1, rows)


def count_ci(k: int, n: int) -> str:
    """``k/n [low, high]``: a count of successes and its Wilson 95 % interval in %."""
    low, high = wilson(k, n)
    return f"{k}/{n} [{100 * low:.1f}, {100 * high:.1f}]"


def as_written(values: Sequence[Any]) -> list[str]:
    """``values`` as a CSV row reads back: what ``verify`` compares, column by column."""
    buf = io.StringIO()
    csv.writer(buf).writerow(values)
    return next(csv.reader(io.StringIO(buf.getvalue())))


def case_row(layout: Layout, r: TrialResult) -> list[Any]:
    """One trial's row of ``cases.csv`` (``layout.columns``, then :data:`CASE_COLUMNS`)."""
    return [*layout.key(r.trial), r.penetration, r.trial.case_seed, r.success, r.collided,
            r.cleared, r.mean_delay_s, r.min_pet_s, len(r.pet_s), r.cav_rms_jerk]  # fmt: skip


def read_cases(path: str | pathlib.Path) -> tuple[list[str], list[dict[str, str]]]:
    """A ``cases.csv``: its header and its rows, as written."""
    with pathlib.Path(path).open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or ()), rows


def _write_csv(path: pathlib.Path, head: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(rows)


def write_report(layout: Layout, doc: Doc, out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """``results.md``, ``results.csv``, ``results.json``, ``cases.csv`` (given the
    document's cases) and the experiment's plots into ``out_dir``."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.md", out / "results.csv", out / "results.json"]
    written[0].write_text(layout.markdown(doc))
    bounds = [f"{k}_{end}" for k in CELL_INTERVALS for end in ("low", "high")]
    cells = ([*(row[f] for f in layout.fields), *(c.get(k, np.nan) for k in CELL_KEYS),
              *(x for k in CELL_INTERVALS for x in c.get(k, (np.nan, np.nan)))]
             for row in doc[layout.rows_key] for c in row["rates"])  # fmt: skip
    _write_csv(written[1], [*layout.columns, *CELL_KEYS, *bounds], cells)
    written[2].write_text(json.dumps(public(doc), indent=2))
    if doc.get("cases"):
        written.append(out / "cases.csv")
        rows = (case_row(layout, r) for r in doc["cases"])
        _write_csv(written[-1], [*layout.columns, *CASE_COLUMNS], rows)
    return written + layout.figures(doc, out)


_INTERVAL_OF = {"success": "success_ci", "collision": "collision_ci", "delay_s": "delay_ci_s",
                "high_risk_pet": "high_risk_pet_ci"}  # fmt: skip


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the file-only backend (imported when first drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def rate_plots(
    layout: Layout,
    doc: Doc,
    out: pathlib.Path,
    metrics: Sequence[tuple[str, str, str]],
    *,
    legend_cols: int = 1,
    extra: Callable[[Any, str], None] | None = None,
) -> list[pathlib.Path]:
    """One plot per ``(cell key, axis label, file name)`` of ``metrics``: the cell's
    value against the penetration rate, a line per row; ``extra(ax, key)`` adds to it."""
    plt = pyplot()
    written = []
    for key, label, name in metrics:
        fig, ax = plt.subplots(figsize=(6, 4))
        for row in doc[layout.rows_key]:
            k = tuple(row[f] for f in layout.fields)
            rates = [100 * c["penetration"] for c in row["rates"]]
            ax.plot(rates, [c[key] for c in row["rates"]], layout.style(k), label=layout.label(k))
            ci = _INTERVAL_OF.get(key)
            if ci is not None and all(ci in c for c in row["rates"]):  # the 95 % band
                band = np.array([c[ci] for c in row["rates"]], dtype=float)
                ax.fill_between(rates, band[:, 0], band[:, 1], alpha=0.12)
        if extra is not None:
            extra(ax, key)
        ax.set(xlabel="CAV penetration [%]", ylabel=label)
        ax.legend(fontsize=8, ncol=legend_cols)
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        written.append(out / name)
    return written
