"""Shapley values: closed form vs the Eq. 6 oracle, the axioms, sampling, supernodes, weights."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from solver.shapley import (
    MAX_EXACT_PLAYERS,
    all_coalitions,
    batches_by_key,
    exact_shapley,
    pairwise_shapley,
    pairwise_value_fn,
    sample_shapley,
    supernode_shapley,
    table_value_fn,
    weights_from_shapley,
)

FINITE = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def pairwise_games(
    draw: st.DrawFn, min_n: int = 1, max_n: int = 10
) -> tuple[np.ndarray, np.ndarray | None]:
    n = draw(st.integers(min_n, max_n))
    a = draw(arrays(np.float64, (n, n), elements=FINITE))
    w = a + a.T
    np.fill_diagonal(w, 0.0)
    singleton = draw(st.none() | arrays(np.float64, (n,), elements=FINITE))
    return w, singleton


@st.composite
def tables(draw: st.DrawFn, min_n: int = 1, max_n: int = 6) -> np.ndarray:
    """A random set function on ``n`` players: its values on all 2^n bit masks."""
    n = draw(st.integers(min_n, max_n))
    return draw(arrays(np.float64, (1 << n,), elements=FINITE))


def n_of(table: np.ndarray) -> int:
    return table.size.bit_length() - 1


def swap_bits(k: np.ndarray, i: int, j: int) -> np.ndarray:
    bi, bj = (k >> i) & 1, (k >> j) & 1
    x = bi ^ bj
    return k ^ ((x << i) | (x << j))


def spatial_game(rng: np.random.Generator, n: int) -> np.ndarray:
    """Risk pair terms (<= 0) of vehicles on a lane: strong near each other and the centre."""
    x = np.sort(rng.uniform(-60.0, 60.0, n))  # position [m], 0 = conflict zone
    near = np.exp(-np.abs(x[:, None] - x[None, :]) / 15.0)
    central = np.exp(-(x[:, None] ** 2 + x[None, :] ** 2) / (2 * 25.0**2))
    noise = rng.uniform(0.5, 1.5, (n, n))
    w = -near * central * (noise + noise.T) / 2
    np.fill_diagonal(w, 0.0)
    return w


# --------------------------------------------------------------------------- closed form


@given(pairwise_games())
def test_closed_form_matches_enumeration(game: tuple[np.ndarray, np.ndarray | None]) -> None:
    w, singleton = game
    n = w.shape[0]
    exact = exact_shapley(pairwise_value_fn(w, singleton), n)
    np.testing.assert_allclose(pairwise_shapley(w, singleton), exact, rtol=1e-9, atol=1e-9)


def test_pairwise_value_fn_values() -> None:
    w = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 4.0], [2.0, 4.0, 0.0]])
    v = pairwise_value_fn(w, np.array([10.0, 20.0, 30.0]))
    masks = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 0, 1], [1, 1, 1]], dtype=bool)
    np.testing.assert_allclose(v(masks), [0.0, 10.0, 31.0, 42.0, 67.0])
    np.testing.assert_allclose(pairwise_shapley(w), [1.5, 2.5, 3.0])


def test_exact_matches_a_hand_computed_game() -> None:
    # glove game: player 0 holds a left glove, 1 and 2 right gloves; a pair is worth 1
    table = np.array([0, 0, 0, 1, 0, 1, 0, 1], dtype=float)
    np.testing.assert_allclose(exact_shapley(table_value_fn(table), 3), [2 / 3, 1 / 6, 1 / 6])


def test_exact_calls_value_fn_once() -> None:
    calls: list[int] = []
    inner = pairwise_value_fn(spatial_game(np.random.default_rng(0), 8))

    def counted(masks: np.ndarray) -> np.ndarray:
        calls.append(masks.shape[0])
        return inner(masks)

    exact_shapley(counted, 8)
    assert calls == [256]


# --------------------------------------------------------------------------- axioms (Eqs. 7-10)


@given(tables())
def test_efficiency(table: np.ndarray) -> None:
    phi = exact_shapley(table_value_fn(table), n_of(table))
    assert math.isclose(phi.sum(), table[-1] - table[0], rel_tol=1e-9, abs_tol=1e-9)


@given(tables(min_n=2), st.data())
def test_symmetry(table: np.ndarray, data: st.DataObject) -> None:  # Eq. 9
    n = n_of(table)
    i, j = data.draw(st.lists(st.integers(0, n - 1), min_size=2, max_size=2, unique=True))
    ks = np.arange(1 << n)
    symmetric = table + table[swap_bits(ks, i, j)]  # v(K) = v(K with i and j swapped)
    phi = exact_shapley(table_value_fn(symmetric), n)
    assert math.isclose(phi[i], phi[j], rel_tol=1e-9, abs_tol=1e-9)


@given(tables(), st.data())
def test_null_player(table: np.ndarray, data: st.DataObject) -> None:  # Eq. 10
    n = n_of(table)
    k = data.draw(st.integers(0, n - 1))
    ks = np.arange(1 << n)
    blind = table[ks & ~(1 << k)]  # v(K) = v(K - {k}): k never changes anything
    phi = exact_shapley(table_value_fn(blind), n)
    assert phi[k] == pytest.approx(0.0, abs=1e-12)
    assert math.isclose(phi.sum(), blind[-1] - blind[0], rel_tol=1e-9, abs_tol=1e-9)


@given(tables(min_n=3, max_n=3), tables(min_n=3, max_n=3), FINITE, FINITE)
def test_linearity(t1: np.ndarray, t2: np.ndarray, a: float, b: float) -> None:  # Eq. 7
    phi1 = exact_shapley(table_value_fn(t1), 3)
    phi2 = exact_shapley(table_value_fn(t2), 3)
    combined = exact_shapley(table_value_fn(a * t1 + b * t2), 3)
    np.testing.assert_allclose(combined, a * phi1 + b * phi2, rtol=1e-9, atol=1e-8)


# --------------------------------------------------------------------------- sampling


def test_sampling_close_at_4000_permutations() -> None:
    table = np.random.default_rng(3).normal(size=1 << 7)
    exact = exact_shapley(table_value_fn(table), 7)
    est, se = sample_shapley(table_value_fn(table), 7, 4000, np.random.default_rng(4))
    err = np.abs(est - exact)
    assert err.max() < 0.1
    assert np.all(err <= 4.0 * se)
    assert np.all(se < 0.05)


def test_sampling_error_shrinks_with_permutations() -> None:
    table = np.random.default_rng(5).normal(size=1 << 6)
    exact = exact_shapley(table_value_fn(table), 6)
    err: dict[int, float] = {}
    se: dict[int, float] = {}
    for n_perm in (64, 1024, 16384):
        runs = [
            sample_shapley(table_value_fn(table), 6, n_perm, np.random.default_rng(seed))
            for seed in range(6)
        ]
        err[n_perm] = float(np.mean([np.abs(e - exact).mean() for e, _ in runs]))
        se[n_perm] = float(np.mean([s.mean() for _, s in runs]))
    assert err[64] > err[1024] > err[16384]
    assert se[64] > se[1024] > se[16384]
    # 16x the permutations: error and standard error about 4x smaller
    assert se[64] / se[1024] == pytest.approx(4.0, rel=0.25)


def test_sampling_replays_from_seed_and_batches() -> None:
    f = table_value_fn(np.random.default_rng(6).normal(size=1 << 5))
    a = sample_shapley(f, 5, 200, np.random.default_rng(7))
    b = sample_shapley(f, 5, 200, np.random.default_rng(7), max_masks=30)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])

    calls: list[int] = []

    def counted(masks: np.ndarray) -> np.ndarray:
        calls.append(masks.shape[0])
        return f(masks)

    sample_shapley(counted, 5, 200, np.random.default_rng(7), max_masks=600)
    assert len(calls) == 2  # 100 antithetic pairs of 12 prefixes, 50 pairs per call
    assert sum(calls) == 100 * 2 * 6


def test_antithetic_sampling_is_exact_for_pairwise_games() -> None:
    # an order and its reverse see every pair term once between them
    w = spatial_game(np.random.default_rng(8), 20)
    s = np.random.default_rng(9).normal(size=20)
    est, se = sample_shapley(pairwise_value_fn(w, s), 20, 4, np.random.default_rng(10))
    np.testing.assert_allclose(est, pairwise_shapley(w, s), atol=1e-12)
    assert np.all(se < 1e-12)


# --------------------------------------------------------------------------- supernodes (Eq. 12)


@given(tables())
def test_singleton_batches_are_exact(table: np.ndarray) -> None:
    n = n_of(table)
    f = table_value_fn(table)
    batches = [[i] for i in range(n)]
    np.testing.assert_allclose(
        supernode_shapley(f, n, batches), exact_shapley(f, n), rtol=1e-9, atol=1e-9
    )


@given(tables(), st.integers(1, 6), st.randoms(use_true_random=False))
def test_supernode_efficiency(table: np.ndarray, size: int, rnd: random.Random) -> None:
    n = n_of(table)
    order = list(range(n))
    rnd.shuffle(order)
    batches = [order[k : k + size] for k in range(0, n, size)]
    phi = supernode_shapley(table_value_fn(table), n, batches)
    assert math.isclose(phi.sum(), table[-1] - table[0], rel_tol=1e-9, abs_tol=1e-8)


def test_supernode_error_grows_with_batch_size() -> None:
    n, seeds = 12, 8
    lane = np.repeat([0, 1], n // 2)  # two lanes, each ordered by position
    mean_err = {1: 0.0, 2: 0.0, 4: 0.0}
    for seed in range(seeds):
        w = spatial_game(np.random.default_rng(seed), n)
        exact = pairwise_shapley(w)
        for size in mean_err:
            approx = supernode_shapley(pairwise_value_fn(w), n, batches_by_key(lane, size))
            mean_err[size] += float(np.abs(approx - exact).mean()) / seeds
    assert mean_err[1] < 1e-12
    assert mean_err[4] > mean_err[2] > mean_err[1]


def test_supernode_redistribution_rule() -> None:
    # v(K) = sum of singleton worth + 1 per member pair; one batch of all three
    s = np.array([1.0, 2.0, 3.0])
    w = np.ones((3, 3)) - np.eye(3)
    phi = supernode_shapley(pairwise_value_fn(w, s), 3, [[0, 1, 2]])
    np.testing.assert_allclose(phi, 9.0 * s / 6.0)  # positive singletons: proportional
    phi = supernode_shapley(pairwise_value_fn(w, -s), 3, [[0, 1, 2]])
    np.testing.assert_allclose(phi, np.full(3, -1.0))  # non-positive sum: equal split
    phi = supernode_shapley(pairwise_value_fn(-w), 3, [[2], [0, 1]])
    np.testing.assert_allclose(phi, [-1.0, -1.0, -1.0])


def test_batches_by_key() -> None:
    keys = np.array([3, 3, 1, 3, 1, 3, 3, 7])
    assert batches_by_key(keys, 2) == [[0, 1], [3, 5], [6], [2, 4], [7]]
    assert batches_by_key(keys, 1) == [[i] for i in [0, 1, 3, 5, 6, 2, 4, 7]]
    assert batches_by_key(keys, 10) == [[0, 1, 3, 5, 6], [2, 4], [7]]
    assert batches_by_key(np.array(["a", "b", "a"]), 4) == [[0, 2], [1]]


# --------------------------------------------------------------------------- weights


@given(arrays(np.float64, st.integers(1, 30), elements=st.floats(-50.0, 0.0)))
def test_weights_mean_one_and_order(shap: np.ndarray) -> None:
    w, phi = weights_from_shapley(shap, floor=0.2)
    assert w.mean() == pytest.approx(1.0)
    assert phi.mean() == pytest.approx(1.0)
    assert np.all(w >= 0.0) and np.all(phi >= 0.2 - 1e-12)
    impact = -shap
    total = impact.sum()
    if total > 1e-9:
        above = impact[:, None] > impact[None, :]  # larger impact ...
        assert np.all((w[:, None] >= w[None, :])[above])  # ... never a smaller weight
        assert np.all((phi[:, None] >= phi[None, :])[above])
        clear = impact[:, None] - impact[None, :] > 1e-9 * total
        assert np.all((w[:, None] > w[None, :])[clear])
        assert np.all((phi[:, None] > phi[None, :])[clear])


def test_weights_null_player_and_positive_values() -> None:
    w, phi = weights_from_shapley(np.array([0.0, -1.0, -2.0, 0.3]), floor=0.1)
    np.testing.assert_allclose(w, [0.0, 4 / 3, 8 / 3, 0.0])
    np.testing.assert_allclose(phi, 0.1 + 0.9 * w)
    assert phi[0] == pytest.approx(0.1)


def test_weights_all_zero_gives_ones() -> None:
    w, phi = weights_from_shapley(np.zeros(5))
    np.testing.assert_array_equal(w, np.ones(5))
    np.testing.assert_array_equal(phi, np.ones(5))


def test_weights_from_a_departing_vehicle() -> None:
    # vehicle 3 has left: it shares no risk term with anyone (null player, Eq. 10)
    w = spatial_game(np.random.default_rng(11), 4)
    w[3, :] = w[:, 3] = 0.0
    w[0, 1] = w[1, 0] = w[0, 2] = w[2, 0] = -2.0  # 0 sits in a contested zone
    raw, phi = weights_from_shapley(pairwise_shapley(w))
    assert raw[3] == 0.0 and phi[3] == pytest.approx(0.1)
    assert raw[0] == raw.max()


# --------------------------------------------------------------------------- validation


def test_invalid_inputs_raise() -> None:
    with pytest.raises(ValueError, match="symmetric"):
        pairwise_value_fn(np.array([[0.0, 1.0], [2.0, 0.0]]))
    with pytest.raises(ValueError, match="diagonal"):
        pairwise_shapley(np.eye(2))
    with pytest.raises(ValueError, match="square"):
        pairwise_shapley(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="square"):
        pairwise_shapley(np.zeros((0, 0)))
    with pytest.raises(ValueError, match="singleton"):
        pairwise_shapley(np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        pairwise_shapley(np.array([[0.0, np.nan], [np.nan, 0.0]]))
    f = pairwise_value_fn(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="n must be >= 1"):
        exact_shapley(f, 0)
    with pytest.raises(ValueError, match="n <= 12"):
        exact_shapley(pairwise_value_fn(np.zeros((13, 13))), MAX_EXACT_PLAYERS + 1)
    with pytest.raises(ValueError, match="n <= 12"):
        all_coalitions(13)
    with pytest.raises(ValueError, match="masks must have shape"):
        exact_shapley(f, 4)
    with pytest.raises(ValueError, match="value_fn must return shape"):
        exact_shapley(lambda m: np.zeros(3), 3)
    with pytest.raises(ValueError, match="non-finite"):
        exact_shapley(lambda m: np.full(m.shape[0], np.inf), 2)
    with pytest.raises(ValueError, match="n_perm"):
        sample_shapley(f, 3, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="partition"):
        supernode_shapley(f, 3, [[0, 1], [1, 2]])
    with pytest.raises(ValueError, match="partition"):
        supernode_shapley(f, 3, [[0, 1]])
    with pytest.raises(ValueError, match="outside"):
        supernode_shapley(f, 3, [[0, 1, 3]])
    with pytest.raises(ValueError, match="empty"):
        supernode_shapley(f, 3, [[0, 1, 2], []])
    with pytest.raises(ValueError, match="at most 12 batches"):
        supernode_shapley(pairwise_value_fn(np.zeros((13, 13))), 13, [[i] for i in range(13)])
    with pytest.raises(ValueError, match="max_size"):
        batches_by_key(np.zeros(3), 0)
    with pytest.raises(ValueError, match="keys"):
        batches_by_key(np.zeros((2, 2)), 2)
    with pytest.raises(ValueError, match="floor"):
        weights_from_shapley(np.zeros(3), floor=1.5)
    with pytest.raises(ValueError, match="shap"):
        weights_from_shapley(np.zeros(0))
    with pytest.raises(ValueError, match="table"):
        table_value_fn(np.zeros(6))


def test_all_coalitions_are_bit_masks() -> None:
    masks = all_coalitions(3)
    assert masks.shape == (8, 3) and masks.dtype == bool
    np.testing.assert_array_equal(masks @ (1 << np.arange(3)), np.arange(8))
