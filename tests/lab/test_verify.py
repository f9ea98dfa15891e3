"""What verify reads of a cases.csv without running it: whose file, which human model."""

from __future__ import annotations

import json
import math
import pathlib

import pytest

from apg.cli import main
from clients.drivers import DriverParams
from lab.ablation import ABLATION
from lab.compare import COMPARISON
from lab.report import CASE_COLUMNS, as_written, read_cases
from lab.trial import Trial
from lab.verify import layout_of, recorded_reach_m

ROW = "0.5,3,True,False,True,4.25,nan,0,1.5"  # the CASE_COLUMNS of one case


def test_the_columns_say_whose_file_it_is() -> None:
    assert layout_of(["shapley", "bp", *CASE_COLUMNS]) is ABLATION
    assert layout_of(["method", *CASE_COLUMNS]) is COMPARISON
    with pytest.raises(ValueError, match=r"not an experiment's cases\.csv"):
        layout_of(["method", "penetration"])


def test_a_row_comes_back_as_the_trial_that_wrote_it(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "cases.csv"
    path.write_text(f"method,{','.join(CASE_COLUMNS)}\ntsc,{ROW}\n")
    header, (row,) = read_cases(path)
    assert header == ["method", *CASE_COLUMNS]
    human = DriverParams(ticket_reach_m=5.0)
    assert COMPARISON.trial_of(row, human) == Trial("tsc", 0.5, 3, human=human)
    abl = {"shapley": "False", "bp": "True", **row}
    trial = ABLATION.trial_of(abl, DriverParams())
    assert ABLATION.key(trial) == (False, True) and trial.method == "apg"
    assert as_written([True, 0.5, float("nan"), 3]) == ["True", "0.5", "nan", "3"]


def test_the_human_model_is_the_one_results_json_recorded(tmp_path: pathlib.Path) -> None:
    cases = tmp_path / "cases.csv"
    assert recorded_reach_m(cases) == math.inf  # no results.json: the default model
    (tmp_path / "results.json").write_text(json.dumps({"ticket_reach_m": None}))
    assert recorded_reach_m(cases) == math.inf
    (tmp_path / "results.json").write_text(json.dumps({"ticket_reach_m": 5}))
    assert recorded_reach_m(cases) == 5.0


def test_the_command_refuses_what_it_cannot_verify(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    assert main(["experiment", "verify", "--cases", str(other)]) == 2
    assert "not an experiment's cases.csv" in capsys.readouterr().err
    assert main(["experiment", "verify", "--cases", str(tmp_path / "none.csv")]) == 2
    assert main(["experiment", "verify", "--cases", str(other), "--rows", "0"]) == 2
