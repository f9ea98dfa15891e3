"""Sweeps on dask.distributed: the same per-case results as the serial run."""

from __future__ import annotations

import logging

import dask
import pytest
from distributed import LocalCluster

from apg.cli import main
from lab.compare import COMPARISON
from lab.report import as_written, case_row
from lab.sweep import NumericsMismatch, dask_map
from lab.trial import Trial, map_cases, run_trial
from service.process import free_port

pytestmark = pytest.mark.slow

# one case per worker: two methods, a mixed and an all-CAV case
TRIALS = [Trial(m, rate, seed) for m, rate, seed in [("idfst", 0.5, 0), ("fcfs", 1.0, 1)]]


def _rows(results: list) -> list[list[str]]:
    return [as_written(case_row(COMPARISON, r)) for r in results]


def test_a_local_cluster_gives_the_serial_runs_results_case_for_case() -> None:
    serial = map_cases(run_trial, TRIALS, workers=1)
    seen: list[int] = []
    on_dask = map_cases(run_trial, TRIALS, workers=2, scheduler="local",
                        progress=lambda: seen.append(1))  # fmt: skip
    assert _rows(on_dask) == _rows(serial)  # every column as written, NaN included
    assert [r.trial for r in on_dask] == TRIALS and len(seen) == len(TRIALS)


def test_a_cluster_whose_workers_run_other_numerics_is_refused() -> None:
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.WARNING,
                      env={"OPENBLAS_CORETYPE": "Prescott"}) as cluster:  # fmt: skip
        with pytest.raises(NumericsMismatch, match="1 of 1 workers run other numerics"):
            dask_map(run_trial, TRIALS[:1], cluster.scheduler_address)


def test_a_scheduler_that_is_not_there_is_a_refusal(capsys: pytest.CaptureFixture[str]) -> None:
    address = f"tcp://127.0.0.1:{free_port()}"
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        code = main(["experiment", "compare", "--trials", "1", "--rates", "1", "--methods",
                     "fcfs", "--scheduler", address, "--out", "/nonexistent"])  # fmt: skip
    assert code == 2
    assert f"--scheduler {address}" in capsys.readouterr().err
