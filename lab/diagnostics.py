"""The paper's two components looked at directly (``apg experiment diagnose``): what
the preference update (BP) learns of each human, whether it predicts the humans
better, and what the Shapley weights do.

Each case runs twice with the full APG's Shapley weights, once with BP and once
without, the planner wrapped in a :class:`Recorder` that keeps every tick's plan.
From the records and the ground truth:

* per human and tick, the estimated preferences (alpha_1..3, beta) against its true
  type: how they move over time, and how well the estimate at a fixed time separates
  aggressive from conservative drivers (the area under the ROC curve of each weight,
  by the Mann-Whitney U statistic; 0.5 is no separation);
* the planner's prediction of each human's motion 1 s and 2 s ahead (its planned arc
  length at the end of those steps) against where the human really was: the mean
  absolute error per human, BP on and off, paired per human with a bootstrap
  interval of the mean difference and the Wilcoxon signed-rank test;
* phi (the Shapley weight each vehicle's utility carries) over time, CAVs and humans.

Writes results.md, results.json, estimates.png, prediction.png and phi.png.
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import stats

from lab.report import pyplot, table
from lab.stats import bootstrap_mean_ci, wilcoxon_p
from lab.trial import Conditions, Trial, map_cases, replay
from solver.geometry import default_map
from solver.planning import Plan, Planner, VehicleSnapshot

__all__ = [
    "CaseDiagnostics",
    "HumanTrace",
    "Recorder",
    "auc",
    "diagnose",
    "diagnose_case",
    "diagnostics_markdown",
    "write_diagnostics",
]

HORIZONS_S = (1.0, 2.0)  # how far ahead a prediction is checked
SEPARATE_AT_S = 6.0  # the time at which the estimates' separation of types is read
WEIGHTS = ("alpha_1", "alpha_2", "alpha_3", "beta")


@dataclass
class Recorder:
    """A planner that keeps every plan it makes (a diagnostics wrapper, not for the RSU:
    it holds every tick in memory)."""

    planner: Planner
    plans: list[Plan] = field(default_factory=list)

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        out = self.planner.plan(vehicles, t_s, deadline_s)
        self.plans.append(out)
        return out

    def reset(self) -> None:
        self.plans.clear()
        self.planner.reset()


@dataclass(frozen=True)
class HumanTrace:
    """One human of one run: its true type and, per tick the planner saw it, the time,
    its estimated preferences and phi, and its prediction errors [m] at each horizon
    (NaN where the run ended first)."""

    vehicle_id: str
    true_type: str
    times_s: np.ndarray  # (K,)
    alpha: np.ndarray  # (K, 3)
    beta: np.ndarray  # (K,)
    phi: np.ndarray  # (K,)
    error_m: np.ndarray  # (K, len(HORIZONS_S))


@dataclass(frozen=True)
class CaseDiagnostics:
    trial: Trial
    success: bool
    humans: tuple[HumanTrace, ...]
    cav_phi: tuple[tuple[float, float], ...]  # (t, phi) of every CAV at every tick


def diagnose_case(trial: Trial) -> CaseDiagnostics:
    """Run ``trial`` (an APG trial) with a :class:`Recorder` and read off its humans."""
    planner = trial.planner(default_map())
    if planner is None:
        raise ValueError("diagnostics need a planner")
    rec = Recorder(planner)
    run = replay(trial, rec)
    scenario, res = run.scenario, run.result
    index = {v.vehicle_id: k for k, v in enumerate(scenario.vehicles)}
    rows: dict[str, list[tuple[float, np.ndarray, float, float, np.ndarray]]] = {}
    cav_phi = []
    for plan in rec.plans:
        for r, vid in enumerate(plan.vehicle_ids):
            if plan.kinds[r] == "cav":
                cav_phi.append((plan.t_s, float(plan.phi[r])))
                continue
            k = index[vid]
            err = np.full(len(HORIZONS_S), np.nan)
            for h, ahead in enumerate(HORIZONS_S):
                step = round(ahead / plan.dt_s) - 1
                at = plan.t_s + ahead
                if step < plan.s_m.shape[1] and at <= res.times[-1] + 1e-9:
                    true_s = float(np.interp(at, res.times, res.s_m[:, k]))
                    err[h] = abs(float(plan.s_m[r, step]) - true_s)
            tick = (plan.t_s, plan.alpha[r].copy(), float(plan.beta[r]), float(plan.phi[r]), err)
            rows.setdefault(vid, []).append(tick)
    traces = []
    for vid, ticks in rows.items():
        veh = scenario.vehicles[index[vid]]
        traces.append(HumanTrace(
            vid, veh.driver_type or "normal",
            np.array([t for t, *_ in ticks]), np.array([a for _, a, *_ in ticks]),
            np.array([b for _, _, b, _, _ in ticks]), np.array([p for *_, p, _ in ticks]),
            np.array([e for *_, e in ticks]),
        ))  # fmt: skip
    return CaseDiagnostics(trial, res.success, tuple(traces), tuple(cav_phi))


def auc(positive: Sequence[float], negative: Sequence[float]) -> float:
    """The area under the ROC curve of a score that should be higher for ``positive``:
    the Mann-Whitney U statistic over ``len(positive) * len(negative)`` (ties count a
    half); NaN when either side is empty."""
    if not len(positive) or not len(negative):
        return math.nan
    u = stats.mannwhitneyu(positive, negative, alternative="two-sided").statistic
    return float(u) / (len(positive) * len(negative))


def _estimate_at(trace: HumanTrace, t_s: float) -> np.ndarray | None:
    """(alpha_1, alpha_2, alpha_3, beta) at the last tick at or before ``t_s``."""
    at = np.flatnonzero(trace.times_s <= t_s + 1e-9)
    if not at.size:
        return None
    k = int(at[-1])
    return np.array([*trace.alpha[k], trace.beta[k]])


def diagnose(
    trials: int,
    seed: int,
    rates: Sequence[float] = (0.375, 0.625),
    workers: int = 1,
    progress: Callable[[], None] | None = None,
    scheduler: str | None = None,
    conditions: Conditions | None = None,
) -> dict[str, Any]:
    """Run ``trials`` cases per rate with BP on and off; the document ``--json``
    prints, with the per-case records under ``"cases"``."""
    conditions = conditions or Conditions()
    full = (("use_shapley", True), ("use_bp", True))
    base = [conditions.apply(Trial("apg", rate, seed + t, full))
            for rate in rates for t in range(trials)]  # fmt: skip
    off = [replace(t, options=(("use_bp", False), ("use_shapley", True))) for t in base]
    cases = map_cases(diagnose_case, [*base, *off], workers, progress, scheduler=scheduler)
    on_cases, off_cases = cases[: len(base)], cases[len(base) :]
    return {"trials": trials, "seed": seed, "rates": list(rates), **conditions.header(),
            "separation": _separation(on_cases),
            "prediction": _prediction(on_cases, off_cases),
            "cases": cases}  # fmt: skip


def _separation(cases: Sequence[CaseDiagnostics]) -> dict[str, Any]:
    """AUC of each estimated weight at :data:`SEPARATE_AT_S` for aggressive against
    conservative humans (aggressive: larger alpha_1, alpha_2; conservative: larger beta,
    so beta's AUC is read the other way round)."""
    by_type: dict[str, list[np.ndarray]] = {}
    for c in cases:
        for h in c.humans:
            est = _estimate_at(h, SEPARATE_AT_S)
            if est is not None:
                by_type.setdefault(h.true_type, []).append(est)
    agg = np.array(by_type.get("aggressive", [])).reshape(-1, 4)
    con = np.array(by_type.get("conservative", [])).reshape(-1, 4)
    out: dict[str, Any] = {"at_s": SEPARATE_AT_S, "aggressive": len(agg),
                           "conservative": len(con)}  # fmt: skip
    for j, name in enumerate(WEIGHTS):
        pos, neg = (con, agg) if name == "beta" else (agg, con)
        out[name] = auc(pos[:, j].tolist(), neg[:, j].tolist())
    return out


def _prediction(on: Sequence[CaseDiagnostics], off: Sequence[CaseDiagnostics]) -> dict[str, Any]:
    """Per horizon: each human's mean absolute prediction error with BP on and off, and
    the paired difference (on - off) over the humans seen in both runs."""
    out: dict[str, Any] = {}
    for h, ahead in enumerate(HORIZONS_S):
        on_e, off_e, diffs = [], [], []
        for a, b in zip(on, off, strict=True):
            mine = {t.vehicle_id: t for t in b.humans}
            for t in a.humans:
                other = mine.get(t.vehicle_id)
                e_on = np.nanmean(t.error_m[:, h]) if np.isfinite(t.error_m[:, h]).any() else np.nan
                if other is None or not np.isfinite(other.error_m[:, h]).any() or np.isnan(e_on):
                    continue
                e_off = float(np.nanmean(other.error_m[:, h]))
                on_e.append(float(e_on))
                off_e.append(e_off)
                diffs.append(float(e_on) - e_off)
        out[f"{ahead:g}s"] = {
            "humans": len(diffs),
            "bp_on_m": list(bootstrap_mean_ci(on_e)),
            "bp_off_m": list(bootstrap_mean_ci(off_e)),
            "difference_m": list(bootstrap_mean_ci(diffs)),
            "wilcoxon_p": wilcoxon_p(diffs),
        }
    return out


def _ci(cell: Sequence[float]) -> str:
    mean, low, high = cell
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.2f} [{low:.2f}, {high:.2f}]" if not math.isnan(low) else f"{mean:.2f}"


