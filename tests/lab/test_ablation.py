"""The ablation on a tiny run: the cells, the document, the files, and the command."""

from __future__ import annotations

import json
import pathlib

import pytest

from apg.cli import main
from lab.ablation import ABLATION, ablation, apg_trial, results_markdown
from lab.report import public, write_report
from lab.trial import Conditions, run_trial
from lab.verify import verify_lines


def test_a_tiny_ablation_writes_its_table_and_plots(tmp_path: pathlib.Path) -> None:
    doc = ablation(trials=2, seed=0, workers=1, rates=(0.5, 1.0), configs=((True, True),),
                   conditions=Conditions(demand="4"))  # fmt: skip
    (cfg,) = doc["configs"]
    assert cfg["shapley"] and cfg["bp"] and [c["penetration"] for c in cfg["rates"]] == [0.5, 1.0]
    for cell in cfg["rates"]:
        assert cell["trials"] == 2 and 0.0 <= cell["success"] <= 1.0
        assert 0.0 <= cell["collision"] <= 1.0 - cell["success"] + 1e-12
    table = results_markdown(doc)
    assert "| yes | yes |" in table and "(93%)" in table and "(99%)" in table  # the paper's
    files = write_report(ABLATION, doc, tmp_path)
    names = {"results.md", "results.csv", "cases.csv", "success.png", "delay.png", "pet.png"}
    assert {f.name for f in files} >= names
    assert json.loads((tmp_path / "results.json").read_text()) == json.loads(
        json.dumps(public(doc))
    )
    assert (tmp_path / "results.csv").read_text().count("\n") == 3  # header and two cells
    rows = (tmp_path / "cases.csv").read_text().splitlines()
    assert len(rows) == 5 and rows[0].startswith("shapley,bp,penetration,case_seed")
    assert (tmp_path / "pet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_verify_replays_a_written_row_and_catches_an_altered_one(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``apg experiment verify`` re-runs rows of a cases.csv through the trial runner:
    the row as written reproduces, the one whose jerk was altered does not (exit 1)."""
    doc = ablation(trials=1, seed=4, workers=1, rates=(1.0,), configs=((False, True),))
    write_report(ABLATION, doc, tmp_path)
    head, row = (tmp_path / "cases.csv").read_text().splitlines()
    altered = row[:-1] + ("1" if row[-1] != "1" else "2")
    (tmp_path / "two.csv").write_text(f"{head}\n{row}\n{altered}\n")
    args = ["experiment", "verify", "--cases", str(tmp_path / "two.csv"), "--rows", "2"]
    assert main([*args, "--workers", "1", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert (out["experiment"], out["rows"], out["reproduced"]) == ("ablation", 2, 1)
    first, second = out["checked"]
    assert first["reproduced"] and first["line"] == 2 and first["differs"] == {}
    assert second["differs"] == {"cav_rms_jerk": [altered.split(",")[-1], row.split(",")[-1]]}
    assert second["trial"] == {"method": "apg", "options": {"use_bp": True, "use_shapley": False},
                               "penetration": 1.0, "case_seed": 4, "humans": "lawful",
                               "sensing": "perfect", "cavs": "guarded",
                               "demand": "8", "follow": "fixed", "sim": "builtin"}  # fmt: skip
    lines = verify_lines(out)  # what the command prints without --json
    assert lines[0] == "line 2: apg (use_bp=True, use_shapley=False) at 100%, case 4: reproduced"
    assert lines[1].startswith("line 3: ") and "differs (cav_rms_jerk " in lines[1]
    assert lines[2] == f"1 of 2 rows of {tmp_path / 'two.csv'} reproduce exactly"


def test_the_command_runs_a_one_rate_ablation(tmp_path: pathlib.Path, capsys) -> None:
    out = tmp_path / "abl"  # four vehicles a case: the command, not the cases, is tested
    args = ["experiment", "ablation", "--trials", "1", "--rates", "1.0", "--workers", "1",
            "--demand", "4"]  # fmt: skip
    assert main([*args, "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["configs"]) == 4 and (out / "results.md").exists()
    assert main(["experiment", "ablation", "--trials", "0", "--out", str(out)]) == 2


def test_a_replay_draws_the_case_the_ablation_ran(tmp_path: pathlib.Path, capsys) -> None:
    """The replay runs the ablation's trial (same success and delay) and writes a PNG
    and the run's measures."""
    from lab.replay import summary
    from lab.trial import replay

    trial = apg_trial(True, True, 1.0, 3)
    case = run_trial(trial)
    doc = summary(replay(trial))
    assert doc["success"] == case.success
    assert doc["mean_delay_s"] == pytest.approx(case.mean_delay_s)
    assert len(doc["vehicles"]) == 8 and {v["kind"] for v in doc["vehicles"]} == {"cav"}
    out = tmp_path / "rep"
    args = ["experiment", "replay", "--seed", "3", "--penetration", "0.5", "--out", str(out)]
    assert main([*args, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((out / "replay.json").read_text())
    kinds = {v["kind"] for v in printed["vehicles"]}
    assert kinds == {"cav", "hdv"} and sum(v["kind"] == "cav" for v in printed["vehicles"]) == 4
    assert (out / "replay.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):
        main(["experiment", "replay", "--seed", "3", "--penetration", "1.5"])
