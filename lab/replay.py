"""One closed-loop case drawn as the paper's figures are (``apg experiment replay``).

:func:`lab.trial.replay` runs a case exactly as the experiments do and :func:`draw`
makes one PNG of it: the top-down trajectories over the intersection, speed against
time, and distance to the end of the junction box against time, one line per vehicle,
CAVs and each human type in their own colour and style.  Collisions are marked where
they happened.  ``replay.json`` beside it holds the run's measures (:func:`summary`).
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

import numpy as np

from clients.world import RunResult
from lab.report import pyplot
from lab.trial import Replay, replay
from solver.geometry import IntersectionMap

__all__ = ["Replay", "draw", "draw_roads", "replay", "summary", "write_replay"]

# colour and line style per kind of driver: CAVs solid, humans by type
STYLE: dict[str, tuple[str, str]] = {
    "cav": ("tab:blue", "-"),
    "chdv": ("tab:purple", "-."),
    "aggressive": ("tab:red", "--"),
    "normal": ("tab:orange", "--"),
    "conservative": ("tab:green", "--"),
}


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
        "rsu_ticks": res.rsu_ticks,  # ticks the RSU advised anyone on
        "fallback_ticks": res.fallback_ticks,  # of those, refused plans: the braking fallback
        "min_pet_s": min(pets) if pets else None,
        "high_risk_pet": res.high_risk_share() if pets else None,
        "vehicles": vehicles,
    }


def draw_roads(top: Any, imap: IntersectionMap) -> None:
    """Every path's centre line in grey, the junction box, the stop lines."""
    for path in imap.paths:
        top.plot(path.xy[:, 0], path.xy[:, 1], color="0.88", lw=0.8, zorder=0)
    b = imap.box_half_m
    top.plot([-b, b, b, -b, -b], [-b, -b, b, b, -b], color="0.6", lw=1, zorder=1)
    for path in imap.paths:  # stop lines, across the lane
        x, y, h = path.pose(np.array([path.stop_line_s]))
        dx, dy = -np.sin(h[0]) * 1.75, np.cos(h[0]) * 1.75
        top.plot([x[0] - dx, x[0] + dx], [y[0] - dy, y[0] + dy], color="0.5", lw=1.5, zorder=1)


def _draw_vehicles(rep: Replay, top: Any, speed: Any, dist: Any) -> None:
    """Each vehicle's trajectory, speed and distance to the box exit, in its style."""
    res, seen = rep.result, set[str]()
    for k, veh in enumerate(rep.scenario.vehicles):
        tag = _label(veh.kind, veh.driver_type)
        colour, ls = STYLE[tag]
        path = rep.imap.paths[veh.path_index]
        s = res.s_m[:, k]
        x, y, _ = path.pose(np.minimum(s[s <= path.length_m], path.length_m))
        top.plot(x, y, ls, color=colour, lw=1.6, label=None if tag in seen else tag, zorder=2)
        seen.add(tag)
        top.plot(x[:1], y[:1], "o", color=colour, ms=4, zorder=3)
        top.annotate(veh.vehicle_id, (x[0], y[0]), fontsize=7, xytext=(3, 3),
                     textcoords="offset points")  # fmt: skip
        speed.plot(res.times, res.v_mps[:, k], ls, color=colour, lw=1.2)
        dist.plot(res.times, np.maximum(path.box_exit_s - s, 0.0), ls, color=colour, lw=1.2)


def _draw_collisions(rep: Replay, top: Any, speed: Any) -> None:
    res = rep.result
    for i, j, t in res.collisions:
        step = int(np.argmin(np.abs(res.times - t)))
        for k in (i, j):
            path = rep.imap.paths[rep.scenario.vehicles[k].path_index]
            x, y, _ = path.pose(np.array([res.s_m[step, k]]))
            top.plot(x, y, "kx", ms=10, mew=2, zorder=4)
        speed.axvline(t, color="k", lw=0.8, ls=":")


def draw(rep: Replay, out_png: str | pathlib.Path, title: str | None = None) -> pathlib.Path:
    """The three-panel figure of one run."""
    plt = pyplot()
    fig = plt.figure(figsize=(13, 6.5))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1.0))
    top = fig.add_subplot(grid[:, 0])
    speed = fig.add_subplot(grid[0, 1])
    dist = fig.add_subplot(grid[1, 1], sharex=speed)
    draw_roads(top, rep.imap)
    _draw_vehicles(rep, top, speed, dist)
    _draw_collisions(rep, top, speed)
    reach = rep.imap.cooperation_radius_m
    top.set(xlim=(-reach, reach), ylim=(-reach, reach), aspect="equal",
            xlabel="x [m] (east)", ylabel="y [m] (north)")  # fmt: skip
    top.legend(fontsize=8, loc="lower left")
    speed.set(ylabel="speed [m/s]")
    dist.set(xlabel="time [s]", ylabel="distance to the box exit [m]")
    speed.grid(alpha=0.3)
    dist.grid(alpha=0.3)
    res = rep.result
    verdict = "success" if res.success else ("collision" if res.collided else "did not clear")
    fig.suptitle(title or f"case {rep.scenario.seed}, planner {rep.planner}: {verdict}")
    fig.tight_layout()
    out = pathlib.Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_recording(rep: Replay, path: str | pathlib.Path, every_s: float = 0.1) -> pathlib.Path:
    """The run as a recording the operator's page replays (``apg-recording/1``, the
    format ``apg rsu --record`` writes: :mod:`service.recorder`): a frame every
    ``every_s`` of each vehicle on the map, where it is and how fast; no plans (the
    simulator keeps none)."""
    from service.recorder import FORMAT

    res, imap = rep.result, rep.imap
    out = pathlib.Path(path)
    lengths = [imap.paths[v.path_index].length_m for v in rep.scenario.vehicles]
    dt = float(np.median(np.diff(res.times))) if len(res.times) > 1 else every_s
    step = max(round(every_s / dt), 1)
    with out.open("w", encoding="utf-8") as f:
        f.write(json.dumps({"format": FORMAT, "source": "apg experiment replay",
                            "rsu_id": f"case {rep.scenario.seed} ({rep.planner})",
                            "intersection": imap.to_dict()}) + "\n")  # fmt: skip
        for k in range(0, len(res.times), step):
            vehicles = []
            for i, veh in enumerate(rep.scenario.vehicles):
                s = float(res.s_m[k, i])
                if math.isnan(s):
                    continue  # not on the map yet
                vehicles.append({"vehicle_id": veh.vehicle_id, "kind": veh.kind,
                                 "path_index": veh.path_index, "s_m": round(s, 3),
                                 "v_mps": round(float(res.v_mps[k, i]), 3),
                                 "exited": s >= lengths[i], "stale": False})  # fmt: skip
            f.write(json.dumps({"t": float(res.times[k]), "vehicles": vehicles,
                                "plan": None}) + "\n")  # fmt: skip
    return out


def write_replay(rep: Replay, out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """``replay.png`` and ``replay.json`` into ``out_dir``."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    png = draw(rep, out / "replay.png")
    doc = out / "replay.json"
    doc.write_text(json.dumps(summary(rep), indent=2))
    return [png, doc]
