"""The MCTS baseline: the search itself — it picks the order a brute-force evaluation
with the same score ranks best (what every baseline keeps is in ``test_baselines.py``)."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from clients.scenario import sample_scenario
from solver.baselines.mcts import MctsPlanner
from solver.geometry import default_map
from tests.solver.baselines.helpers import snap, snapshots

MAP = default_map()


@pytest.mark.parametrize(
    ("s_a", "v_a", "s_b", "v_b", "expected"),
    [
        (60.0, 8.0, 45.0, 8.0, ("a", "b")),  # a nearer
        (45.0, 6.0, 62.0, 10.0, ("b", "a")),  # b nearer and faster
        (75.0, 1.0, 55.0, 10.0, ("b", "a")),  # a nearer but crawling
    ],
)
def test_two_cavs_the_search_picks_the_brute_force_best_order(
    s_a: float, v_a: float, s_b: float, v_b: float, expected: tuple[str, str]
) -> None:
    vehicles = [snap("a", "S-N", s_a, v_a), snap("b", "W-E", s_b, v_b)]
    pl = MctsPlanner(MAP)
    plan = pl.plan(vehicles, 0.0)
    scorer, members = pl.scorer(vehicles)
    assert members.tolist() == [0, 1]
    cost = scorer.cost(np.array([[0, 1], [1, 0]]))
    assert abs(cost[0] - cost[1]) > 0.1  # the case decides something
    best = ("a", "b") if cost[0] < cost[1] else ("b", "a")
    assert pl.last_search is not None
    assert pl.last_search.order == best
    assert best == expected
    assert pl.last_search.cost_s == pytest.approx(cost.min())
    assert pl.last_search.rollouts == 2  # both orders scored, nothing left to search
    first, second = (0, 1) if best == ("a", "b") else (1, 0)
    v_first = vehicles[first].v_mps
    assert plan.first_accel[first] == pytest.approx(min(2.0, (10.0 - v_first) / 0.5))  # +2
    assert plan.first_accel[second] < 0.0  # brakes until its turn


def test_on_six_vehicles_the_search_finds_the_brute_force_optimum() -> None:
    sc = sample_scenario(MAP, 2, 8, penetration=1.0)
    vehicles = snapshots(sc)
    pl = MctsPlanner(MAP)
    pl.plan(vehicles, 0.0)
    scorer, _ = pl.scorer(vehicles)
    assert scorer.m == 6
    perms = np.array(list(itertools.permutations(range(scorer.m))))
    pos = np.argsort(perms, axis=1)
    legal = np.ones(len(perms), dtype=bool)
    for f in range(scorer.m):
        for lead in scorer.leaders[f]:
            legal &= pos[:, lead] < pos[:, f]  # lane leaders first
    best = scorer.cost(perms[legal]).min()
    assert pl.last_search is not None
    assert pl.last_search.cost_s == pytest.approx(best)


def test_the_search_replays_from_its_seed() -> None:
    vehicles = snapshots(sample_scenario(MAP, 0, 8, penetration=0.5))
    a = MctsPlanner(MAP, iterations=200).plan(vehicles, 0.0)
    b = MctsPlanner(MAP, iterations=200).plan(vehicles, 0.0)
    np.testing.assert_array_equal(a.accel, b.accel)


def test_a_deadline_already_passed_still_returns_a_scored_plan() -> None:
    vehicles = snapshots(sample_scenario(MAP, 0, 8, penetration=1.0))
    pl = MctsPlanner(MAP)
    plan = pl.plan(vehicles, 0.0, deadline_s=time.monotonic() - 1.0)
    assert pl.last_search is not None and 0 < pl.last_search.rollouts <= pl.batch
    assert np.all(np.isfinite(plan.accel))
