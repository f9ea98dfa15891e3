"""`apg experiment changes`: two runs of one experiment, paired by case."""

from __future__ import annotations

import csv
import json
import pathlib

import pytest

from apg.cli import main
from lab.changes import against, changes, changes_markdown, outcome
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


def test_against_pairs_every_row_with_the_reference_on_the_same_cases(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = _write(tmp_path / "cases.csv",
                   [_row("apg", s, "success", 4.0) for s in range(6)]
                   + [_row("pidm", s, "stall" if s < 4 else "success", 6.0) for s in range(6)]
                   + [_row("fcfs", s, "success", 4.0 + s) for s in range(6)])  # fmt: skip
    doc = against(cases, "apg")
    pidm, fcfs = doc["rows"]
    assert [pidm["label"], fcfs["label"]] == ["PIDM", "FCFS"]
    assert pidm["moved"] == {"success->stall": 4} and pidm["only_old"] == 4
    assert pidm["mcnemar_p"] == pytest.approx(2 * 0.5**4)
    assert fcfs["delay_change_s"][0] == pytest.approx(2.5) and fcfs["delay_pairs"] == 6
    # five of six slower, the tie dropped: exact p = 2 / 2**5, not significant at 5 %
    assert fcfs["delay_wilcoxon_p"] == pytest.approx(2 * 0.5**5)
    assert main(["experiment", "changes", str(cases), "--against", "apg"]) == 0
    text = capsys.readouterr().out
    assert "each row against APG" in text and "| PIDM | 6/6 [" in text
    with pytest.raises(ValueError, match="no row 'tsc'"):
        against(cases, "tsc")
    assert main(["experiment", "changes", str(cases)]) == 2
