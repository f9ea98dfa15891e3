"""Cases on dask.distributed: a LocalCluster of this machine (``scheduler="local"``) or
a running cluster's scheduler (``"tcp://HOST:PORT"``), for :func:`lab.trial.map_cases`.

A trial is a pure function of its :class:`lab.trial.Trial`, so where it runs does not
change what it gives, as long as it runs in the same numerics (:mod:`lab.numerics`):
before submitting anything, every worker is asked which it runs in, and a worker that
differs from this process is refused by name (start a cluster's workers with
``env $(python -c 'from lab.numerics import REFERENCE; ...') dask worker ...``:
``docs/results.md``, "Do the committed results still replay?").  The workers of a
LocalCluster inherit this process's environment, so they agree by construction.

A 1,000-trials-per-cell study on a cluster:
``apg experiment compare --trials 1000 --scheduler tcp://HOST:8786 --out DIR``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from lab.numerics import in_effect

__all__ = ["LOCAL", "NumericsMismatch", "dask_map"]

T = TypeVar("T")
R = TypeVar("R")

LOCAL = "local"  # the scheduler name of a LocalCluster started for the sweep


class NumericsMismatch(RuntimeError):
    """A worker of the cluster runs other numerics than this process."""


def _check_numerics(client: Any) -> None:
    mine = in_effect()
    theirs: dict[str, dict[str, str | None]] = client.run(in_effect)
    wrong = {w: n for w, n in theirs.items() if n != mine}
    if wrong:
        worker, numerics = next(iter(wrong.items()))
        raise NumericsMismatch(
            f"{len(wrong)} of {len(theirs)} workers run other numerics than this process "
            f"(worker {worker}: {numerics}; here: {mine}); start them with the same "
            "environment (lab/numerics.py)"
        )


def dask_map(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    scheduler: str,
    workers: int = 1,
    progress: Callable[[], None] | None = None,
) -> list[R]:
    """``[fn(t) for t in tasks]`` on dask.distributed, in order; ``progress()`` as each
    one finishes.  ``scheduler``: :data:`LOCAL` (a LocalCluster of ``workers``
    single-threaded worker processes, started and stopped here) or an address."""
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler == LOCAL:
        cluster = LocalCluster(n_workers=max(workers, 1), threads_per_worker=1,
                               processes=True, dashboard_address=None,
                               silence_logs=logging.WARNING)  # fmt: skip
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        if not tasks:
            return []
        _check_numerics(client)
        futures = client.map(fn, tasks, pure=False)
        where = {f.key: i for i, f in enumerate(futures)}
        out: list[Any] = [None] * len(tasks)
        for done in as_completed(futures):
            out[where[done.key]] = done.result()
            if progress is not None:
                progress()
        return out
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
