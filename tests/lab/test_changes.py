"""`apg experiment changes`: two runs of one experiment, paired by case."""

from __future__ import annotations

import csv
import json
import pathlib

import pytest

from apg.cli import main
from lab.changes import changes, changes_markdown, outcome
from lab.report import CASE_COLUMNS

HEAD = ["method", *CASE_COLUMNS]


def _row(method: str, seed: int, kind: str, delay: float) -> list[str]:
    success, collided, cleared = {"success": ("True", "False", "True"),
                                  "stall": ("False", "False", "False"),
                                  "collision": ("False", "True", "True")}[kind]  # fmt: skip
    shown = "nan" if cleared == "False" else repr(delay)
    return [method, "0.5", str(seed), success, collided, cleared, shown, "1.0", "3", "2.0"]


def _write(path: pathlib.Path, rows: list[list[str]]) -> pathlib.Path:
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows([HEAD, *rows])
    return path


def test_changes_pairs_cases_and_names_what_moved(tmp_path: pathlib.Path) -> None:
    kinds_old = ["success"] * 8 + ["stall", "collision"]
    kinds_new = ["success"] * 7 + ["stall", "success", "success"]
    old = _write(tmp_path / "old.csv",
                 [_row("apg", s, k, 4.0) for s, k in enumerate(kinds_old)]
                 + [_row("fcfs", s, "success", 5.0) for s in range(10)])  # fmt: skip
    new = _write(tmp_path / "new.csv",
                 [_row("apg", s, k, 4.5 if s < 3 else 4.0) for s, k in enumerate(kinds_new)]
                 + [_row("fcfs", s, "success", 5.0) for s in reversed(range(10))])  # fmt: skip
    doc = changes(old, new)
    apg, fcfs = doc["rows"]
    assert apg["label"] == "APG" and fcfs["identical"] == 10 and fcfs["moved"] == {}
    assert apg["moved"] == {"collision->success": 1, "stall->success": 1, "success->stall": 1}
    assert (apg["only_old"], apg["only_new"]) == (1, 2)
    assert apg["success_old"][0] == 8 and apg["success_new"][0] == 9
    assert apg["mcnemar_p"] == 1.0
    assert apg["identical"] == 4  # seeds 3..6 untouched; 0..2 slower; 7..9 moved
    assert apg["delay_pairs"] == 7 and apg["delay_change_s"][0] == pytest.approx(1.5 / 7)
    assert [c["case_seed"] for c in apg["changed_cases"]] == [7, 8, 9]
    text = changes_markdown(doc)
    assert "| APG | 4/10 | 8/10 [" in text and "success->stall 1" in text


def test_the_command_prints_json_and_refuses_runs_of_other_cases(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    old = _write(tmp_path / "old.csv", [_row("apg", s, "success", 4.0) for s in range(3)])
    new = _write(tmp_path / "new.csv", [_row("apg", s, "success", 4.0) for s in range(4)])
    assert main(["experiment", "changes", str(old), str(old), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"][0]["identical"] == 3
    assert main(["experiment", "changes", str(old), str(new)]) == 2
    assert "not hold the same cases" in capsys.readouterr().err


def test_outcome_reads_the_three_shapes() -> None:
    base = dict(zip(HEAD, _row("apg", 0, "success", 1.0), strict=True))
    assert outcome(base) == "success"
    assert outcome({**base, "success": "False", "cleared": "False"}) == "stall"
    assert outcome({**base, "success": "False", "collided": "True"}) == "collision"
