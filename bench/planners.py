"""``apg bench planners``: every method's tick time in the closed loop of the comparison.

Each method plans its own closed-loop runs of seeded cases (``sample_scenario(seed + c,
n, penetration)``, drivers seeded alike, as ``apg experiment compare`` runs them), and
every call of its ``plan`` is timed on the wall clock.  No deadline is passed, so the
figure is what the method takes when nothing cuts it short (the RSU gives the APG and
MCTS a deadline; the others ignore it).  The APG is the baseline of the same run.
Quote the medians and the share of ticks over the 100 ms period.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from clients.scenario import sample_scenario
from clients.world import drivers_for, run_closed_loop
from solver.geometry import default_map
from solver.planning import METHODS, Plan, Planner, VehicleSnapshot, make_planner

__all__ = ["bench_planners", "format_table", "plot_doc"]

PERIOD_MS = 100.0


class _Timed:
    """A planner whose every ``plan`` call is timed [ms]."""

    def __init__(self, inner: Planner) -> None:
        self.inner = inner
        self.ms: list[float] = []

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        t0 = time.perf_counter()
        plan = self.inner.plan(vehicles, t_s, deadline_s)
        self.ms.append(1e3 * (time.perf_counter() - t0))
        return plan

    def reset(self) -> None:
        self.inner.reset()


def bench_planners(
    methods: Sequence[str] = METHODS,
    vehicles: Sequence[int] = (8,),
    rates: Sequence[float] = (0.5, 1.0),
    cases: int = 10,
    seed: int = 0,
    progress: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Tick times per method and vehicle count, pooled over the rates and cases."""
    imap = default_map()
    rows: list[dict[str, Any]] = []
    for n in vehicles:
        for m in methods:
            ms: list[float] = []
            for rate in rates:
                for c in range(cases):
                    scenario = sample_scenario(imap, seed + c, n, penetration=rate)
                    timed = _Timed(make_planner(m, imap))
                    run_closed_loop(imap, scenario, timed, drivers_for(scenario, seed + c))
                    ms += timed.ms
                    if progress is not None:
                        progress()
            a = np.array(ms)
            rows.append(
                {
                    "method": m,
                    "vehicles": n,
                    "ticks": int(a.size),
                    "median_ms": float(np.median(a)),
                    "p90_ms": float(np.percentile(a, 90)),
                    "p99_ms": float(np.percentile(a, 99)),
                    "max_ms": float(a.max()),
                    "over_period": float(np.mean(a > PERIOD_MS)),
                    "ms": [round(x, 3) for x in ms],
                }
            )
    apg = {r["vehicles"]: r["median_ms"] for r in rows if r["method"] == "apg"}
    for r in rows:
        r["median_vs_apg"] = r["median_ms"] / apg[r["vehicles"]] if r["vehicles"] in apg else None
    return {"rates": list(rates), "cases": cases, "seed": seed, "rows": rows}


def format_table(doc: dict[str, Any]) -> str:
    lines = [
        "| method | vehicles | ticks | median ms | p90 ms | p99 ms | max ms | > 100 ms "
        "| median / APG's |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in doc["rows"]:
        ratio = "" if r["median_vs_apg"] is None else f"{r['median_vs_apg']:.2f}"
        lines.append(
            f"| {r['method']} | {r['vehicles']} | {r['ticks']} | {r['median_ms']:.1f} "
            f"| {r['p90_ms']:.1f} | {r['p99_ms']:.1f} | {r['max_ms']:.1f} "
            f"| {100 * r['over_period']:.1f}% | {ratio} |"
        )
    return "\n".join(lines) + "\n"


def plot_doc(doc: dict[str, Any], path: str) -> None:
    """Box plots of the tick times per method (log scale), the period marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = sorted({r["vehicles"] for r in doc["rows"]})
    fig, axes = plt.subplots(1, len(counts), figsize=(6 * len(counts), 4), squeeze=False)
    for ax, n in zip(axes[0], counts, strict=True):
        rows = [r for r in doc["rows"] if r["vehicles"] == n]
        ax.boxplot([r["ms"] for r in rows], whis=(1, 99), showfliers=False)
        ax.set_xticks(range(1, len(rows) + 1), [r["method"] for r in rows])
        ax.axhline(PERIOD_MS, color="k", ls="--", lw=1, label="100 ms tick")
        ax.set(yscale="log", ylabel="plan() wall time [ms]",
               title=f"{n} vehicles, closed loop (whiskers p1-p99)")  # fmt: skip
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
