"""The one trial runner: a Trial is a value, and its result depends on nothing else."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from clients.drivers import DriverParams
from lab.trial import NO_RSU, Conditions, Trial, map_cases, replay, run_trial


def test_a_trial_is_a_value_whatever_the_order_of_its_options() -> None:
    a = Trial("apg", 0.5, 3, (("use_shapley", False), ("use_bp", True)))
    b = Trial("apg", 0.5, 3, (("use_bp", True), ("use_shapley", False)))
    assert a == b and hash(a) == hash(b) and pickle.loads(pickle.dumps(a)) == a
    assert a.option("use_shapley") is False and a.human == DriverParams()
    assert a != dataclasses.replace(a, human=DriverParams(ticket_reach_m=5.0))
    with pytest.raises(KeyError):
        Trial("fcfs", 0.5, 3).option("use_bp")
    with pytest.raises(ValueError, match="method must be one of"):
        Trial("nope", 0.5, 3)
    assert Trial(NO_RSU, 0.5, 3).planner(None) is None  # type: ignore[arg-type]


def test_a_trial_gives_the_same_result_in_any_process() -> None:
    """DESIGN.md section 6: the runner is a pure function of the trial, so the worker
    processes of map_cases give what a run in this process gives, in order."""
    trials = [Trial(NO_RSU, 0.0, 1), Trial("fcfs", 0.5, 2)]
    here = [run_trial(t) for t in trials]
    ticks: list[int] = []
    there = map_cases(run_trial, trials, workers=2, progress=lambda: ticks.append(1))
    assert repr(there) == repr(here) and len(ticks) == 2  # repr: NaN equals NaN
    assert [r.trial for r in here] == trials
    r = here[1]
    assert r.success == (not r.collided and r.cleared) and r.penetration == 0.5
    assert not r.pet_s or r.min_pet_s == min(r.pet_s)


def test_conditions_are_checked_recorded_and_applied() -> None:
    cond = Conditions("paper", "field", "rsu-only", "600VPH/120s", "rss")
    assert cond.demand == "600vph"  # one spelling
    assert Conditions.of(cond.header()) == cond
    assert Conditions.of({"trials": 100}) == Conditions()  # a run from before them
    trial = cond.apply(Trial("apg", 0.5, 3))
    assert (trial.humans, trial.sensing, trial.cavs, trial.demand, trial.follow) == (
        "paper", "field", "rsu-only", "600vph", "rss")  # fmt: skip
    for bad in ({"humans": "reckless"}, {"sensing": "telepathy"}, {"cavs": "armoured"},
                {"demand": "a crowd"}, {"follow": "close"}):  # fmt: skip
        with pytest.raises(ValueError):
            Conditions(**bad)
        with pytest.raises(ValueError):
            Trial("apg", 0.5, 3, **bad)


def test_the_follow_condition_reaches_the_apg_and_only_it() -> None:
    from solver.geometry import default_map
    from solver.problem import RSS_FOLLOW

    imap = default_map()
    rss = Trial("apg", 0.5, 3, follow="rss").planner(imap)
    fixed = Trial("apg", 0.5, 3).planner(imap)
    assert {k: getattr(rss.config.params, k) for k in RSS_FOLLOW} == RSS_FOLLOW  # type: ignore[union-attr]
    assert fixed.config.params.follow_response_s == 0.0  # type: ignore[union-attr]
    assert Trial("fcfs", 0.5, 3, follow="rss").planner(imap) is not None  # keeps its own gap


def test_a_trial_runs_its_demand() -> None:
    """A denser batch puts its vehicles on the map; a flow's run lasts its duration plus
    a minute, and every vehicle that arrived is counted in the throughput."""
    dense = replay(Trial(NO_RSU, 0.0, 2, demand="16"))
    assert dense.result.s_m.shape[1] == 16 and len(dense.scenario.vehicles) == 16
    flow = replay(Trial(NO_RSU, 0.0, 1, demand="300vph/30s"))
    res = flow.result
    arrived = np.array([v.arrive_s for v in flow.scenario.vehicles])
    assert res.entered_s is not None
    got_on = ~np.isnan(res.entered_s)
    assert got_on.any() and np.all(res.entered_s[got_on] >= arrived[got_on] - 1e-9)
    assert res.times[-1] <= 90.0 + 1e-9
    out = int(np.count_nonzero(~np.isnan(res.box_exit_s)))
    r = run_trial(Trial(NO_RSU, 0.0, 1, demand="300vph/30s"))
    assert r.throughput_vph == pytest.approx(3600 * out / res.time_s)
