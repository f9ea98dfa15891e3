"""The planner's worker process: built by name in a process of its own."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from service.rsu import Rsu
from service.worker import ProcessSolver
from solver.planning import METHODS
from tests.service.conftest import crossing_pair_advisories

MemoryRsu = Callable[..., tuple[Rsu, Any]]


@pytest.mark.parametrize("name", [m for m in METHODS if m != "apg"])
def test_the_rsu_runs_a_baseline_planner_in_its_worker_process(
    name: str, memory_rsu: MemoryRsu
) -> None:
    """`apg rsu --planner NAME`: the worker process builds the baseline by name."""
    rsu, hub = memory_rsu(planner=name)
    assert isinstance(rsu.solver, ProcessSolver)
    got = crossing_pair_advisories(rsu, hub, wanted=4)
    assert len(got) >= 4 and all(a.mode == "optimal" for a in got)
    assert rsu.metrics.overruns == 0


def test_the_warm_up_timeout_is_the_setting(memory_rsu: MemoryRsu) -> None:
    rsu, _ = memory_rsu(tick={"warmup_timeout_s": 42.0})
    assert isinstance(rsu.solver, ProcessSolver) and rsu.solver.warmup_timeout_s == 42.0
    rsu.solver.close()
