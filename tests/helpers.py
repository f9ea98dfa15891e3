"""Small builders shared by the solver tests."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from solver.geometry import IntersectionMap
from solver.planning import Plan, VehicleSnapshot
from solver.problem import Params, Problem, build_problem


def random_problem(
    imap: IntersectionMap,
    rng: np.random.Generator,
    n: int,
    *,
    near: bool = True,
    equal_weights: bool = True,
    prune: bool = False,
    params: Params | None = None,
) -> Problem:
    """N vehicles on random routes; with ``near`` they start close enough to the box
    that conflict and follow rows exist."""
    paths = rng.integers(0, len(imap.paths), n)
    box = np.array([imap.paths[p].box_entry_s for p in paths])
    s0 = box - (rng.uniform(-5.0, 25.0, n) if near else rng.uniform(30.0, 50.0, n))
    v0 = rng.uniform(2.0, 10.0, n)
    kw: dict[str, np.ndarray] = {}
    if not equal_weights:
        kw = {
            "phi": rng.uniform(0.2, 2.0, n),
            "alpha": rng.uniform(0.5, 3.0, (n, 3)) * [1.0, 1.0, 0.05],
            "beta": rng.uniform(3.0, 20.0, n),
        }
    a_prev = rng.uniform(-2.0, 2.0, n)
    return build_problem(imap, paths, s0, v0, a_prev, prune=prune, params=params, **kw)


def random_case(
    imap: IntersectionMap, seed: int, n: int, a_range: tuple[float, float] = (-4.0, 2.0)
) -> tuple[Problem, np.ndarray, np.random.Generator]:
    """A seeded random problem near the box and random accelerations for it."""
    rng = np.random.default_rng(seed)
    pr = random_problem(imap, rng, n)
    return pr, rng.uniform(*a_range, (n, pr.horizon.steps)), rng


def central_diff(
    fn: Callable[[np.ndarray], np.ndarray | float],
    x: np.ndarray,
    columns: Iterable[int] | None = None,
    h: float = 1e-6,
) -> np.ndarray:
    """Central finite differences of ``fn`` at the flat ``x``: one column per variable
    (of ``columns``, default all), shape (len(fn(x)), len(columns))."""
    x = np.asarray(x, dtype=float).ravel()
    cols = list(range(x.size)) if columns is None else list(columns)
    out = []
    for k in cols:
        e = np.zeros(x.size)
        e[k] = h
        out.append((np.atleast_1d(fn(x + e)) - np.atleast_1d(fn(x - e))) / (2 * h))
    return np.stack(out, axis=1)


class SlowPlanner:
    """The APG planner held back ``delay_s`` per solve: a planner over its budget."""

    def __init__(self, imap: IntersectionMap, delay_s: float) -> None:
        from solver.apg import APGPlanner

        self.inner = APGPlanner(imap)
        self.delay_s = delay_s

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        time.sleep(self.delay_s)  # the deadline ignored: a planner that cannot stop early
        return self.inner.plan(vehicles, t_s)

    def reset(self) -> None:
        self.inner.reset()


class LatePlanner:
    """The APG planner that, like one held back by the OS, comes back ``late_s`` after the
    deadline it was given (and records the deadlines)."""

    def __init__(self, imap: IntersectionMap, late_s: float) -> None:
        from solver.apg import APGPlanner

        self.inner = APGPlanner(imap)
        self.late_s = late_s
        self.deadlines: list[float | None] = []

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        self.deadlines.append(deadline_s)
        plan = self.inner.plan(vehicles, t_s, deadline_s)
        if deadline_s is not None:
            time.sleep(max(deadline_s + self.late_s - time.monotonic(), 0.0))
        return plan

    def reset(self) -> None:
        self.inner.reset()


def case_18_stall(imap: IntersectionMap) -> list[VehicleSnapshot]:
    """Case 18 of the stress cell ``paper`` at 87.5 %, 9 s in: four CAVs crawl in the
    box, each held by its constraints with another (W->E twice, S->W left, E->S left)."""
    rows = [("v0", imap.route_index("W", "E", 1), 91.18, 0.20),
            ("v3", imap.route_index("S", "W"), 71.01, 0.19),
            ("v4", imap.route_index("W", "E", 0), 81.16, 0.42),
            ("v5", imap.route_index("E", "S"), 87.79, 0.60)]  # fmt: skip
    return [VehicleSnapshot(vid, "cav", p, s, v, 0.0) for vid, p, s, v in rows]


def case_35_break(imap: IntersectionMap) -> tuple[list[VehicleSnapshot], tuple[float, ...]]:
    """The soak's case 35 (16 CAVs, ``sample_scenario`` seed 35) 10 s in, under perfect
    sensing, with how long [s] each vehicle has crawled: v4 (S->N, lane 1) has crawled at
    its stop line for 3.1 s, while v6 (W->E, lane 1), inside the box and moving at 2 m/s,
    is committed to a zone and will cross v4's path.  Releasing v4 here drove the two
    into each other at t = 15 s."""
    rows = [("v0", ("N", "E", 0), 69.774, 0.549, 3.7), ("v1", ("E", "S", 0), 71.381, 2.250, 0.0),
            ("v2", ("S", "N", 0), 76.918, 0.001, 4.2), ("v3", ("N", "S", 0), 62.997, 0.387, 3.5),
            ("v4", ("S", "N", 1), 75.482, 0.050, 3.1), ("v5", ("W", "N", 0), 128.669, 10.0, 0.0),
            ("v6", ("W", "E", 1), 86.237, 1.985, 0.0), ("v7", ("S", "E", 1), 69.402, 0.034, 2.6),
            ("v8", ("E", "W", 0), 78.629, 1.602, 0.0), ("v9", ("E", "W", 1), 72.109, 1.654, 0.0),
            ("v10", ("W", "S", 1), 73.632, 0.457, 1.4), ("v11", ("N", "W", 1), 135.811, 10.0, 0.0),
            ("v12", ("E", "W", 1), 78.715, 1.572, 0.0), ("v13", ("N", "S", 1), 80.631, 2.683, 0.0),
            ("v14", ("W", "N", 0), 110.448, 9.520, 0.0),
            ("v15", ("S", "N", 0), 70.917, 0.001, 3.3)]  # fmt: skip
    snap = [VehicleSnapshot(vid, "cav", imap.route_index(*route), s, v, 0.0)
            for vid, route, s, v, _ in rows]  # fmt: skip
    return snap, tuple(c for *_, c in rows)


def case_14_guard(imap: IntersectionMap) -> list[VehicleSnapshot]:
    """SUMO's case 14 (``sample_scenario`` seed 14, half CAVs) 4.8 s in, in real time
    against ``apg rsu`` (``apg sumo --record``): CAV v4 (W->N) and human v3 (S->N, lane
    0), 7 m and 5 m from the box at 6.6 and 5.6 m/s, head for the same exit lane.  The
    plan sent v4 in first; v3, with the right of way by SUMO's rule, pulled away, and
    the two met in the exit lane at 7.8 s, each at 9 m/s."""
    rows = [("v0", "cav", ("N", "S", 1), 71.66, 5.01, -4.0),
            ("v1", "cav", ("W", "N", 0), 64.42, 7.14, 0.63),
            ("v2", "hdv", ("N", "S", 1), 56.33, 6.7, -3.22),
            ("v3", "hdv", ("S", "N", 0), 79.65, 5.63, -4.5),
            ("v4", "cav", ("W", "N", 0), 78.29, 6.6, 2.0),
            ("v5", "hdv", ("S", "E", 1), 77.15, 10.04, -4.5),
            ("v6", "cav", ("S", "N", 0), 59.7, 7.18, -1.56),
            ("v7", "hdv", ("E", "N", 1), 83.46, 6.7, -4.5)]  # fmt: skip
    return [VehicleSnapshot(vid, kind, imap.route_index(*route), s, v, a)
            for vid, kind, route, s, v, a in rows]  # fmt: skip


class HangingFactory:
    """Builds (in the worker) an APG planner whose solve never returns while a vehicle
    called ``hang`` is in it: a hung worker, picklable for the spawn."""

    def __call__(self) -> Any:
        from solver.apg import APGPlanner
        from solver.geometry import default_map

        inner = APGPlanner(default_map())

        class Hanging:
            map = inner.map

            def plan(self, vehicles: Sequence[VehicleSnapshot], t_s: float,
                     deadline_s: float | None = None) -> Plan:  # fmt: skip
                while any(v.vehicle_id == "hang" for v in vehicles):
                    time.sleep(1.0)  # a solve that never ends, until the worker is killed
                return inner.plan(vehicles, t_s, deadline_s)

            def reset(self) -> None:
                inner.reset()

        return Hanging()
