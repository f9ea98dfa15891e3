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
