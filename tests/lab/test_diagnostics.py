"""The diagnostics of BP and Shapley: the recorder changes nothing, the AUC is the
Mann-Whitney one, and a tiny run yields every figure with its traces."""

from __future__ import annotations

import json
import pathlib

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from clients.scenario import sample_scenario
from clients.world import drivers_for, run_closed_loop
from lab.diagnostics import HORIZONS_S, Recorder, auc, diagnose, write_diagnostics
from solver.apg import APGPlanner
from solver.geometry import default_map

MAP = default_map()


def test_the_recorder_keeps_every_plan_and_changes_nothing() -> None:
    sc = sample_scenario(MAP, 1, penetration=0.5)
    plain = run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 1), time_limit_s=5.0)
    rec = Recorder(APGPlanner(MAP))
    recorded = run_closed_loop(MAP, sc, rec, drivers_for(sc, 1), time_limit_s=5.0)
    assert np.array_equal(plain.s_m, recorded.s_m)
    assert len(rec.plans) == recorded.rsu_ticks > 0


@given(st.lists(st.floats(-5, 5), min_size=1, max_size=20),
       st.lists(st.floats(-5, 5), min_size=1, max_size=20))  # fmt: skip
def test_auc_is_the_share_of_pairs_ranked_right(pos: list[float], neg: list[float]) -> None:
    pairs = [(p > n) + 0.5 * (p == n) for p in pos for n in neg]
    assert np.isclose(auc(pos, neg), np.mean(pairs))
    assert np.isclose(auc(pos, neg) + auc(neg, pos), 1.0)


def test_a_tiny_diagnosis_has_traces_errors_and_separation(tmp_path: pathlib.Path) -> None:
    doc = diagnose(trials=1, seed=0, rates=(0.375,))
    on, off = doc["cases"]
    assert on.trial.option("use_bp") and not off.trial.option("use_bp")
    assert on.humans and {h.vehicle_id for h in on.humans} == {h.vehicle_id for h in off.humans}
    for h in on.humans:
        assert h.alpha.shape == (h.times_s.size, 3) and h.error_m.shape[1] == len(HORIZONS_S)
        assert np.all(np.diff(h.times_s) > 0) and np.nanmax(h.error_m) < 50.0
    # without BP the estimates never move from the prior
    assert all(np.all(h.beta == h.beta[0]) for h in off.humans)
    assert doc["prediction"]["1s"]["humans"] == len(on.humans)
    written = write_diagnostics(doc, tmp_path)
    assert {p.name for p in written} == {"results.md", "results.json", "estimates.png",
                                         "prediction.png", "phi.png"}  # fmt: skip
    assert "Wilcoxon" in (tmp_path / "results.md").read_text()
    assert json.loads((tmp_path / "results.json").read_text())["separation"]["at_s"] == 6.0