def diagnostics_markdown(doc: dict[str, Any]) -> str:
    sep, pred = doc["separation"], doc["prediction"]
    lines = [
        f"The full APG with BP on and off on the same cases: {doc['trials']} cases at each "
        f"of {', '.join(f'{100 * r:g}%' for r in doc['rates'])}, seed {doc['seed']}, "
        f"humans {doc['humans']}, sensing {doc['sensing']}, CAVs {doc['cavs']}.",
        "",
        "Prediction of each human's position [m], mean absolute error per human "
        "(bootstrap 95 % intervals), paired BP on - off:",
        "",
        *table(
            ["ahead", "humans", "BP on", "BP off", "on - off", "Wilcoxon p"],
            1,
            (
                [
                    k,
                    str(v["humans"]),
                    _ci(v["bp_on_m"]),
                    _ci(v["bp_off_m"]),
                    _ci(v["difference_m"]),
                    f"{v['wilcoxon_p']:.3g}",
                ]
                for k, v in pred.items()
            ),
        ),
        "",
        f"How well BP's estimates at {sep['at_s']:g} s separate the {sep['aggressive']} "
        f"aggressive from the {sep['conservative']} conservative humans (AUC; 0.5: not "
        "at all; beta read as higher for the conservative):",
        "",
        *table(["weight", "AUC"], 1, ([w, f"{sep[w]:.3f}"] for w in WEIGHTS)),
    ]
    return "\n".join(lines) + "\n"


