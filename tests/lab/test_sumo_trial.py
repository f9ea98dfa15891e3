"""Trials among SUMO's humans (lab/sumo_trial.py, ``--sim sumo``): the same trial runner,
planner and decision step, SUMO as the world."""

from __future__ import annotations

import json
import math
import pathlib

import pytest

from apg.cli import main
from lab.trial import Conditions, Trial, run_trial

pytest.importorskip("libsumo", reason="the sumo extra is not installed")


def test_a_sumo_trial_with_the_apg_and_without_an_rsu() -> None:
    """Case 3 at 50 %: with the APG every vehicle clears without a collision, the RSU
    advises on its ticks and the figures are finite; with no RSU there are no ticks and
    the CAVs drive as SUMO's own vehicles (and clear too); the same trial twice gives
    the same result (SUMO's seed is the case's)."""
    apg = run_trial(Trial("apg", 0.5, 3, sim="sumo"))
    assert apg.success and apg.cleared and not apg.collided
    assert 0.0 < apg.mean_delay_s < 40.0 and len(apg.pet_s) > 0
    assert apg.rsu_ticks > 50 and 0 <= apg.fallback_ticks < apg.rsu_ticks
    assert math.isfinite(apg.cav_rms_jerk) and apg.throughput_vph > 0
    again = run_trial(Trial("apg", 0.5, 3, sim="sumo"))
    assert (again.success, again.mean_delay_s, again.pet_s) == (
        apg.success, apg.mean_delay_s, apg.pet_s)  # fmt: skip
    none = run_trial(Trial("none", 0.5, 3, sim="sumo"))
    assert none.rsu_ticks == 0 and none.cleared and not none.collided


def test_sumo_keeps_its_own_humans_and_sensing() -> None:
    with pytest.raises(ValueError, match="--sim sumo"):
        Conditions("paper", sim="sumo")
    with pytest.raises(ValueError, match="sim must be one of"):
        Conditions(sim="carla")
    assert Conditions(sim="sumo").header()["sim"] == "sumo"


def test_the_ablation_command_runs_with_sumo(tmp_path: pathlib.Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "abl"
    args = ["experiment", "ablation", "--trials", "1", "--rates", "1.0", "--workers", "1",
            "--sim", "sumo", "--out", str(out), "--json"]  # fmt: skip
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sim"] == "sumo" and len(doc["configs"]) == 4
    replay = ["experiment", "replay", "--seed", "3", "--penetration", "0.5", "--sim", "sumo"]
    assert main([*replay, "--out", str(tmp_path / "r")]) == 2
