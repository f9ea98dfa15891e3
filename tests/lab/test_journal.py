"""The experiments' journal (lab/journal.py): a stopped run resumes where it stopped and
writes the table an uninterrupted run writes; a journal of other code is refused."""

from __future__ import annotations

import json
import pathlib

import pytest

from apg.cli import main
from lab import journal as journals
from lab.journal import Journal, JournalMismatch
from lab.trial import map_cases

CALLS: list[int] = []


def square(x: int) -> int:
    CALLS.append(x)
    return x * x


def stops_at_5(x: int) -> int:
    if x == 5:
        raise KeyboardInterrupt  # the session's end, in the middle of a run
    return square(x)


def test_a_run_stopped_midway_resumes_with_only_the_cases_it_lacks(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "j.pkl"
    tasks = list(range(10))
    CALLS.clear()
    with pytest.raises(KeyboardInterrupt), journals.using(path):
        map_cases(stops_at_5, tasks)
    assert CALLS == [0, 1, 2, 3, 4]  # five finished, each recorded as it came back
    CALLS.clear()
    counted: list[int] = []
    with journals.using(path) as j:
        assert j is not None and j.runs == 1 and len(j.done) == 5
        out = map_cases(square, tasks, progress=lambda: counted.append(1))
        assert (j.reused, j.recorded) == (5, 5)
    assert out == [x * x for x in tasks] and CALLS == [5, 6, 7, 8, 9] and len(counted) == 10
    CALLS.clear()
    with journals.using(path) as j:  # a third run: everything is there, nothing runs
        assert map_cases(square, tasks, workers=2) == out and CALLS == []
        assert j is not None and j.runs == 2 and j.earlier_s >= 0.0
    # a record cut short (a kill in the middle of writing it) is dropped and run again
    size = path.stat().st_size
    with path.open("r+b") as f:
        f.truncate(size - 3)
    CALLS.clear()
    with journals.using(path) as j:
        assert j is not None and len(j.done) == 9
        assert map_cases(square, tasks) == out and CALLS == [9]
    # outside a journal nothing is recorded
    assert journals.active() is None and map_cases(square, [3]) == [9]


def test_a_journal_of_other_code_or_no_journal_is_refused(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "j.pkl"
    Journal(path, code="the code of another commit").close()
    with pytest.raises(JournalMismatch, match="written by other code"):
        Journal(path)
    (tmp_path / "junk").write_bytes(b"not a pickle at all")
    with pytest.raises(JournalMismatch, match="not a journal"):
        Journal(tmp_path / "junk")
    # the fingerprint follows the code: it names every source file of the three packages
    assert journals.fingerprint() == journals.fingerprint() != "the code of another commit"
    assert main(["experiment", "ablation", "--trials", "1", "--rates", "1.0", "--journal",
                 str(path), "--out", str(tmp_path / "o")]) == 2  # fmt: skip


def test_the_ablation_resumed_from_its_journal_writes_the_same_table(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The command end to end: a run with --journal, then the same run again, which
    runs no case and writes the same results (its time: the first run's, in 2 runs)."""
    args = ["experiment", "ablation", "--trials", "1", "--rates", "1.0", "--workers", "1",
            "--demand", "4", "--journal", str(tmp_path / "abl.journal"), "--json"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["journal"]["recorded"] == 4 and first["journal"]["reused"] == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["journal"]["recorded"] == 0 and second["journal"]["reused"] == 4
    assert second["journal"]["earlier_runs"] == 1
    assert second["elapsed_s"] >= second["journal"]["earlier_s"] > 0.0  # the first run's
    assert (tmp_path / "a" / "cases.csv").read_text() == (tmp_path / "b" / "cases.csv").read_text()
    drop = ("elapsed_s", "journal", "source")
    assert {k: v for k, v in first.items() if k not in drop} == {
        k: v for k, v in second.items() if k not in drop
    }
    assert "in 2 runs (resumed from its journal)" in (tmp_path / "b" / "results.md").read_text()
