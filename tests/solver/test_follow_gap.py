"""The follow distance (docs/solver.md, "The follow distance"): kept at the tick, it
lets the follower stop behind a leader that brakes as hard as it can at once, with the
follower braking only after its response time."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.geometry import default_map
from solver.problem import RSS_FOLLOW, Params, build_problem, follow_gap

RSS = Params(**RSS_FOLLOW)

SPEED = st.floats(0.0, 15.0)


def _min_gap(gap0: float, vf: float, vl: float, p: Params) -> float:
    """The smallest gap over time [m] when the leader brakes at its hardest from t = 0
    and the follower keeps its speed for its response time, then brakes at its own."""
    t = np.linspace(0.0, 20.0, 40001)
    s_l = np.where(t < vl / p.lead_brake_mps2, vl * t - 0.5 * p.lead_brake_mps2 * t * t,
                   vl * vl / (2 * p.lead_brake_mps2))  # fmt: skip
    tb = np.maximum(t - p.follow_response_s, 0.0)
    run = vf * np.minimum(t, p.follow_response_s)
    s_f = run + np.where(tb < vf / p.follow_brake_mps2,
                         vf * tb - 0.5 * p.follow_brake_mps2 * tb * tb,
                         vf * vf / (2 * p.follow_brake_mps2))  # fmt: skip
    return float(np.min(gap0 + s_l - s_f))


@settings(max_examples=300, deadline=None)
@given(SPEED, SPEED)
def test_a_follower_at_the_gap_stops_behind_a_leader_braking_its_hardest(
    vf: float, vl: float
) -> None:
    p = RSS
    need = float(follow_gap(p, vf, vl))
    assert need >= p.follow_gap_m
    assert _min_gap(need, vf, vl, p) >= p.follow_gap_m - 1e-3  # the grid's resolution
    # and it is the least such gap: a metre less, and a fast follower closes below d0
    if need > p.follow_gap_m + 1.0:
        assert _min_gap(need - 1.0, vf, vl, p) < p.follow_gap_m


@settings(max_examples=200, deadline=None)
@given(SPEED, SPEED, st.floats(0.0, 5.0))
def test_the_gap_grows_with_the_followers_speed_and_shrinks_with_the_leaders(
    vf: float, vl: float, dv: float
) -> None:
    p = RSS
    assert follow_gap(p, vf + dv, vl) >= follow_gap(p, vf, vl)
    assert follow_gap(p, vf, vl + dv) <= follow_gap(p, vf, vl)
    fixed = Params()  # the default: the fixed gap
    assert follow_gap(fixed, vf, vl) == fixed.follow_gap_m


def test_the_problem_asks_each_follow_row_for_the_gap_at_its_speeds() -> None:
    imap = default_map()
    sn = imap.route_index("S", "N")
    # a follower at 10 m/s 15 m behind a leader at 2 m/s, the same route
    prob = build_problem(imap, [sn, sn], [20.0, 35.0], [10.0, 2.0], params=RSS)
    assert prob.n_follow_rows == 1
    want = float(follow_gap(RSS, 10.0, 2.0))
    assert prob.f_gap[0] == want and want > 15.0  # 6 + 3 + 12.5 - 0.33
    # the deficit already there is the row's slack: the plan is asked for no worse
    assert abs(prob.f_slack[0] - (want - 15.0)) < 1e-6
    fixed = build_problem(imap, [sn, sn], [20.0, 35.0], [10.0, 2.0])
    assert fixed.f_gap.tolist() == [6.0] and fixed.f_slack.tolist() == [0.0]  # the fixed gap
