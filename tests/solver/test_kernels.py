"""The compiled objective (solver.kernels) against its numpy reference (utility._core)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.curvature import hessian, hessian_reference
from solver.geometry import default_map
from solver.kernels import objective_and_gradient
from solver.problem import RSS_FOLLOW, Params
from solver.utility import _core
from tests.helpers import random_problem

MAP = default_map()
RSS = Params(**RSS_FOLLOW)  # a gap per follow row, from the vehicles' speeds


@settings(max_examples=60)
@given(
    st.integers(0, 2**31 - 1),
    st.integers(1, 12),
    st.booleans(),
    st.booleans(),
    st.floats(-6.0, 3.0),
    st.booleans(),
)
def test_kernel_equals_the_numpy_reference(
    seed: int, n: int, equal: bool, constraints: bool, a_low: float, rss: bool
) -> None:
    """Value and gradient agree to rounding on random problems near the box (zone and
    follow rows active, speeds driven below zero and above the limit by the range of
    accelerations), with and without the penalty; so do the potential, the penalty, the
    largest residual and the TTCP term the kernel reports beside them."""
    rng = np.random.default_rng(seed)
    pr = random_problem(MAP, rng, n, equal_weights=equal, params=RSS if rss else None)
    a = rng.uniform(a_low, a_low + 3.0, (n, pr.horizon.steps))
    ref, g_ref, pot, pen, worst, ttcp = _core(pr, a, True, constraints, want_max=True)
    assert g_ref is not None
    stats = np.empty(4)
    val, g = objective_and_gradient(pr, a, constraints, stats)
    assert abs(val - ref) <= 1e-9 * max(1.0, abs(ref))
    assert np.max(np.abs(g - g_ref)) <= 1e-9 * max(1.0, float(np.max(np.abs(g_ref))))
    got = [stats[0], stats[1] * pr.params.penalty, stats[2], stats[3]]
    for x, want in zip(got, [pot, pen, worst, ttcp], strict=True):
        assert abs(x - want) <= 1e-9 * max(1.0, abs(want))


def test_kernel_agrees_where_every_term_is_active() -> None:
    """A case with zone and follow rows violated, a speed below zero and one above the
    limit: the property above could in principle draw only easy cases."""
    for seed in range(500):
        rng = np.random.default_rng(seed)
        pr = random_problem(MAP, rng, 8)
        a = rng.uniform(-4.0, 2.0, (8, pr.horizon.steps))
        a[0] = -4.0  # into reverse
        a[1] = 2.0  # over the limit
        _, _, _, pen, _, _ = _core(pr, a, True, True, want_max=True)
        v = pr.base_v + a @ pr.horizon.mv_end.T
        if pr.n_zone_rows and pr.n_follow_rows and pen > 0 and v.min() < 0 < v.max() - 10:
            break
    else:
        raise AssertionError("no case with every term active in 500 seeds")
    for constraints in (True, False):
        ref, g_ref, *_ = _core(pr, a, True, constraints)
        assert g_ref is not None
        val, g = objective_and_gradient(pr, a, constraints)
        assert abs(val - ref) <= 1e-9 * max(1.0, abs(ref))
        assert np.max(np.abs(g - g_ref)) <= 1e-9 * float(np.max(np.abs(g_ref)))


@settings(max_examples=40)
@given(st.integers(0, 2**31 - 1), st.integers(1, 10), st.booleans(), st.booleans(), st.booleans())
def test_hessian_kernel_equals_the_numpy_reference(
    seed: int, n: int, equal: bool, convex: bool, rss: bool
) -> None:
    """The compiled Hessian (its 4 x 4 clipping by Jacobi rotations instead of LAPACK's
    eigh) against the vectorised reference, both the exact and the convexified form."""
    rng = np.random.default_rng(seed)
    pr = random_problem(MAP, rng, n, equal_weights=equal, params=RSS if rss else None)
    a = rng.uniform(-4.0, 2.0, (n, pr.horizon.steps))
    ref = hessian_reference(pr, a, convex=convex)
    got = hessian(pr, a, convex=convex)
    assert np.max(np.abs(got - ref)) <= 1e-9 * max(1.0, float(np.max(np.abs(ref))))
