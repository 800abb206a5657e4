"""DiffCtrl's exact box-QP solution (``box_qp_solution``) against Clarabel, on every path it takes.

The paths: the unconstrained Riccati plan when it is feasible; the active-set method from the bounds
that plan violates; and, when that does not settle, Clarabel's active set polished by the same method.
Each is checked against Clarabel's own solution of the same QP (an independent interior-point solver),
with bounds that bind on one side only, and without a disturbance preview.
"""

from __future__ import annotations

import numpy as np
import pytest

import spc_cli.box_qp
from spc_cli.diffctrl import box_qp_solution
from spc_cli.errors import NumericalError, ShapeError
from spc_cli.lq import riccati_factor, solve_affine_lq
from spc_cli.mpc import LinearMPC

N = 6  # the horizon, different from the number of inputs (2) so a swapped shape shows


def clarabel_plan(A, B, cost, x0, w, lower, upper):
    return LinearMPC(A, B, cost, N).solve_qp(x0, w, lower, upper).U


def unconstrained_plan(A, B, cost, x0, w):
    U, _ = solve_affine_lq(riccati_factor(A, B, cost, N), x0[None, :], w=w)
    return U[0]


@pytest.fixture
def problem(small_problem):
    A, B, cost, scenarios = small_problem
    return A, B, cost, 3 * scenarios.x0[0], scenarios.W[0, :N]


def test_a_feasible_unconstrained_plan_is_returned_with_no_bound_active(problem):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    wide = np.abs(free).max() + 1.0
    for lower, upper in [(None, None), (-wide * np.ones((N, 2)), wide * np.ones((N, 2)))]:
        U, active = box_qp_solution(A, B, cost, x0, w, lower, upper)
        np.testing.assert_allclose(U, free, rtol=1e-12, atol=1e-12)
        assert active.shape == (N, 2) and active.dtype == bool and not active.any()


def test_the_horizon_comes_from_the_bounds_without_a_preview(problem):
    A, B, cost, x0, _ = problem
    free = unconstrained_plan(A, B, cost, x0, None)
    lower, upper = np.full((N, 2), np.quantile(free, 0.3)), np.full((N, 2), free.max() + 10.0)
    U, active = box_qp_solution(A, B, cost, x0, None, lower, upper)
    assert U.shape == (N, 2) and active.shape == (N, 2)
    assert active.any() and not active.all()
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, None, lower, upper), atol=1e-6)


def test_a_bound_binding_on_one_side_only_gives_clarabels_optimum(problem):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    # the upper bound cuts the largest inputs; the lower bound is far below every input
    lower = np.full((N, 2), free.min() - 5.0)
    upper = np.full((N, 2), np.quantile(free, 0.7))
    U, active = box_qp_solution(A, B, cost, x0, w, lower, upper)
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, w, lower, upper), atol=1e-6)
    assert np.all(U <= upper + 1e-12) and np.all(U > lower + 1.0)
    assert active.any() and not active.all()
    np.testing.assert_allclose(U[active], upper[active], atol=1e-12)  # active means at a bound, here the upper
    # and the mirror image: only the lower bound binds
    lower, upper = np.full((N, 2), np.quantile(free, 0.3)), np.full((N, 2), free.max() + 5.0)
    U, active = box_qp_solution(A, B, cost, x0, w, lower, upper)
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, w, lower, upper), atol=1e-6)
    assert active.any() and np.all(U < upper - 1.0)
    np.testing.assert_allclose(U[active], lower[active], atol=1e-12)


@pytest.mark.parametrize("pass_solver", [False, True])
def test_the_clarabel_fallback_reaches_the_same_exact_optimum(problem, monkeypatch, pass_solver):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    lower, upper = np.full((N, 2), -0.4 * np.abs(free).max()), np.full((N, 2), 0.3 * np.abs(free).max())
    direct, direct_active = box_qp_solution(A, B, cost, x0, w, lower, upper)
    assert direct_active.any() and not direct_active.all()
    monkeypatch.setattr(spc_cli.box_qp, "ACTIVE_SET_ITERATIONS", 0)  # the fast start never settles
    solver = LinearMPC(A, B, cost, N, with_bounds=True) if pass_solver else None
    U, active = box_qp_solution(A, B, cost, x0, w, lower, upper, mpc=solver)
    np.testing.assert_allclose(U, direct, atol=1e-12)
    np.testing.assert_array_equal(active, direct_active)
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, w, lower, upper), atol=1e-6)


def test_an_active_set_that_never_settles_is_an_error_not_a_plan(problem, monkeypatch):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    bound = 0.3 * np.abs(free).max() * np.ones((N, 2))
    monkeypatch.setattr(spc_cli.box_qp, "box_qp_active_set", lambda *args, **kwargs: None)
    with pytest.raises(NumericalError, match="no exact KKT point"):
        box_qp_solution(A, B, cost, x0, w, -bound, bound)


def test_one_bound_without_the_other_is_refused(problem):
    A, B, cost, x0, w = problem
    with pytest.raises(ShapeError, match="both bounds"):
        box_qp_solution(A, B, cost, x0, w, -np.ones((N, 2)), None)
    with pytest.raises(ShapeError, match="both bounds"):
        box_qp_solution(A, B, cost, x0, w, None, np.ones((N, 2)))
    with pytest.raises(ShapeError, match="horizon"):
        box_qp_solution(A, B, cost, x0, None, None, None)


def test_the_compiled_active_set_method_equals_its_numpy_loop_on_random_box_qps():
    # the compiled loop (Cholesky solves) against the NumPy one it replaced (LU solves): the same active sets, the
    # same optimum to rounding, and both None where the method does not settle
    from spc_cli.box_qp import box_qp_active_set
    from tests.support.reference_implementations import numpy_box_qp_active_set

    rng = np.random.default_rng(11)
    settled = 0
    for d in (3, 12, 40):
        for _ in range(20):
            M = rng.normal(size=(d, d))
            H = M @ M.T + 0.1 * np.eye(d)
            u_unc = 2.0 * rng.normal(size=d)
            g, lo, hi = -H @ u_unc, -np.ones(d), np.ones(d)
            ours = box_qp_active_set(H, g, lo, hi, u_unc < lo, u_unc > hi, 25)
            theirs = numpy_box_qp_active_set(H, g, lo, hi, u_unc < lo, u_unc > hi, 25)
            assert (ours is None) == (theirs is None)
            if ours is None:
                continue
            settled += 1
            np.testing.assert_array_equal(ours[1], theirs[1])
            np.testing.assert_array_equal(ours[2], theirs[2])
            np.testing.assert_allclose(ours[0], theirs[0], rtol=0, atol=1e-10)
    assert settled >= 50  # the comparison ran on most problems
