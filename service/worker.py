"""Where the planner runs: in a worker process of its own, or in a thread.

The RSU's event loop decodes and map-matches every state it receives; the planner is
CPU-bound Python around compiled kernels.  In one process they would share the GIL,
slowing both the solves and the reception of states, so :class:`ProcessSolver` (the
default of ``apg rsu``) gives the planner a process and a core of its own: the
snapshot goes over and the plan comes back pickled, and the worker keeps the planner,
with its warm starts, for the life of the RSU.  What it costs and what it saved:
``docs/performance.md``, "The planner in its own process".

:class:`ThreadSolver` runs a given planner object in one thread of this process: for
a planner built in code (tests, embedding), which need not be picklable.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Protocol

from solver.apg import APGPlanner
from solver.geometry import IntersectionMap, default_map, load_map
from solver.planning import Plan, Planner, VehicleSnapshot

__all__ = ["PlannerFactory", "ProcessSolver", "Solver", "ThreadSolver", "warm_up"]


class Solver(Protocol):
    def submit(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Future[Plan]:
        """Start a solve; ``deadline_s`` (``time.monotonic()``, the same clock in every
        process of the machine) is when the plan must be back."""
        ...

    def prepare(self) -> float:
        """Make the next solve a normal one (start the worker, compile); seconds taken."""
        ...

    def close(self) -> None: ...


class ThreadSolver:
    """``planner.plan`` in one worker thread (one solve at a time)."""

    def __init__(self, planner: Planner) -> None:
        self.planner = planner
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="apg-solve")

    def submit(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Future[Plan]:
        return self._pool.submit(self.planner.plan, list(vehicles), t_s, deadline_s)

    def prepare(self) -> float:
        return 0.0

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


# --- the worker process's side ------------------------------------------------------
_PLANNER: Planner | None = None
_FACTORY: Callable[[], Planner] | None = None


def _init(factory: Callable[[], Planner]) -> None:
    global _PLANNER, _FACTORY
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    _FACTORY = factory
    _PLANNER = factory()


def _plan(vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None) -> Plan:
    assert _PLANNER is not None, "the worker was not initialised"
    return _PLANNER.plan(vehicles, t_s, deadline_s)


def warm_up(imap: IntersectionMap, throwaway: Planner | None = None) -> float:
    """Compile a planner's kernels (from numba's cache when there is one) with one
    solve of a throwaway planner (``throwaway``, else an APG planner) on two crossing
    vehicles, so that the first real tick is not a compile of seconds and the real
    planner's memory stays clean.  Returns the time it took [s]."""
    t0 = time.perf_counter()
    planner = APGPlanner(imap) if throwaway is None else throwaway
    a, b = imap.route_index("S", "N"), imap.route_index("W", "E")
    planner.plan([VehicleSnapshot("warm-a", "cav", a, 50.0, 8.0),
                  VehicleSnapshot("warm-b", "hdv", b, 50.0, 8.0)], 0.0)  # fmt: skip
    return time.perf_counter() - t0


def _warm() -> float:
    """Warm up on a second planner from the same factory: a baseline's own kernels
    (MAPF's, say) are not the APG's."""
    assert _PLANNER is not None and _FACTORY is not None
    imap = getattr(_PLANNER, "map", None) or default_map()
    return warm_up(imap, _FACTORY())


class PlannerFactory:
    """Builds the planner called ``name`` in the worker (picklable: a name and a path)."""

    def __init__(self, name: str, map_path: str | None) -> None:
        self.name = name
        self.map_path = map_path

    def __call__(self) -> Planner:
        from solver.planning import make_planner

        imap = load_map(self.map_path) if self.map_path else default_map()
        planner = make_planner(self.name, imap)
        if getattr(planner, "map", None) is None:
            planner.map = imap  # type: ignore[attr-defined]  # what the warm-up solves on
        return planner


class ProcessSolver:
    """The planner ``factory()`` builds, in a worker process of its own."""

    def __init__(self, factory: Callable[[], Planner], *, warmup_timeout_s: float = 300.0) -> None:
        """``warmup_timeout_s``: how long :meth:`prepare` waits for the worker to start
        and compile its kernels [s]."""
        self.warmup_timeout_s = warmup_timeout_s
        self._pool = ProcessPoolExecutor(
            max_workers=1, mp_context=mp.get_context("spawn"), initializer=_init,
            initargs=(factory,),
        )  # fmt: skip

    def submit(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Future[Plan]:
        return self._pool.submit(_plan, list(vehicles), t_s, deadline_s)

    def prepare(self) -> float:
        return float(self._pool.submit(_warm).result(timeout=self.warmup_timeout_s))

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
