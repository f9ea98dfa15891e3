"""One closed-loop case drawn as the paper's figures are (``apg experiment replay``).

:func:`replay` runs a case exactly as the ablation does (``sample_scenario(seed,
penetration)``, drivers seeded by ``seed``, the solver on its iteration cap) and
:func:`draw` makes one PNG of it: the top-down trajectories over the intersection,
speed against time, and distance to the end of the junction box against time, one line
per vehicle, CAVs and each human type in their own colour and style.  Collisions are
marked where they happened.  ``replay.json`` beside it holds the run's measures.
"""

from __future__ import annotations

import json
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clients.drivers import DriverParams
from clients.scenario import Scenario, sample_scenario
from clients.world import RunResult, drivers_for, run_closed_loop
from solver.apg import APGPlanner
from solver.geometry import IntersectionMap, default_map
from solver.planning import METHODS, Planner, make_planner

__all__ = ["Replay", "draw", "replay", "summary"]

# colour and line style per kind of driver: CAVs solid, humans by type
STYLE: dict[str, tuple[str, str]] = {
    "cav": ("tab:blue", "-"),
    "chdv": ("tab:purple", "-."),
    "aggressive": ("tab:red", "--"),
    "normal": ("tab:orange", "--"),
    "conservative": ("tab:green", "--"),
}


@dataclass(frozen=True)
class Replay:
    imap: IntersectionMap
    scenario: Scenario
    result: RunResult
    planner: str  # one of solver.baselines.METHODS, or "none"
    human: DriverParams = field(default_factory=DriverParams)  # the human model's numbers


def replay(
    seed: int,
    penetration: float,
    *,
    planner: str = "apg",
    shapley: bool = True,
    bp: bool = True,
    imap: IntersectionMap | None = None,
    human: DriverParams | None = None,
) -> Replay:
    """Run case ``seed`` at ``penetration`` with the APG (``planner="apg"``, its updates
    switched by ``shapley`` and ``bp``), a baseline of the comparison (any other name of
    ``solver.baselines.METHODS``, as ``apg experiment compare`` runs it) or with no RSU
    at all (``"none"``); ``human``: the human model's numbers (default
    ``DriverParams()``, as the experiments run)."""
    if planner not in (*METHODS, "none"):
        raise ValueError(f"planner must be one of {', '.join(METHODS)} or 'none', not {planner!r}")
    imap = imap or default_map()
    scenario = sample_scenario(imap, seed, penetration=penetration)
    pl: Planner | None = None
    if planner == "apg":
        pl = APGPlanner(imap, use_shapley=shapley, use_bp=bp)
    elif planner != "none":
        pl = make_planner(planner, imap)
    result = run_closed_loop(imap, scenario, pl, drivers_for(scenario, seed, human=human))
    return Replay(imap, scenario, result, planner, human or DriverParams())


def _label(kind: str, driver_type: str | None) -> str:
    return "cav" if kind == "cav" else ("chdv" if kind == "chdv" else driver_type or "normal")


STANDING_MPS = 0.1  # below this a vehicle counts as standing


def _end_state(res: RunResult, k: int, stop_line_s: float, box_entry_s: float) -> dict[str, Any]:
    """Where vehicle ``k`` (not out of the box) was when the run ended: before its stop
    line, between the line and the box, or inside the box; its speed; and the time from
    which it stood still to the end (None: moving at the end)."""
    s, v = float(res.s_m[-1, k]), float(res.v_mps[-1, k])
    where = "in the box"
    if s < box_entry_s:
        where = "before the line" if s < stop_line_s else "at the box"
    moving = np.flatnonzero(res.v_mps[:, k] >= STANDING_MPS)
    since = None
    if v < STANDING_MPS:
        since = float(res.times[moving[-1] + 1]) if moving.size else float(res.times[0])
    return {"where": where, "to_stop_line_m": round(stop_line_s - s, 2),
            "v_mps": round(v, 2), "standing_since_s": since}  # fmt: skip


