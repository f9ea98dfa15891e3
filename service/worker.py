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

**Supervision.**  The worker can die (killed, out of memory, a crash in compiled code)
or hang (a solve that never returns).  :class:`ProcessSolver` watches for both: a solve
whose future fails with a broken pool is a death, a solve still running ``hang_s``
after it was handed over is a hang (:meth:`ProcessSolver.check`, called every tick),
and the worker is then killed.  Until a new worker has started and warmed up, its
:meth:`~ProcessSolver.submit` raises :class:`PlannerDown` at once, so the tick sends
fallback advisories without waiting; the restart runs in a thread of its own, after a
back-off that doubles while restarts keep failing soon after each other
(``backoff_s``), and every death, hang and restart is counted
(:meth:`~ProcessSolver.status`).  The worker dies with its RSU, SIGKILL included: a
thread in the worker exits it once its parent is gone (the spawned resource tracker
follows, its last client gone).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import BrokenExecutor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal, Protocol

from solver.apg import APGPlanner
from solver.geometry import IntersectionMap, default_map, load_map
from solver.planning import Plan, Planner, VehicleSnapshot

__all__ = [
    "PlannerDown",
    "PlannerFactory",
    "PlannerStatus",
    "ProcessSolver",
    "Solver",
    "ThreadSolver",
    "warm_up",
]

log = logging.getLogger("apg.worker")

PlannerState = Literal["starting", "up", "down"]


class PlannerDown(RuntimeError):
    """The planner's worker is not there to take a solve (dead, hung or restarting)."""


@dataclass(frozen=True)
class PlannerStatus:
    """What the supervision knows of the planner's worker."""

    state: PlannerState = "up"
    restarts: int = 0  # workers started again after a failure
    failures: dict[str, int] = field(default_factory=dict)  # by kind: died, hung, restart
    last_failure: str = ""  # the last one, with when and why, for the log and health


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

    def check(self) -> None:
        """Supervise: called once per tick (a hung solve is ended here)."""
        ...

    def status(self) -> PlannerStatus: ...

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

    def check(self) -> None:
        """A thread cannot be killed: nothing to supervise."""

    def status(self) -> PlannerStatus:
        return PlannerStatus()

    def close(self) -> None:
        """After the solve under way, if any (it keeps its deadline): nothing lands
        after the RSU has stopped."""
        self._pool.shutdown(wait=True, cancel_futures=True)


# --- the worker process's side ------------------------------------------------------
_PLANNER: Planner | None = None
_FACTORY: Callable[[], Planner] | None = None


_PARENT_POLL_S = 0.25


def _init(factory: Callable[[], Planner]) -> None:
    global _PLANNER, _FACTORY
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parent = os.getppid()
    threading.Thread(target=_exit_with, args=(parent,), name="apg-parent", daemon=True).start()
    _FACTORY = factory
    _PLANNER = factory()


