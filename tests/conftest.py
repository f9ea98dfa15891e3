"""Shared test configuration: deterministic hypothesis in CI, a clean APG_* environment,
and numba's cache filled once before the workers start."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


@pytest.fixture(autouse=True)
def _clean_apg_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """No APG_* variable of the caller's shell leaks into a test."""
    for key in list(os.environ):
        if key.startswith("APG_"):
            monkeypatch.delenv(key, raising=False)


_WARM = (
    "from service.worker import warm_up; from solver.geometry import default_map; "
    "warm_up(default_map())"
)


def pytest_configure(config: pytest.Config) -> None:
    """Compile the planner's numba code into its cache (beside the source) once, for
    this CPU and for the reference numerics (``lab.numerics``: another target), before
    any test runs: on a clean clone every xdist worker and every subprocess would
    otherwise compile the same code at once (about 30 s of CPU each since the Newton
    loop is compiled whole).  Only for a run on xdist workers (``-n``, as ``make test``),
    and only in its controller; a run in one process compiles as it goes."""
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    from lab.numerics import reference_env

    envs = [dict(os.environ)]
    ref = reference_env()
    if ref != envs[0]:
        envs.append(ref)
    procs = [subprocess.Popen([sys.executable, "-c", _WARM], env=env) for env in envs]
    for proc in procs:
        if proc.wait(timeout=900) != 0:
            raise pytest.UsageError("warming numba's cache failed (see its traceback above)")