COLOURS = {"aggressive": "tab:red", "normal": "tab:orange", "conservative": "tab:green"}


def _estimates_plot(cases: Sequence[CaseDiagnostics], out: pathlib.Path) -> pathlib.Path:
    """Every human's estimated weights over time, coloured by its true type, with each
    type's median on a 0.5 s grid."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.4))
    grid = np.arange(0.0, 20.01, 0.5)
    for j, (ax, name) in enumerate(zip(axes, WEIGHTS, strict=True)):
        per_type: dict[str, list[np.ndarray]] = {}
        for c in cases:
            for h in c.humans:
                y = h.alpha[:, j] if j < 3 else h.beta
                ax.plot(h.times_s, y, color=COLOURS.get(h.true_type, "0.5"), lw=0.4, alpha=0.25)
                on = (grid >= h.times_s[0]) & (grid <= h.times_s[-1])
                per_type.setdefault(h.true_type, []).append(
                    np.where(on, np.interp(grid, h.times_s, y), np.nan)
                )
        for typ, ys in per_type.items():
            stack = np.array(ys)
            enough = np.sum(np.isfinite(stack), axis=0) >= 3
            med = np.full(grid.shape, np.nan)
            if enough.any():
                med[enough] = np.nanmedian(stack[:, enough], axis=0)
            ax.plot(grid, med, color=COLOURS.get(typ, "0.5"), lw=2, label=typ)
        ax.set(title=name, xlabel="t [s]")
    axes[0].legend(fontsize=8)
    fig.suptitle("BP's estimates of each human against its true type (thin: each human; "
                 "thick: median per type)", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(out / "estimates.png", dpi=110)
    plt.close(fig)
    return out / "estimates.png"


def _prediction_plot(doc: dict[str, Any], out: pathlib.Path) -> pathlib.Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    keys = list(doc["prediction"])
    x = np.arange(len(keys))
    for off, (label, k) in enumerate((("BP on", "bp_on_m"), ("BP off", "bp_off_m"))):
        vals = np.array([doc["prediction"][h][k] for h in keys], dtype=float)
        err = np.abs(np.stack([vals[:, 0] - vals[:, 1], vals[:, 2] - vals[:, 0]]))
        ax.bar(x + 0.38 * off, vals[:, 0], 0.36, yerr=np.nan_to_num(err), capsize=3, label=label)
    ax.set_xticks(x + 0.19, [f"{k} ahead" for k in keys])
    ax.set_ylabel("mean |predicted - true position| [m]")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "prediction.png", dpi=110)
    plt.close(fig)
    return out / "prediction.png"


def _phi_plot(cases: Sequence[CaseDiagnostics], out: pathlib.Path) -> pathlib.Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    cav = np.array([p for c in cases for p in c.cav_phi]).reshape(-1, 2)
    if cav.size:
        ax.scatter(cav[:, 0], cav[:, 1], s=2, alpha=0.2, color="tab:blue", label="CAV")
    for c in cases:
        for h in c.humans:
            ax.plot(h.times_s, h.phi, color=COLOURS.get(h.true_type, "0.5"), lw=0.4, alpha=0.3)
    ax.set(xlabel="t [s]", ylabel="phi", title="Shapley weights over time (humans by type)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "phi.png", dpi=110)
    plt.close(fig)
    return out / "phi.png"


def write_diagnostics(doc: dict[str, Any], out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(diagnostics_markdown(doc))
    (out / "results.json").write_text(
        json.dumps({k: v for k, v in doc.items() if k != "cases"}, indent=2))  # fmt: skip
    on = [c for c in doc["cases"] if c.trial.option("use_bp")]
    return [out / "results.md", out / "results.json", _estimates_plot(on, out),
            _prediction_plot(doc, out), _phi_plot(on, out)]  # fmt: skip