def _exit_with(parent: int) -> None:
    """Exit the worker once ``parent`` (its RSU) is gone, however it went: an orphan is
    re-parented, so its parent's pid changes.  (``PR_SET_PDEATHSIG`` would fire when
    the *thread* that spawned the worker ends, and the pool spawns from whichever thread
    submits first.)"""
    while os.getppid() == parent:
        time.sleep(_PARENT_POLL_S)  # a watch for the parent's death, not a wait for work
    os._exit(0)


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
    """The planner ``factory()`` builds, in a worker process of its own, supervised (see
    the module docstring)."""

    def __init__(
        self,
        factory: Callable[[], Planner],
        *,
        warmup_timeout_s: float = 300.0,
        hang_s: float = 2.0,
        backoff_s: tuple[float, float] = (0.5, 30.0),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """``warmup_timeout_s``: how long a worker may take to start and compile its
        kernels [s]; ``hang_s``: how long a solve may run before its worker is taken for
        hung and killed [s]; ``backoff_s``: the first and the longest wait before a
        restart [s]."""
        self.factory = factory
        self.warmup_timeout_s = warmup_timeout_s
        self.hang_s = hang_s
        self.backoff_s = backoff_s
        self.clock = clock
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._pool: ProcessPoolExecutor | None = self._new_pool()
        self._state: PlannerState = "starting"
        self._running: tuple[Future[Plan], float] | None = None  # the solve out, and since
        self._restarts = 0
        self._failures: dict[str, int] = {}
        self._last_failure = ""
        self._backoff = backoff_s[0]
        self._up_since = clock()
        self._restarter: threading.Thread | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=1, mp_context=mp.get_context("spawn"), initializer=_init,
            initargs=(self.factory,),
        )  # fmt: skip

    # -- the tick's side -----------------------------------------------------------
    def submit(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Future[Plan]:
        """Hand a solve to the worker; :class:`PlannerDown` at once if there is none."""
        with self._lock:
            pool = self._pool if self._state == "up" else None
        if pool is None:
            raise PlannerDown(f"the planner's worker is {self._state} ({self._last_failure})")
        try:
            fut = pool.submit(_plan, list(vehicles), t_s, deadline_s)
        except (BrokenExecutor, RuntimeError) as exc:  # broken, or shut down under us
            self._failed(pool, "died", str(exc) or type(exc).__name__)
            raise PlannerDown(f"the planner's worker died: {exc}") from exc
        self._running = (fut, self.clock())
        fut.add_done_callback(self._watch(pool))
        return fut

    def _watch(self, pool: ProcessPoolExecutor) -> Callable[[Future[Plan]], None]:
        def landed(fut: Future[Plan]) -> None:
            if not fut.cancelled() and isinstance(fut.exception(), BrokenExecutor):
                self._failed(pool, "died", "its process ended during a solve")

        return landed

    def check(self) -> None:
        """A solve out for longer than ``hang_s``: the worker is hung; kill it."""
        running = self._running
        if running is None or running[0].done():
            return
        since = self.clock() - running[1]
        if since > self.hang_s:
            with self._lock:
                pool = self._pool
            if pool is not None:
                self._failed(pool, "hung", f"a solve ran {since:.1f} s")

    def status(self) -> PlannerStatus:
        with self._lock:
            return PlannerStatus(
                state=self._state,
                restarts=self._restarts,
                failures=dict(self._failures),
                last_failure=self._last_failure,
            )

    # -- failure and restart ---------------------------------------------------------
    def _failed(self, pool: ProcessPoolExecutor, kind: str, why: str) -> None:
        """``pool``'s worker died or hung: kill it, and restart after the back-off (once
        per pool, however many ticks and callbacks notice it)."""
        with self._lock:
            if pool is not self._pool or self._closing.is_set():
                return
            self._pool = None
            self._state = "down"
            self._running = None
            self._failures[kind] = self._failures.get(kind, 0) + 1
            self._last_failure = f"{kind}: {why}"
            # restarts that keep failing soon after each other wait longer and longer
            if self.clock() - self._up_since > 4 * self.backoff_s[1]:
                self._backoff = self.backoff_s[0]
            wait = self._next_backoff()
        log.error("the planner's worker %s (%s); restarting it in %.1f s", kind, why, wait)
        _kill(pool)
        self._restarter = threading.Thread(
            target=self._restart, args=(wait,), name="apg-planner-restart", daemon=True
        )
        self._restarter.start()

    def _next_backoff(self) -> float:
        """The wait before the next restart; the one after it doubles (under the lock)."""
        wait = self._backoff
        self._backoff = min(2 * self._backoff, self.backoff_s[1])
        return wait

    def _restart(self, wait: float) -> None:
        while not self._closing.wait(wait):
            pool = self._new_pool()
            try:
                took = float(pool.submit(_warm).result(timeout=self.warmup_timeout_s))
            except Exception as exc:  # any failure of a new worker: try again
                _kill(pool)
                with self._lock:
                    self._failures["restart"] = self._failures.get("restart", 0) + 1
                    self._last_failure = f"restart: {type(exc).__name__}: {exc}"
                    wait = self._next_backoff()
                log.error("the planner's worker did not restart (%s); again in %.1f s",
                          exc, wait)  # fmt: skip
                continue
            with self._lock:
                closing = self._closing.is_set()
                if not closing:
                    self._pool = pool
                    self._state = "up"
                    self._restarts += 1
                    self._up_since = self.clock()
            if closing:
                _kill(pool)
            else:
                log.warning("the planner's worker is back, warmed up in %.1f s", took)
            return

    # -- start and stop ----------------------------------------------------------------
    def prepare(self) -> float:
        """Start the worker and compile its kernels; raises if it cannot (the RSU then
        exits: a planner that never starts is a configuration error)."""
        with self._lock:
            pool = self._pool
        assert pool is not None
        took = float(pool.submit(_warm).result(timeout=self.warmup_timeout_s))
        with self._lock:
            if self._state == "starting":
                self._state = "up"
                self._up_since = self.clock()
        return took

    def close(self) -> None:
        self._closing.set()
        with self._lock:
            pool, self._pool = self._pool, None
        restarter = self._restarter
        if restarter is not None:
            restarter.join(timeout=self.warmup_timeout_s)
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _kill(pool: ProcessPoolExecutor) -> None:
    """Kill ``pool``'s worker processes and let the pool go without waiting for them.
    (``_processes`` is the executor's own map of its processes: the only handle on a
    worker that no longer answers.)"""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            proc.kill()
        except (OSError, ValueError):  # already gone, or closed
            pass
    pool.shutdown(wait=False, cancel_futures=True)
