"""The paper's ablation study (Table 1): the APG with and without its Shapley update and
its preference (back-propagation) update, at the six penetration rates.

Every configuration runs the same cases (:func:`lab.trial.run_trial`: case ``seed + t``
of a rate), so a cell differs from another only by the planner's options.  Its report
(:mod:`lab.report`): Table 1 laid out as the paper's, ours beside the paper's success
rates, the cells per configuration and rate, and the plots of success, delay and PET.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from clients.drivers import DriverParams
from lab import report
from lab.trial import RATES, Conditions, Trial, TrialResult, map_cases, run_trial

__all__ = ["ABLATION", "CONFIGS", "PAPER_SUCCESS", "ablation", "apg_trial", "results_markdown"]

CONFIGS = ((False, False), (False, True), (True, False), (True, True))  # (shapley, bp)
# Table 1 of the paper, success rate per configuration and rate
PAPER_SUCCESS: dict[tuple[bool, bool], tuple[float, ...]] = {
    (False, False): (0.79, 0.87, 0.88, 0.90, 0.92, 0.96),
    (False, True): (0.89, 0.90, 0.86, 0.91, 0.95, 0.96),
    (True, False): (0.90, 0.91, 0.90, 0.93, 0.94, 0.97),
    (True, True): (0.93, 0.93, 0.97, 0.97, 0.99, 0.99),
}


def apg_trial(
    shapley: bool,
    bp: bool,
    rate: float,
    case_seed: int,
    conditions: Conditions | None = None,
) -> Trial:
    """Case ``case_seed`` at ``rate`` with the APG, its two updates switched, under
    ``conditions`` (default: every committed table's)."""
    trial = Trial("apg", rate, case_seed, (("use_shapley", shapley), ("use_bp", bp)))
    return trial if conditions is None else conditions.apply(trial)


def _key(trial: Trial) -> tuple[bool, bool]:
    return trial.option("use_shapley"), trial.option("use_bp")


def _trial_of(row: dict[str, str], human: DriverParams) -> Trial:
    """A cases.csv row's trial (the ablation runs the default human model)."""
    on = (row["shapley"] == "True", row["bp"] == "True")
    return apg_trial(*on, float(row["penetration"]), int(row["case_seed"]))


def _label(key: tuple[Any, ...]) -> str:
    return f"Shapley {'on' if key[0] else 'off'}, BP {'on' if key[1] else 'off'}"


def ablation(
    trials: int,
    seed: int,
    workers: int = 1,
    rates: Sequence[float] = RATES,
    configs: Sequence[tuple[bool, bool]] = CONFIGS,
    progress: Callable[[], None] | None = None,
    scheduler: str | None = None,
    conditions: Conditions | None = None,
) -> dict[str, Any]:
    """Run every (configuration, rate, trial) case under ``conditions``; the document
    ``--json`` prints.  ``scheduler``: run them on dask.distributed
    (:func:`lab.trial.map_cases`)."""
    conditions = conditions or Conditions()
    cases = [apg_trial(sh, bp, rate, seed + t, conditions)
             for sh, bp in configs for rate in rates for t in range(trials)]  # fmt: skip
    results = map_cases(run_trial, cases, workers, progress, scheduler=scheduler)
    return report.document(ABLATION, results, configs, rates, trials=trials, seed=seed,
                           **conditions.header())  # fmt: skip


def _success_row(cfg: dict[str, Any]) -> list[str]:
    paper = PAPER_SUCCESS.get((cfg["shapley"], cfg["bp"]))
    cells = []
    for c in cfg["rates"]:
        ref = report.paper_at(paper, c["penetration"])
        cells.append(report.pct(c["success"]) + ("" if ref is None else f" ({report.pct(ref)})"))
    return ["yes" if cfg["shapley"] else "no", "yes" if cfg["bp"] else "no", *cells]


def results_markdown(doc: dict[str, Any]) -> str:
    """Table 1 laid out as the paper's, ours beside the paper's success rates."""
    rates = [c["penetration"] for c in doc["configs"][0]["rates"]]
    head = ["Shapley", "BP", *(f"{100 * r:g}%" for r in rates)]
    cells = [([str(cfg["shapley"]), str(cfg["bp"])], c)
             for cfg in doc["configs"] for c in cfg["rates"]]  # fmt: skip
    lines = [
        f"Success rate, ours (paper's), {doc['trials']} trials per cell, seed {doc['seed']}."
        + report.took(doc)
        + report.world(doc),
        "",
        *report.table(head, 2, (_success_row(cfg) for cfg in doc["configs"])),
        "",
        "Per cell: success and collision rate, mean delay [s], high-risk PET share (95 % "
        "intervals in brackets), CAV RMS jerk.",
        "",
        *report.cells_table(["Shapley", "BP"], cells,
                            ["penetration", "success", "collision", "delay", "PET < 1 s",
                             "jerk"]),
    ]  # fmt: skip
    paired = report.paired_table(ABLATION, doc, (True, True))
    if paired:
        lines += ["", "Each configuration against the full APG on the same cases, every rate:",
                  "", *paired]  # fmt: skip
    return "\n".join(lines) + "\n"


def _pet_plot(cases: Sequence[TrialResult], out: pathlib.Path) -> pathlib.Path:
    """Every configuration's PET distribution, overlaid (all conflict events pooled)."""
    plt = report.pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    bins = np.arange(-1.0, 8.01, 0.25)
    for key in sorted({_key(r.trial) for r in cases}):
        pooled = [p for r in cases if _key(r.trial) == key for p in r.pet_s]
        clipped = np.clip(pooled, bins[0], bins[-1])
        ax.hist(clipped, bins=bins.tolist(), histtype="step", density=True, label=_label(key))
    ax.axvline(1.0, color="k", ls="--", lw=1)
    ax.set(xlabel="PET [s] (clipped to [-1, 8]; < 0: both in the zone at once)",
           ylabel="density", title="Post-encroachment time, all conflict events")  # fmt: skip
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "pet.png", dpi=120)
    plt.close(fig)
    return out / "pet.png"


def _paper_line(ax: Any, key: str) -> None:
    if key == "success":
        full = PAPER_SUCCESS[(True, True)]
        ax.plot([100 * r for r in RATES], full, "k--", lw=1, label="paper, full APG")


METRICS = (("success", "success rate", "success.png"), ("delay_s", "mean delay [s]", "delay.png"))


def _figures(doc: dict[str, Any], out: pathlib.Path) -> list[pathlib.Path]:
    pet = [_pet_plot(doc["cases"], out)] if doc.get("cases") else []
    return pet + report.rate_plots(ABLATION, doc, out, METRICS, extra=_paper_line)


ABLATION = report.Layout(
    name="ablation",
    rows_key="configs",
    fields=("shapley", "bp"),
    columns=("shapley", "bp"),
    key=_key,
    trial_of=_trial_of,
    label=_label,
    style=lambda key: "o-",
    markdown=results_markdown,
    figures=_figures,
)
