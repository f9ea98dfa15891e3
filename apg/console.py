"""What the commands show on the console, written once: the progress bar of a long run,
the one-line summary of a fleet's run, and JSON-or-text output."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

__all__ = ["emit", "fleet_line", "progress", "status", "stderr"]


def stderr() -> Console:
    """The console of live status: stderr, so that stdout stays the result."""
    return Console(stderr=True)


@contextmanager
def progress(what: str, total: int) -> Iterator[Callable[[], None]]:
    """A transient progress bar on stderr (description, bar, done/total, time left);
    yields the callable that counts one unit done.  When stderr is no terminal (a run
    under nohup, CI, a pipe) there is no bar to draw: a line at every tenth done."""
    console = stderr()
    if not console.is_terminal:
        yield _lines(console, what, total)
        return
    columns = (*Progress.get_default_columns()[:1], BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task(what, total=total)
        yield lambda: bar.advance(task)


@contextmanager
def status(what: str) -> Iterator[Callable[[str], None]]:
    """A live status line on stderr for a long run that has no count (a benchmark's
    phases, its minutes); yields the callable that shows the next news.  When stderr is
    no terminal, each piece of news is a line of its own with the minutes since start,
    so a run under nohup or CI still shows where it is."""
    console = stderr()
    if console.is_terminal:
        with console.status(what) as live:
            yield lambda news: live.update(f"{what}: {news}")
        return
    started = time.monotonic()

    def line(news: str) -> None:
        took = (time.monotonic() - started) / 60
        console.print(f"{what}: {news} ({took:.1f} min)", highlight=False, soft_wrap=True)

    yield line


def _lines(console: Console, what: str, total: int) -> Callable[[], None]:
    """Counts one done; prints ``what: done/total (pct), elapsed, left`` at each tenth."""
    started, done = time.monotonic(), 0
    step = max(1, total // 10)

    def advance() -> None:
        nonlocal done
        done += 1
        if done % step and done != total:
            return
        took = time.monotonic() - started
        left = took * (total - done) / done
        console.print(f"{what}: {done}/{total} ({100 * done / max(total, 1):.0f} %), "
                      f"{took / 60:.1f} min, about {left / 60:.1f} min left",
                      highlight=False, soft_wrap=True)  # fmt: skip

    return advance


def emit(doc: Any, as_json: bool, text: str | Callable[[], str]) -> None:
    """Print ``doc`` as one JSON document with ``--json``, else ``text``."""
    if as_json:
        print(json.dumps(doc, indent=2))
    else:
        print(text() if callable(text) else text)


def fleet_line(doc: dict[str, Any]) -> str:
    """The one-line summary of a fleet's run (``apg fleet``, ``apg demo``)."""
    delay, pet = doc["mean_delay_s"], doc["min_pet_s"]
    return (
        f"{doc['cleared']}/{doc['vehicles']} vehicles cleared, {doc['collisions']} collisions, "
        f"mean delay {'n/a' if delay is None else f'{delay:.2f} s'}, min PET "
        f"{'n/a' if pet is None else f'{pet:.2f} s'}, {doc['advisories_received']} advisories "
        f"received, {doc['fallbacks']} CAV steps on their own fallback, "
        f"in {doc['duration_s']:.1f} s"
    )