def summary(rep: Replay) -> dict[str, Any]:
    """The run's measures, per vehicle and overall (what ``replay.json`` holds)."""
    res, reach = rep.result, rep.human.ticket_reach_m
    vehicles: list[dict[str, Any]] = []
    for k, veh in enumerate(rep.scenario.vehicles):
        path = rep.imap.paths[veh.path_index]
        vehicles.append(
            {
                "vehicle_id": veh.vehicle_id,
                "kind": veh.kind,
                "driver_type": veh.driver_type,
                "route": f"{path.entry}-{path.exit}",
                "turn": path.turn,
                "box_exit_s": None if np.isnan(res.box_exit_s[k]) else float(res.box_exit_s[k]),
                "delay_s": None if np.isnan(res.delay_s[k]) else float(res.delay_s[k]),
            }
        )
        if np.isnan(res.box_exit_s[k]):  # still in: where it ended, and since when it stood
            vehicles[-1]["end"] = _end_state(res, k, path.stop_line_s, path.box_entry_s)
    pets = [e.pet_s for e in res.pet]
    ids = [v.vehicle_id for v in rep.scenario.vehicles]
    return {
        "seed": rep.scenario.seed,
        "planner": rep.planner,
        "ticket_reach_m": None if math.isinf(reach) else reach,  # None: anywhere
        "success": res.success,
        "collided": res.collided,
        "cleared": res.cleared,
        "time_s": res.time_s,
        "collisions": [{"a": ids[i], "b": ids[j], "t_s": t} for i, j, t in res.collisions],
        "mean_delay_s": None if np.isnan(res.mean_delay_s) else res.mean_delay_s,
        "min_pet_s": min(pets) if pets else None,
        "high_risk_pet": res.high_risk_share() if pets else None,
        "vehicles": vehicles,
    }


def draw(rep: Replay, out_png: str | pathlib.Path, title: str | None = None) -> pathlib.Path:
    """The three-panel figure of one run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    imap, res = rep.imap, rep.result
    fig = plt.figure(figsize=(13, 6.5))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1.0))
    top = fig.add_subplot(grid[:, 0])
    speed = fig.add_subplot(grid[0, 1])
    dist = fig.add_subplot(grid[1, 1], sharex=speed)

    # the roads: every path's centre line in grey, the junction box, the stop lines
    reach = imap.cooperation_radius_m
    for path in imap.paths:
        top.plot(path.xy[:, 0], path.xy[:, 1], color="0.88", lw=0.8, zorder=0)
    b = imap.box_half_m
    top.plot([-b, b, b, -b, -b], [-b, -b, b, b, -b], color="0.6", lw=1, zorder=1)
    for path in imap.paths:  # stop lines, across the lane
        x, y, h = path.pose(np.array([path.stop_line_s]))
        dx, dy = -np.sin(h[0]) * 1.75, np.cos(h[0]) * 1.75
        top.plot([x[0] - dx, x[0] + dx], [y[0] - dy, y[0] + dy], color="0.5", lw=1.5, zorder=1)

    seen: set[str] = set()
    for k, veh in enumerate(rep.scenario.vehicles):
        tag = _label(veh.kind, veh.driver_type)
        colour, ls = STYLE[tag]
        path = imap.paths[veh.path_index]
        s = res.s_m[:, k]
        on = s <= path.length_m
        x, y, _ = path.pose(np.minimum(s[on], path.length_m))
        label = None if tag in seen else tag
        seen.add(tag)
        top.plot(x, y, ls, color=colour, lw=1.6, label=label, zorder=2)
        top.plot(x[:1], y[:1], "o", color=colour, ms=4, zorder=3)
        top.annotate(veh.vehicle_id, (x[0], y[0]), fontsize=7, xytext=(3, 3),
                     textcoords="offset points")  # fmt: skip
        speed.plot(res.times, res.v_mps[:, k], ls, color=colour, lw=1.2)
        to_go = np.maximum(path.box_exit_s - s, 0.0)
        dist.plot(res.times, to_go, ls, color=colour, lw=1.2)
    for i, j, t in res.collisions:
        step = int(np.argmin(np.abs(res.times - t)))
        for k in (i, j):
            path = imap.paths[rep.scenario.vehicles[k].path_index]
            x, y, _ = path.pose(np.array([res.s_m[step, k]]))
            top.plot(x, y, "kx", ms=10, mew=2, zorder=4)
        speed.axvline(t, color="k", lw=0.8, ls=":")
    top.set(xlim=(-reach, reach), ylim=(-reach, reach), aspect="equal",
            xlabel="x [m] (east)", ylabel="y [m] (north)")  # fmt: skip
    top.legend(fontsize=8, loc="lower left")
    speed.set(ylabel="speed [m/s]")
    dist.set(xlabel="time [s]", ylabel="distance to the box exit [m]")
    speed.grid(alpha=0.3)
    dist.grid(alpha=0.3)
    verdict = "success" if res.success else ("collision" if res.collided else "did not clear")
    fig.suptitle(title or f"case {rep.scenario.seed}, planner {rep.planner}: {verdict}")
    fig.tight_layout()
    out = pathlib.Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_replay(rep: Replay, out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """``replay.png`` and ``replay.json`` into ``out_dir``."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    png = draw(rep, out / "replay.png")
    doc = out / "replay.json"
    doc.write_text(json.dumps(summary(rep), indent=2))
    return [png, doc]
