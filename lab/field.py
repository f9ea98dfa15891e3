"""The paper's field tests (section 5.4, "Real-World Field Test") in the closed-loop
simulator: a scenario file run with each planner (``apg field``).

Per planner, one run of the file as written (the file's seed; every connected human
with the file's compliance), drawn as the paper draws its field tests
(:func:`draw_run`: the paths over the intersection, each vehicle's speed and its
distance to its stop line against time, and the order in which they entered the
junction box), with each vehicle's stop-line, box-entry and box-exit times
(:func:`timeline`).  Then ``seeds`` runs per planner with the drivers' noise of seeds
``seed .. seed + seeds - 1`` — for a scenario with connected humans at each compliance
of the sweep, every connected human deciding once per run whether it follows its
advice (:class:`clients.drivers.ConnectedHdvDriver` ``per_run``) — and their success,
collision and mean delay (:func:`cells`), plotted against the compliance.  The
scenarios and what came out: docs/simulator.md, "The paper's field-test scenarios".
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from clients.drivers import ConnectedHdvDriver
from clients.humans import population
from clients.scenario import Scenario
from clients.world import crossing_time, drivers_for, run_closed_loop
from lab.replay import draw_roads
from lab.report import pct, pyplot, table
from lab.stats import wilson
from lab.trial import NO_RSU, Replay, map_cases
from solver.geometry import default_map
from solver.planning import METHODS, make_planner

__all__ = [
    "COMPLIANCES",
    "FieldCase",
    "FieldRun",
    "cells",
    "draw_run",
    "field",
    "field_markdown",
    "has_connected",
    "outcome",
    "run_case",
    "timeline",
    "with_compliance",
    "write_field",
]

COMPLIANCES = (0.0, 0.25, 0.5, 0.75, 1.0)  # the sweep's default
PLANNERS = (*METHODS, NO_RSU)
LINE = {"cav": "-", "hdv": "--", "chdv": "-."}  # line style per kind of vehicle


@dataclass(frozen=True)
class FieldCase:
    """One run: the scenario (on the default map), the planner (one of
    ``solver.planning.METHODS``, or ``"none"``: no RSU), the seed of the drivers' noise,
    every connected human's compliance (None: each one's in the file, else 0.7), and the
    human population whose rules the humans drive by (:mod:`clients.humans`; the file's
    types are kept: a population's type mix is not applied to a hand-made scenario)."""

    scenario: Scenario
    planner: str
    seed: int
    compliance: float | None = None
    humans: str = "lawful"

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {', '.join(PLANNERS)}")
        population(self.humans)  # an unknown name fails here, not in a worker


@dataclass(frozen=True)
class FieldRun:
    """A run with its traces, and what each connected human decided (follows or not)."""

    case: FieldCase
    replay: Replay
    follows: dict[str, bool]


def has_connected(scenario: Scenario) -> bool:
    return any(v.kind == "chdv" for v in scenario.vehicles)


def with_compliance(scenario: Scenario, compliance: float | None) -> Scenario:
    """``scenario`` with every connected human's compliance set (None: as it is)."""
    if compliance is None:
        return scenario
    vehicles = tuple(
        dataclasses.replace(v, compliance=compliance) if v.kind == "chdv" else v
        for v in scenario.vehicles
    )
    return dataclasses.replace(scenario, vehicles=vehicles)


def run_case(case: FieldCase) -> FieldRun:
    """Run ``case`` in the closed loop (:func:`clients.world.run_closed_loop`)."""
    imap = default_map()
    scenario = with_compliance(case.scenario, case.compliance)
    drivers = drivers_for(scenario, case.seed, compliance_per_run=True,
                          humans=population(case.humans))  # fmt: skip
    planner = None if case.planner == NO_RSU else make_planner(case.planner, imap)
    result = run_closed_loop(imap, scenario, planner, drivers)
    pairs = zip(scenario.vehicles, drivers, strict=True)
    follows = {v.vehicle_id: bool(d.follows) for v, d in pairs if isinstance(d, ConnectedHdvDriver)}
    return FieldRun(case, Replay(imap, scenario, result, case.planner), follows)


def _num(x: float) -> float | None:
    """A number for JSON: NaN is None."""
    return None if math.isnan(x) else round(float(x), 3)


def outcome(run: FieldRun) -> dict[str, Any]:
    """What the sweep keeps of a run."""
    res = run.replay.result
    followed = list(run.follows.values())
    return {
        "planner": run.case.planner,
        "compliance": run.case.compliance,
        "seed": run.case.seed,
        "success": res.success,
        "collided": res.collided,
        "cleared": res.cleared,
        "mean_delay_s": _num(res.mean_delay_s),
        "followed": float(np.mean(followed)) if followed else None,
    }


def _outcome_of(case: FieldCase) -> dict[str, Any]:
    """A worker's unit of work (a module-level function: it pickles)."""
    return outcome(run_case(case))


def _collision(ids: Sequence[str], c: tuple[int, int, float]) -> dict[str, Any]:
    return {"a": ids[c[0]], "b": ids[c[1]], "t_s": round(c[2], 3)}


def timeline(run: FieldRun) -> dict[str, Any]:
    """Each vehicle's times [s] at its stop line, into and out of the junction box (None:
    never), its delay, and the order in which they entered the box; the run's measures."""
    rep = run.replay
    res, ids = rep.result, [v.vehicle_id for v in rep.scenario.vehicles]
    vehicles, entry = [], []
    for k, veh in enumerate(rep.scenario.vehicles):
        path = rep.imap.paths[veh.path_index]
        s = res.s_m[:, k]
        t_in = crossing_time(res.times, s, path.box_entry_s)
        entry.append(t_in)
        row: dict[str, Any] = {
            "vehicle_id": veh.vehicle_id,
            "kind": veh.kind,
            "driver_type": veh.driver_type,
            "route": f"{path.entry}-{path.exit}",
            "turn": path.turn,
            "start_to_stop_line_m": round(path.stop_line_s - veh.s_m, 2),
            "start_v_mps": veh.v_mps,
            "stop_line_s": _num(crossing_time(res.times, s, path.stop_line_s)),
            "box_entry_s": _num(t_in),
            "box_exit_s": _num(res.box_exit_s[k]),
            "delay_s": _num(res.delay_s[k]),
        }
        if veh.vehicle_id in run.follows:
            row["compliance"] = veh.compliance
            row["follows"] = run.follows[veh.vehicle_id]
        vehicles.append(row)
    entered = sorted((t, k) for k, t in enumerate(entry) if not math.isnan(t))
    pets = [e.pet_s for e in res.pet]
    return {
        "planner": run.case.planner,
        "seed": run.case.seed,
        "success": res.success,
        "collided": res.collided,
        "cleared": res.cleared,
        "time_s": round(res.time_s, 3),
        "collisions": [_collision(ids, c) for c in res.collisions],
        "mean_delay_s": _num(res.mean_delay_s),
        "min_pet_s": _num(min(pets)) if pets else None,
        "order": [ids[k] for _, k in entered],
        "never_entered": [ids[k] for k, t in enumerate(entry) if math.isnan(t)],
        "vehicles": vehicles,
    }


def cells(outcomes: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per planner and compliance (in the order first met): runs, success (with its
    Wilson 95 % interval), collision, stall (not cleared, no collision), mean delay over
    the runs that cleared, and the share of connected humans that followed."""
    keys = list(dict.fromkeys((o["planner"], o["compliance"]) for o in outcomes))
    out = []
    for planner, compliance in keys:
        mine = [o for o in outcomes if (o["planner"], o["compliance"]) == (planner, compliance)]
        n, ok = len(mine), sum(o["success"] for o in mine)
        delays = [o["mean_delay_s"] for o in mine if o["cleared"]]
        followed = [o["followed"] for o in mine if o["followed"] is not None]
        low, high = wilson(ok, n)
        out.append({
            "planner": planner,
            "compliance": compliance,
            "runs": n,
            "success": ok / n,
            "success_ci95": [round(low, 3), round(high, 3)],
            "collision": float(np.mean([o["collided"] for o in mine])),
            "stall": float(np.mean([not o["cleared"] and not o["collided"] for o in mine])),
            "mean_delay_s": _num(float(np.mean(delays))) if delays else None,
            "followed": float(np.mean(followed)) if followed else None,
        })  # fmt: skip
    return out


def field(
    scenario: Scenario,
    planners: Sequence[str],
    *,
    seeds: int,
    compliances: Sequence[float] = COMPLIANCES,
    workers: int = 1,
    progress: Callable[[], None] | None = None,
    humans: str = "lawful",
    **header: Any,
) -> tuple[dict[str, Any], list[FieldRun]]:
    """The document ``field.json`` holds (``header`` first) and the one run of the file
    as written per planner (to draw).  ``compliances`` are swept only when the scenario
    has a connected human."""
    unknown = [p for p in planners if p not in PLANNERS]
    if unknown or not planners:
        raise ValueError(f"planners must be some of {', '.join(PLANNERS)}, not {unknown}")
    if seeds < 1:
        raise ValueError("seeds must be at least 1")
    sweep: Sequence[float | None] = list(compliances) if has_connected(scenario) else [None]
    if any(p is not None and not 0.0 <= p <= 1.0 for p in sweep) or not sweep:
        raise ValueError("compliances lie in [0, 1]")
    runs = []
    for planner in planners:
        runs.append(run_case(FieldCase(scenario, planner, scenario.seed, humans=humans)))
        if progress is not None:
            progress()
    cases = [FieldCase(scenario, planner, scenario.seed + i, p, humans)
             for planner in planners for p in sweep for i in range(seeds)]  # fmt: skip
    outcomes = map_cases(_outcome_of, cases, workers, progress)
    doc = {
        **header,
        "humans": humans,
        "planners": list(planners),
        "seeds": list(range(scenario.seed, scenario.seed + seeds)),
        "compliances": None if sweep == [None] else list(sweep),
        "runs": {run.case.planner: timeline(run) for run in runs},
        "cells": cells(outcomes),
        "cases": outcomes,
    }
    return doc, runs


def _verdict(t: dict[str, Any]) -> str:
    if t["collided"]:
        return "collision " + ", ".join(f"{c['a']}-{c['b']} at {c['t_s']:.1f} s"
                                        for c in t["collisions"])  # fmt: skip
    if not t["cleared"]:
        left = [v["vehicle_id"] for v in t["vehicles"] if v["box_exit_s"] is None]
        return f"did not clear in 40 s ({', '.join(left)} still in)"
    return "success"


def _delay(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def field_markdown(doc: dict[str, Any]) -> str:
    """``results.md``: the scenario, the command, the one run per planner and the runs
    over seeds (and compliance)."""
    name = doc.get("name", "field test")
    lines = [f"# {name}", ""]
    for paragraph in doc.get("description", []):
        lines += [paragraph, ""]
    if doc.get("command"):
        lines += [f"Written by `{doc['command']}`.", ""]
    if doc.get("humans", "lawful") != "lawful":
        lines += [f"Human population: {doc['humans']} (its rules; the file's driver types).", ""]
    lines += [f"One run of the file as written (drivers' seed {doc['seeds'][0]}): "
              "order of entry into the junction box, last vehicle out of the box, mean "
              "delay, smallest PET; figures `<planner>.png`.", ""]  # fmt: skip
    rows = []
    for planner, t in doc["runs"].items():
        order = ", ".join(t["order"]) + (
            f" (never entered: {', '.join(t['never_entered'])})" if t["never_entered"] else ""
        )
        follows = [f"{v['vehicle_id']} {'follows' if v['follows'] else 'ignores'}"
                   for v in t["vehicles"] if "follows" in v]  # fmt: skip
        rows.append([planner, _verdict(t), order, ", ".join(follows) or "-",
                     f"{t['time_s']:.1f}", _delay(t["mean_delay_s"]),
                     _delay(t["min_pet_s"])])  # fmt: skip
    head = ["planner", "outcome", "order into the box", "connected humans", "last out [s]",
            "mean delay [s]", "min PET [s]"]  # fmt: skip
    lines += [*table(head, 4, rows), ""]
    seeds = doc["seeds"]
    sweep = "" if doc["compliances"] is None else " at each compliance"
    lines += [f"{len(seeds)} runs per planner{sweep} (drivers' seeds {seeds[0]}-{seeds[-1]}): "
              "success with its Wilson 95 % interval, collision, stall (not cleared in 40 s, "
              "no collision), mean delay over the runs that cleared"
              + ("" if doc["compliances"] is None else ", share of runs whose connected "
                 "humans followed every advisory (decided once per run); figure "
                 "`compliance.png`") + ".", ""]  # fmt: skip
    body = []
    for c in doc["cells"]:
        lo, hi = c["success_ci95"]
        body.append([c["planner"], "-" if c["compliance"] is None else f"{c['compliance']:g}",
                     str(c["runs"]), f"{pct(c['success'])} ({pct(lo)}-{pct(hi)})",
                     pct(c["collision"]), pct(c["stall"]), _delay(c["mean_delay_s"]),
                     "-" if c["followed"] is None else pct(c["followed"])])  # fmt: skip
    head = ["planner", "compliance", "runs", "success (95 % CI)", "collision", "stall",
            "mean delay [s]", "followed"]  # fmt: skip
    lines += table(head, 2, body)
    return "\n".join(lines) + "\n"


def _mark_collisions(run: FieldRun, top: Any, axes: Sequence[Any]) -> None:
    res, rep = run.replay.result, run.replay
    for i, j, t in res.collisions:
        step = int(np.argmin(np.abs(res.times - t)))
        for k in (i, j):
            path = rep.imap.paths[rep.scenario.vehicles[k].path_index]
            x, y, _ = path.pose(np.array([res.s_m[step, k]]))
            top.plot(x, y, "kx", ms=10, mew=2, zorder=4)
        for ax in axes:
            ax.axvline(t, color="k", lw=0.8, ls=":")


def _draw_order(run: FieldRun, t: dict[str, Any], ax: Any) -> None:
    """One bar per vehicle from its entry into the junction box to its exit, first in
    at the top; a vehicle still inside at the end hatched to the end of the run."""
    end = float(run.replay.result.times[-1])
    rows = {v["vehicle_id"]: (k, v) for k, v in enumerate(t["vehicles"])}
    names = t["order"] + t["never_entered"]
    for y, vid in enumerate(names):
        k, v = rows[vid]
        if v["box_entry_s"] is None:
            ax.text(0.5, y, "never entered the box", va="center", fontsize=8, color="0.4")
            continue
        out = v["box_exit_s"]
        ax.barh(y, (end if out is None else out) - v["box_entry_s"], left=v["box_entry_s"],
                color=f"C{k}", hatch="//" if out is None else None, alpha=0.8)  # fmt: skip
    ax.set_yticks(range(len(names)))
    labels = [f"{n + 1}. {vid}" if n < len(t["order"]) else vid for n, vid in enumerate(names)]
    ax.set_yticklabels(labels)
    ax.invert_yaxis()
    ax.set(xlabel="time [s]", title="order into the junction box (bar: inside it)")
    ax.grid(alpha=0.3, axis="x")


def draw_run(run: FieldRun, out_png: str | pathlib.Path, title: str | None = None) -> pathlib.Path:
    """The paper's kind of field-test figure of one run: paths, speed, distance to the
    stop line, order into the box; one colour per vehicle, line style by kind."""
    plt = pyplot()
    rep, res, t = run.replay, run.replay.result, timeline(run)
    fig, ((top, speed), (dist, order)) = plt.subplots(2, 2, figsize=(13, 9.5))
    draw_roads(top, rep.imap)
    for k, veh in enumerate(rep.scenario.vehicles):
        path, colour, ls = rep.imap.paths[veh.path_index], f"C{k}", LINE[veh.kind]
        what = veh.kind + (f", {veh.driver_type}" if veh.kind != "cav" else "")
        if veh.vehicle_id in run.follows:
            what += ", follows" if run.follows[veh.vehicle_id] else ", ignores advice"
        label = f"{veh.vehicle_id} ({what})"
        s = res.s_m[:, k]
        x, y, _ = path.pose(np.minimum(s, path.length_m))
        top.plot(x, y, ls, color=colour, lw=1.8, label=label, zorder=2)
        top.plot(x[:1], y[:1], "o", color=colour, ms=5, zorder=3)
        top.annotate(veh.vehicle_id, (x[0], y[0]), fontsize=7, xytext=(3, 3),
                     textcoords="offset points")  # fmt: skip
        speed.plot(res.times, res.v_mps[:, k], ls, color=colour, lw=1.3, label=veh.vehicle_id)
        dist.plot(res.times, path.stop_line_s - s, ls, color=colour, lw=1.3)
    into_box = {round(p.box_entry_s - p.stop_line_s, 6) for p in rep.imap.paths}
    dist.axhline(0.0, color="0.3", lw=0.8)
    for d in into_box:
        dist.axhline(-d, color="0.3", lw=0.8, ls=":")
    deepest = max(p.box_exit_s - p.stop_line_s for p in rep.imap.paths)
    dist.set_ylim(bottom=-deepest - 10)
    _mark_collisions(run, top, (speed, dist))
    reach = rep.imap.cooperation_radius_m
    top.set(xlim=(-reach, reach), ylim=(-reach, reach), aspect="equal",
            xlabel="x [m] (east)", ylabel="y [m] (north)")  # fmt: skip
    top.legend(fontsize=7, loc="lower left")
    speed.set(ylabel="speed [m/s]", xlabel="time [s]")
    speed.legend(fontsize=7, ncol=2)
    dist.set(xlabel="time [s]",
             ylabel="distance to the stop line [m]\n(0: the line, dotted: the box)")  # fmt: skip
    _draw_order(run, t, order)
    order.set_xlim(speed.get_xlim())
    for ax in (speed, dist):
        ax.grid(alpha=0.3)
    fig.suptitle(title or f"{run.case.planner}: {_verdict(t)}")
    fig.tight_layout()
    out = pathlib.Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _compliance_plot(doc: dict[str, Any], out: pathlib.Path) -> pathlib.Path:
    """Success (with its 95 % interval) and mean delay against the compliance, a line
    per planner."""
    plt = pyplot()
    fig, (ok_ax, delay_ax) = plt.subplots(1, 2, figsize=(11, 4.2))
    for n, planner in enumerate(doc["planners"]):
        mine = [c for c in doc["cells"] if c["planner"] == planner]
        p = np.array([c["compliance"] for c in mine])
        ok = np.array([c["success"] for c in mine])
        lo, hi = np.array([c["success_ci95"] for c in mine]).T
        style = "o-" if planner == "apg" else "s--"
        ok_ax.errorbar(p + 0.008 * n, ok, yerr=[ok - lo, hi - ok], fmt=style, capsize=3,
                       label=planner, color=f"C{n}")  # fmt: skip
        delay = [np.nan if c["mean_delay_s"] is None else c["mean_delay_s"] for c in mine]
        delay_ax.plot(p, delay, style, label=planner, color=f"C{n}")
    ok_ax.set(xlabel="compliance (probability a connected human follows every advisory)",
              ylabel="success rate", ylim=(-0.05, 1.05))  # fmt: skip
    delay_ax.set(xlabel="compliance", ylabel="mean delay of the runs that cleared [s]")
    for ax in (ok_ax, delay_ax):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{doc.get('name', 'field test')}: {len(doc['seeds'])} runs per point")
    fig.tight_layout()
    fig.savefig(out / "compliance.png", dpi=110)
    plt.close(fig)
    return out / "compliance.png"


def write_field(
    doc: dict[str, Any], runs: Sequence[FieldRun], out_dir: str | pathlib.Path
) -> list[pathlib.Path]:
    """``field.json``, ``results.md``, ``<planner>.png`` per planner and, with a
    compliance sweep, ``compliance.png`` into ``out_dir``."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "field.json", out / "results.md"]
    written[0].write_text(json.dumps(doc, indent=2) + "\n")
    written[1].write_text(field_markdown(doc))
    for run in runs:
        t = doc["runs"][run.case.planner]
        title = f"{doc.get('name', 'field test')}, planner {run.case.planner}: {_verdict(t)}"
        written.append(draw_run(run, out / f"{run.case.planner}.png", title))
    if doc["compliances"] is not None:
        written.append(_compliance_plot(doc, out))
    return written
