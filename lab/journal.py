"""A journal of an experiment's finished cases, so that a long run survives its end.

An ablation with SUMO's humans is 2,400 cases, over an hour and a half on two cores; a
run that is stopped (a session's end, a reboot, Ctrl-C) should not have to start over.
With a journal (``apg experiment ... --journal FILE``) each case's result is appended
to FILE as it comes back; a run given the same FILE again takes the results already
there and runs only the rest, so the finished table is the one an uninterrupted run
writes: the cases are seeded and planned without a deadline, so a case gives the same
result in any process (``tests/lab/test_trial.py``).

A result is only reused by the code that made it: the journal's header holds a
fingerprint of that code (every ``.py`` of ``solver/``, ``clients/`` and ``lab/``,
the versions of Python, numpy, scipy and numba, and the reference numerics in effect)
and a run whose fingerprint differs refuses the file, saying so, rather than mix two
versions' results in one table.  Each case is keyed by its full description (the
``repr`` of its :class:`~lab.trial.Trial`: method, configuration, conditions, seed).

The file is a stream of pickles: a header, then one ``(key, result, run, seconds)``
record per case (``run``: which run of the journal wrote it; ``seconds``: that run's
time at the writing), so the journal also knows how long its runs took in all.  A
record cut short by a kill is dropped (the file is truncated back to the last whole
record) and its case runs again.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["FORMAT", "Journal", "JournalMismatch", "active", "fingerprint", "using"]

FORMAT = "apg-journal/1"

_ROOT = Path(__file__).resolve().parent.parent
_CODE = ("solver", "clients", "lab")


class JournalMismatch(Exception):
    """The journal was written by other code, or is no journal."""


def fingerprint() -> str:
    """The code a case's result depends on, as one hash (the module's text)."""
    import numba
    import numpy
    import scipy

    from lab.numerics import in_effect

    h = hashlib.sha256()
    for package in _CODE:
        for path in sorted((_ROOT / package).rglob("*.py")):
            h.update(str(path.relative_to(_ROOT)).encode())
            h.update(path.read_bytes())
    versions = (sys.version, numpy.__version__, scipy.__version__, numba.__version__)
    h.update(repr((versions, sorted(in_effect().items()))).encode())
    return h.hexdigest()


class Journal:
    """The finished cases of one experiment in ``path`` (created when missing)."""

    def __init__(self, path: str | Path, code: str | None = None) -> None:
        self.path = Path(path)
        self.code = code or fingerprint()
        self.done: dict[str, Any] = {}
        self.reused = 0  # cases this run took from the journal
        self.recorded = 0  # cases this run added
        self.runs = 0  # earlier runs that wrote to it
        self.earlier_s = 0.0  # how long those runs took, in all
        self._started = time.monotonic()
        self._load()
        self._file = self.path.open("ab")
        if self.path.stat().st_size == 0:
            from lab.report import source

            self._write({"format": FORMAT, "fingerprint": self.code, "source": source()})

    @staticmethod
    def key(task: Any) -> str:
        return hashlib.sha256(repr(task).encode()).hexdigest()

    def _load(self) -> None:
        if not self.path.exists() or self.path.stat().st_size == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.touch()
            return
        last_good = 0
        per_run: dict[int, float] = {}
        with self.path.open("rb") as f:
            try:
                header = pickle.load(f)
            except Exception as exc:
                raise JournalMismatch(f"{self.path}: not a journal ({exc})") from None
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise JournalMismatch(f"{self.path}: not an {FORMAT} journal")
            if header.get("fingerprint") != self.code:
                commit = (header.get("source") or {}).get("commit", "")
                raise JournalMismatch(
                    f"{self.path} was written by other code (solver/, clients/, lab/, the "
                    "libraries or the numerics differ): its results are not this code's. "
                    f"Run at the commit that wrote it{f' ({commit[:10]})' if commit else ''}, "
                    "or remove it to start over"
                )
            last_good = f.tell()
            while True:
                try:
                    key, result, run, seconds = pickle.load(f)
                except EOFError:
                    break
                except (pickle.UnpicklingError, ValueError, TypeError, AttributeError):
                    break  # cut short by a kill: the case runs again
                self.done[key] = result
                per_run[run] = max(per_run.get(run, 0.0), seconds)
                last_good = f.tell()
        if last_good < self.path.stat().st_size:
            with self.path.open("r+b") as f:
                f.truncate(last_good)
        self.runs = len(per_run)
        self.earlier_s = sum(per_run.values())

    def _write(self, record: Any) -> None:
        pickle.dump(record, self._file, protocol=pickle.HIGHEST_PROTOCOL)
        self._file.flush()
        os.fsync(self._file.fileno())

    def record(self, key: str, result: Any) -> None:
        """Append one case's result (at once, on disk)."""
        self.done[key] = result
        self.recorded += 1
        self._write((key, result, self.runs, time.monotonic() - self._started))

    def close(self) -> None:
        self._file.close()

    def summary(self) -> dict[str, Any]:
        """For the results document: what came from earlier runs, and their time."""
        return {"path": str(self.path), "reused": self.reused, "recorded": self.recorded,
                "earlier_runs": self.runs, "earlier_s": round(self.earlier_s, 1)}  # fmt: skip


_ACTIVE: list[Journal] = []


def active() -> Journal | None:
    """The journal :func:`using` opened, if any (:func:`lab.trial.map_cases` asks)."""
    return _ACTIVE[-1] if _ACTIVE else None


@contextlib.contextmanager
def using(path: str | Path | None) -> Iterator[Journal | None]:
    """Every :func:`lab.trial.map_cases` inside records into (and reuses from) the
    journal at ``path``; None: no journal."""
    if path is None:
        yield None
        return
    journal = Journal(path)
    _ACTIVE.append(journal)
    try:
        yield journal
    finally:
        _ACTIVE.pop()
        journal.close()
