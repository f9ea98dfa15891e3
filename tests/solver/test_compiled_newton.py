"""The compiled projected Newton loop (solver.optimize._compiled) against its Python
reference (the same method with ``compiled=False``)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.geometry import default_map
from solver.optimize import minimize
from tests.helpers import random_problem

MAP = default_map()


def _case(seed: int) -> tuple[object, np.ndarray, dict[str, object]]:
    """A random problem near the box, a random start, random safeguard options."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 13))
    pr = random_problem(MAP, rng, n, equal_weights=bool(seed % 2))
    x0 = rng.uniform(-3.0, 2.0, (n, pr.horizon.steps))
    opts = {
        "maxiter": 25,
        "hessian_every": int(rng.integers(1, 3)),
        "hold_outward": bool(rng.integers(0, 2)),
        "lm_retries": int(rng.integers(0, 3)),
    }
    return pr, x0, opts


def _at_start(pr: object, x0: np.ndarray) -> float:
    """The penalised objective at the (clipped) start: a solve that stops at once."""
    return minimize(pr, x0, options={"gtol": 1e30}).penalised


def test_the_compiled_loop_takes_the_references_decisions() -> None:
    """On 200 seeded problems the compiled loop makes the reference's decisions
    (iterations, evaluations, stop reason) and ends at its iterate, objective and
    damping to 1e-6.  They differ
    only in rounding (their own Cholesky, sums in loop order), which an iteration on an
    almost singular block can amplify into another shift and another path: measured,
    2 of 300 seeds diverge; allowed here, 4 of 200, and a diverged one still descends."""
    same, diverged = 0, []
    for seed in range(200):
        pr, x0, opts = _case(seed)
        ref = minimize(pr, x0, options={**opts, "compiled": False})
        got = minimize(pr, x0, options={**opts, "compiled": True})
        assert np.all(got.x >= pr.lower - 1e-12) and np.all(got.x <= pr.upper + 1e-12)
        trace = (ref.nit, ref.nfev, ref.status) == (got.nit, got.nfev, got.status)
        if trace and float(np.max(np.abs(ref.x - got.x))) <= 1e-6:
            assert abs(got.penalised - ref.penalised) <= 1e-6 * max(1.0, abs(ref.penalised))
            assert abs(got.damping - ref.damping) <= 1e-6 * max(1.0, ref.damping)
            same += 1
        else:
            assert got.penalised <= _at_start(pr, x0)
            diverged.append(seed)
    assert same >= 196, f"diverged from the reference: seeds {diverged}"


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 10), st.integers(1, 8))
def test_every_iterate_descends_and_stays_in_bounds(seed: int, n: int, maxiter: int) -> None:
    """Whatever the cap, the compiled loop returns a point in the box whose penalised
    objective is no worse than the start's, and counts at least one evaluation per
    iteration it ran."""
    rng = np.random.default_rng(seed)
    pr = random_problem(MAP, rng, n)
    x0 = rng.uniform(-4.0, 3.0, (n, pr.horizon.steps))
    got = minimize(pr, x0, options={"maxiter": maxiter})
    assert np.all(got.x >= pr.lower) and np.all(got.x <= pr.upper)
    assert got.nit <= maxiter and got.nfev >= got.nit
    assert got.status in (0, 1, 3, 4)
    assert got.penalised <= _at_start(pr, x0)


def test_a_passed_deadline_stops_the_compiled_loop_before_its_first_iteration() -> None:
    """The compiled loop reads ``time.perf_counter()``'s clock: a deadline already
    passed runs no iteration (status 2), as the reference does; a budget of zero stops
    after the first."""
    pr, x0, _ = _case(3)
    for compiled in (True, False):
        gone = time.perf_counter() - 1.0
        past = minimize(pr, x0, options={"deadline": gone, "compiled": compiled})
        assert (past.nit, past.status) == (0, 2)
        now = minimize(pr, x0, options={"time_budget_s": 0.0, "compiled": compiled})
        assert (now.nit, now.status) == (1, 2)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(6, 24), st.floats(-2.0, 3.0))
def test_the_block_factorisation_factors_the_reordered_group(
    seed: int, m: int, lift: float
) -> None:
    """A group of ``m`` vehicles (8 steps each, some steps held) coupled as chains with a
    few cross pairs, its matrix indefinite for a negative ``lift``: the factor the block
    path returns, in the order it returns, is the Cholesky factor of the reordered,
    shifted matrix, and the shift is the least of the x4 ladder that works (a quarter of
    it does not)."""
    from solver.optimize._compiled import _block_cholesky, _modified_cholesky

    rng = np.random.default_rng(seed)
    nt = 8
    a = np.zeros((m * nt, m * nt))
    pairs = [(k, k + 1) for k in range(m - 1) if rng.random() < 0.8]
    pairs += [tuple(sorted(rng.choice(m, 2, replace=False))) for _ in range(m // 4)]
    for i in range(m):
        b = rng.normal(size=(nt, nt))
        a[i * nt : (i + 1) * nt, i * nt : (i + 1) * nt] = b @ b.T + lift * np.eye(nt)
    for i, j in pairs:
        c = 0.3 * rng.normal(size=(nt, nt))
        a[i * nt : (i + 1) * nt, j * nt : (j + 1) * nt] += c
        a[j * nt : (j + 1) * nt, i * nt : (i + 1) * nt] += c.T
    idx = np.flatnonzero(rng.random(m * nt) < 0.9)  # some variables held
    if idx.size < 6 * nt:
        return
    lf, order, shift = _modified_cholesky(a, idx, 0.0, nt)
    assert sorted(order) == sorted(idx)
    low = np.tril(lf)
    want = a[np.ix_(order, order)] + shift * np.eye(idx.size)
    assert np.allclose(low @ low.T, want, rtol=0.0, atol=1e-9 * np.abs(want).max())
    if shift > 0.0:  # the rung below did not factor
        below = a[np.ix_(idx, idx)] + (shift / 4.0) * np.eye(idx.size)
        one_block = (np.array([0, idx.size]), np.zeros((1, 1), dtype=bool))
        factors = _block_cholesky(below.copy(), *one_block)
        assert shift == pytest.approx(1e-6 * np.mean(np.abs(np.diag(a)[idx]))) or not factors
