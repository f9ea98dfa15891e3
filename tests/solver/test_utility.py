"""The potential: exact-potential identity, analytic derivatives, named terms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.curvature import hessian
from solver.geometry import default_map
from solver.problem import build_problem, zone_depth
from solver.utility import (
    constraint_jacobian,
    evaluate,
    individual_utility,
    objective,
    potential,
    potential_terms,
    ttcp_reward,
)
from tests.helpers import central_diff, random_case, random_problem

MAP = default_map()
seeds = st.integers(0, 2**32 - 1)


@given(seeds, st.integers(2, 8))
def test_exact_potential_identity(seed: int, n: int) -> None:
    """phi = 1, one alpha and beta for all: a unilateral change of a_i changes u_i and S
    equally (Eq. 5), for random scenarios, vehicles and action pairs."""
    rng = np.random.default_rng(seed)
    pr = random_problem(MAP, rng, n)
    a = rng.uniform(-4, 2, (n, pr.horizon.steps))
    i = int(rng.integers(n))
    b = a.copy()
    b[i] = rng.uniform(-4, 2, pr.horizon.steps)
    du = individual_utility(pr, b, i) - individual_utility(pr, a, i)
    ds = potential(pr, b) - potential(pr, a)
    assert du == pytest.approx(ds, rel=1e-9, abs=1e-9 * max(1.0, abs(potential(pr, a))))


def test_identity_is_not_claimed_with_unequal_weights() -> None:
    """With per-vehicle phi and beta the game is only weighted: the identity fails."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        pr = random_problem(MAP, rng, 6, equal_weights=False)
        if pr.n_zone_rows:
            break
    a = rng.uniform(-4, 2, (6, 8))
    i = int(pr.zi[0])
    b = a.copy()
    b[i] = rng.uniform(-4, 2, 8)
    du = individual_utility(pr, b, i) - individual_utility(pr, a, i)
    ds = potential(pr, b) - potential(pr, a)
    assert abs(du - ds) > 1e-6


@settings(max_examples=40)
@given(seeds, st.integers(1, 8), st.booleans())
def test_gradient_matches_finite_differences(seed: int, n: int, equal: bool) -> None:
    rng = np.random.default_rng(seed)
    pr = random_problem(MAP, rng, n, equal_weights=equal)
    a = rng.uniform(-4, 2, (n, pr.horizon.steps))
    _, g = objective(pr, a)
    num = central_diff(lambda v: objective(pr, v)[0], a)[0].reshape(a.shape)
    scale = max(1.0, float(np.max(np.abs(g))))
    assert np.max(np.abs(num - g)) / scale < 1e-6


@settings(max_examples=25)
@given(seeds, st.integers(1, 6))
def test_hessian_matches_finite_differences_of_the_gradient(seed: int, n: int) -> None:
    """Exact where the residuals are inactive (the Gauss-Newton parts vanish there)."""
    pr, a, rng = random_case(MAP, seed, n, (-1.0, 1.0))
    if evaluate(pr, a).penalty > 0:
        pr = build_problem(MAP, np.zeros(1, dtype=int), np.array([10.0]), np.array([5.0]))
        a = rng.uniform(-1, 1, (1, pr.horizon.steps))
    hm = hessian(pr, a)
    num = central_diff(lambda v: objective(pr, v)[1], a)
    assert np.max(np.abs(hm - hm.T)) < 1e-9
    assert np.max(np.abs(num - hm)) / max(1.0, float(np.max(np.abs(hm)))) < 1e-5


@settings(max_examples=25)
@given(seeds, st.integers(2, 8))
def test_convexified_hessian_is_positive_semidefinite(seed: int, n: int) -> None:
    pr, a, _ = random_case(MAP, seed, n)
    hm = hessian(pr, a, convex=True)
    assert np.min(np.linalg.eigvalsh(hm)) >= -1e-8 * max(1.0, float(np.max(np.abs(hm))))


@settings(max_examples=20)
@given(seeds, st.integers(2, 6))
def test_constraint_jacobian_matches_finite_differences(seed: int, n: int) -> None:
    pr, a, rng = random_case(MAP, seed, n)
    c, jac = constraint_jacobian(pr, a)
    cols = rng.choice(a.size, size=min(6, a.size), replace=False)
    num = central_diff(lambda v: constraint_jacobian(pr, v)[0], a, cols)
    np.testing.assert_allclose(num, jac[:, cols], atol=1e-5)
    assert c.shape[0] == jac.shape[0]


finite_m = st.floats(-20.0, 20.0, allow_nan=False)


@given(finite_m, finite_m)
def test_zone_depth_has_the_true_boundary_and_never_reads_less(m_i: float, m_j: float) -> None:
    """Zero exactly when a vehicle is outside (else a vehicle waiting just before its
    zone counts as inside and the pair deadlocks), never below the min inside (else a
    real co-occupancy reads as less and two vehicles share the zone), and both
    vehicles pushed by it, with the exact slopes."""
    depth, w_i, w_j = zone_depth(np.array([m_i]), np.array([m_j]))
    true = min(m_i, m_j)
    if true <= 0.0:
        assert depth[0] == 0.0
    else:
        assert true - 1e-12 <= depth[0] <= 2.0 * true + 1e-12
    if true > 1e-3:
        assert w_i[0] > 0.0 and w_j[0] > 0.0
        h = 1e-7 * max(1.0, true)
        up_i, _, _ = zone_depth(np.array([m_i + h]), np.array([m_j]))
        dn_i, _, _ = zone_depth(np.array([m_i - h]), np.array([m_j]))
        up_j, _, _ = zone_depth(np.array([m_i]), np.array([m_j + h]))
        dn_j, _, _ = zone_depth(np.array([m_i]), np.array([m_j - h]))
        assert (up_i[0] - dn_i[0]) / (2 * h) == pytest.approx(w_i[0], rel=1e-5, abs=1e-7)
        assert (up_j[0] - dn_j[0]) / (2 * h) == pytest.approx(w_j[0], rel=1e-5, abs=1e-7)
    assert 0.0 <= w_i[0] <= 2.0 and 0.0 <= w_j[0] <= 2.0
    same, _, _ = zone_depth(np.array([m_i]), np.array([m_i]))
    assert same[0] == pytest.approx(max(m_i, 0.0), abs=1e-12)


def test_named_terms_sum_to_the_potential() -> None:
    rng = np.random.default_rng(7)
    pr = random_problem(MAP, rng, 6)
    a = rng.uniform(-4, 2, (6, 8))
    terms = potential_terms(pr, a)
    assert set(terms) == {"acceleration", "progress", "comfort", "smoothness", "ttcp"}
    assert sum(terms.values()) == pytest.approx(potential(pr, a), rel=1e-12)


def test_a_passed_pair_scores_the_cap() -> None:
    """The literal reading (a passed pair scores 0) deadlocks: passing must not be
    punished, so once either vehicle is past the conflict point the pair scores C."""
    p = build_problem(MAP, np.zeros(1, dtype=int), np.zeros(1), np.ones(1)).params
    passed = ttcp_reward(np.array([-5.0]), np.array([8.0]), np.array([3.0]), np.array([8.0]), p)
    assert passed[0] == pytest.approx(p.ttcp_cap_s, rel=1e-3)
    tight = ttcp_reward(np.array([10.0]), np.array([8.0]), np.array([10.0]), np.array([8.0]), p)
    assert tight[0] < 0.1


def test_problem_rejects_malformed_input() -> None:
    with pytest.raises(ValueError):
        build_problem(MAP, np.array([0, 99]), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError):
        build_problem(MAP, np.array([0]), np.array([np.nan]), np.zeros(1))
