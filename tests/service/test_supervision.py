"""The planner's worker under supervision: a killed or hung worker is noticed, refuses
solves at once while it is gone, a new one is started by itself, and the worker never
outlives its RSU, even one killed with SIGKILL.  Real worker processes throughout; the
RSU's ticks through such a failure, with a fleet driving, are
``tests/apg/test_faults.py``'s."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import BrokenExecutor

import pytest

from service.worker import PlannerDown, PlannerFactory, ProcessSolver
from solver.planning import VehicleSnapshot
from tests.helpers import HangingFactory
from tests.net import child_pids, process_alive
from tests.service.conftest import S_N, W_E

PAIR = [VehicleSnapshot("a", "cav", S_N, 40.0, 8.0), VehicleSnapshot("b", "cav", W_E, 40.0, 8.0)]


@pytest.fixture(scope="module", autouse=True)
def _compiled(compiled: None) -> None:
    """The kernels in numba's cache: a worker's warm-up then takes seconds, not minutes."""


def wait_for(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:.0f} s: {what}")
        time.sleep(0.05)  # polling another process's state, with a deadline


def the_worker(solver: ProcessSolver) -> int:
    """The pid of ``solver``'s one worker process."""
    (pid,) = solver._pool._processes  # type: ignore[union-attr]  # the executor's own map
    return int(pid)


def test_a_killed_worker_is_restarted_and_solves_again() -> None:
    solver = ProcessSolver(PlannerFactory("apg", None), backoff_s=(0.2, 5.0))
    try:
        solver.prepare()
        assert solver.status().state == "up"
        assert solver.submit(PAIR, 0.0).result(timeout=30).vehicle_ids == ("a", "b")
        first = the_worker(solver)
        os.kill(first, signal.SIGKILL)
        wait_for(lambda: not process_alive(first), 10, "the worker gone")
        # the death shows at the next submit (or the running solve's end) ...
        with pytest.raises((PlannerDown, BrokenExecutor)):
            solver.submit(PAIR, 0.1).result(timeout=30)
        status = solver.status()
        assert status.state == "down" and status.failures == {"died": 1}
        with pytest.raises(PlannerDown, match="down"):
            solver.submit(PAIR, 0.2)  # ... and from then on at once, until it is back
        wait_for(lambda: solver.status().state == "up", 120, "a new worker up")
        assert solver.status().restarts == 1
        assert the_worker(solver) != first
        assert solver.submit(PAIR, 0.3).result(timeout=30).vehicle_ids == ("a", "b")
    finally:
        solver.close()


def test_a_hung_worker_is_killed_and_restarted() -> None:
    solver = ProcessSolver(HangingFactory(), hang_s=0.5, backoff_s=(0.2, 5.0))
    try:
        solver.prepare()
        hung = solver.submit([*PAIR, VehicleSnapshot("hang", "cav", S_N, 20.0, 8.0)], 0.0)
        pid = the_worker(solver)
        solver.check()  # not yet hung
        assert solver.status().state == "up"
        time.sleep(0.6)
        solver.check()
        assert solver.status().state == "down" and solver.status().failures == {"hung": 1}
        with pytest.raises(BrokenExecutor):
            hung.result(timeout=10)
        wait_for(lambda: not process_alive(pid), 10, "the hung worker killed")
        wait_for(lambda: solver.status().state == "up", 120, "a new worker up")
        assert solver.submit(PAIR, 0.1).result(timeout=30).vehicle_ids == ("a", "b")
    finally:
        solver.close()


_ORPHAN = """
import sys, time
from service.worker import PlannerFactory, ProcessSolver
solver = ProcessSolver(PlannerFactory("apg", None))
solver.prepare()
print(*solver._pool._processes, flush=True)
time.sleep(600)
"""


def test_the_worker_dies_with_its_rsu_even_on_sigkill() -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", _ORPHAN], stdout=subprocess.PIPE, text=True,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )  # fmt: skip
    try:
        assert parent.stdout is not None
        (worker,) = (int(p) for p in parent.stdout.readline().split())
        children = child_pids(parent.pid)
        assert worker in children and process_alive(worker)
        parent.kill()
        parent.wait(timeout=10)
        for pid in children:  # the worker, and the resource tracker once its client is gone
            wait_for(lambda pid=pid: not process_alive(pid), 10, f"child {pid} gone")  # type: ignore[misc]
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=10)
        if parent.stdout is not None:
            parent.stdout.close()
