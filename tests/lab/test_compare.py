"""The comparison harness on a tiny run, and the baselines behind the RSU."""

from __future__ import annotations

import json
import pathlib

import pytest

from apg.cli import main
from clients.drivers import DriverParams
from lab.compare import COMPARISON, compare, compare_markdown
from lab.report import public, write_report
from lab.trial import Conditions, Trial, run_trial


def test_a_tiny_comparison_writes_table_2_and_its_plots(tmp_path: pathlib.Path) -> None:
    doc = compare(trials=1, seed=0, workers=1, rates=(0.5, 1.0), methods=("apg", "cgame"),
                  conditions=Conditions(demand="4"))  # four vehicles a case  # fmt: skip
    assert [m["name"] for m in doc["methods"]] == ["apg", "cgame"]
    for m in doc["methods"]:
        assert [c["penetration"] for c in m["rates"]] == [0.5, 1.0]
        assert all(c["trials"] == 1 and 0.0 <= c["collision"] <= 1.0 for c in m["rates"])
    text = compare_markdown(doc)
    assert "| APG | " in text and "(11%)" in text  # the paper's CGame figure at 50 % beside ours
    written = write_report(COMPARISON, doc, tmp_path)
    assert {p.name for p in written} >= {"results.md", "cases.csv", "pet.png", "success.png"}
    assert json.loads((tmp_path / "results.json").read_text()) == json.loads(
        json.dumps(public(doc))
    )
    # a cell is its cases: the same case run alone gives the same outcome
    case = run_trial(Trial("cgame", 1.0, 0))
    assert case.success == bool(doc["methods"][1]["rates"][1]["success"])


def test_unknown_methods_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match="unknown methods"):
        compare(trials=1, seed=0, methods=("apg", "nope"))
    assert main(["experiment", "compare", "--methods", "apg,nope", "--trials", "1"]) == 2
    assert "unknown methods" in capsys.readouterr().err


def test_a_baseline_case_replays_as_the_comparison_ran_it(tmp_path: pathlib.Path) -> None:
    """``apg experiment replay --planner pidm`` runs the comparison's case: the same
    outcome; a vehicle still in at the end says where it stood and since when."""
    from lab.replay import summary
    from lab.trial import replay

    case = run_trial(Trial("pidm", 0.5, 0))
    doc = summary(replay(Trial("pidm", 0.5, 0)))
    assert doc["planner"] == "pidm"
    assert (doc["success"], doc["collided"], doc["cleared"]) == (
        case.success,
        case.collided,
        case.cleared,
    )
    assert not case.cleared  # PIDM leaves this case stalled (a known failure)
    stuck = [v for v in doc["vehicles"] if v["box_exit_s"] is None]
    assert stuck and all(
        v["end"]["where"] in ("before the line", "at the box", "in the box") for v in stuck
    )
    assert any(v["end"]["standing_since_s"] is not None for v in stuck)
    assert all("end" not in v for v in doc["vehicles"] if v["box_exit_s"] is not None)
    out = tmp_path / "rep"
    args = ["experiment", "replay", "--seed", "0", "--penetration", "0.5", "--planner", "fcfs"]
    assert main([*args, "--out", str(out)]) == 0  # the command takes the planner it is named
    assert json.loads((out / "replay.json").read_text())["planner"] == "fcfs"


def test_failures_replays_each_failed_case_and_names_its_shape(tmp_path: pathlib.Path) -> None:
    """``apg experiment failures`` reads cases.csv, replays only the failed cases and
    says how each failed: PIDM's case 0 at 50 % is a stall with vehicles left."""
    from lab.failures import PATTERNS, explain, read_failures

    cases = tmp_path / "cases.csv"
    cases.write_text(
        "method,penetration,case_seed,success,collided,cleared,mean_delay_s,min_pet_s,"
        "pet_events,cav_rms_jerk\n"
        "pidm,0.5,0,False,False,False,nan,1.2,3,1.0\n"
        "apg,0.5,0,True,False,True,5.0,1.2,3,1.0\n"
        "pidm,0.5,1,True,False,True,4.0,1.2,3,1.0\n"
        "apg,0.5,1,True,False,True,3.0,1.2,3,1.0\n"
    )
    out = tmp_path / "out"
    assert main(["experiment", "failures", "--cases", str(cases), "--workers", "1",
                 "--out", str(out)]) == 0  # fmt: skip
    rows = (out / "failures.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("pidm,0.5,0,stall,")  # the success is skipped
    f = explain(Trial("pidm", 0.5, 0))
    assert f.mode == "stall" and f.pattern in PATTERNS
    assert f.stuck_cavs + f.stuck_humans > 0 and f.detail
    assert (f.stuck_humans == 0) == (f.pattern == "cavs only")
    table = (out / "failures.md").read_text()
    assert "| PIDM | 1 | 0 |" in table
    assert "| PIDM | 4.00 (3.00) [1] |" in table  # the delays on the one case both cleared
    assert read_failures(out / "failures.csv") == [f]
    # a case that clears when replayed says so (with a deadline, a run's timing decides)
    ok = explain(Trial("apg", 1.0, 0))
    assert ok.mode == "success on replay" and ok.stuck_cavs + ok.stuck_humans == 0
    assert main(["experiment", "failures", "--cases", str(tmp_path / "none.csv")]) == 2
    assert main(["experiment", "failures", "--cases", str(cases), "--ticket-reach-m", "-1"]) == 2
    # replayed with the human model the comparison ran with
    g = explain(Trial("pidm", 0.5, 0, human=DriverParams(ticket_reach_m=5.0)))
    assert (g.method, g.penetration, g.case_seed) == ("pidm", 0.5, 0) and g.detail != f.detail
