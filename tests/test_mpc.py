"""Clarabel MPC: known answers, equality with LQ, bounds, infeasibility."""

import numpy as np
import pytest

from spc_cli import box_qp
from spc_cli.box_qp import box_qp_active_set
from spc_cli.errors import SolverError
from spc_cli.lq import QuadraticCost, riccati_factor, solve_affine_lq
from spc_cli.mpc import ACTIVE_SET, UNCONSTRAINED, LinearMPC, run_closed_loop
from spc_cli.systems import AR1Disturbance, LinearPlant


def test_known_answer_scalar_qp():
    # one step: min r u^2 + p (a x0 + b u + w)^2  ->  u = -b p (a x0 + w) / (r + b^2 p)
    a, b, r, p, x0, w = 1.2, 0.5, 0.3, 2.0, 1.0, 0.1
    cost = QuadraticCost(np.array([[1.0]]), np.array([[r]]), np.array([[p]]))
    mpc = LinearMPC(np.array([[a]]), np.array([[b]]), cost, 1)
    u = -b * p * (a * x0 + w) / (r + b * b * p)
    sol = mpc.solve(np.array([x0]), np.array([[w]]), np.array([-10.0]), np.array([10.0]))
    np.testing.assert_allclose(sol.U[0, 0], u, atol=1e-8)
    # a 1-D convex problem with an active bound: the answer is the clipped one
    sol = mpc.solve(np.array([x0]), np.array([[w]]), np.array([-0.2]), np.array([0.2]))
    np.testing.assert_allclose(sol.U[0, 0], -0.2, atol=1e-8)


def test_unconstrained_mpc_equals_lq(small_problem):
    A, B, cost, sc = small_problem
    N = sc.horizon
    U_lq, X_lq = solve_affine_lq(riccati_factor(A, B, cost, N), sc.x0, w=sc.w_bar)
    for with_bounds in (False, True):
        mpc = LinearMPC(A, B, cost, N, with_bounds=with_bounds)
        for i in range(sc.count):
            big = 1e6 * np.ones(B.shape[1])
            sol = mpc.solve(sc.x0[i], sc.w_bar, -big, big)
            np.testing.assert_allclose(sol.U, U_lq[i], atol=1e-7)
            np.testing.assert_allclose(sol.X, X_lq[i], atol=1e-7)


def test_bounded_closed_loop_is_feasible_and_respects_bounds(small_problem):
    A, B, cost, sc = small_problem
    plant = LinearPlant(A, B, AR1Disturbance(np.zeros(3), 0.05, 0.5), x0_std=1.0)
    mpc = LinearMPC(A, B, cost, 5)
    lo, hi = -0.3 * np.ones(2), 0.3 * np.ones(2)
    W = 0.05 * np.random.default_rng(0).normal(size=(20, 3))
    x0 = 3 * sc.x0[0]
    res = run_closed_loop(lambda policy: plant.simulate(x0[None], policy, W[None]), mpc, lambda t, x: (x, None, lo, hi))
    res.X, res.U = res.X[0], res.U[0]  # a batch of one run
    assert res.U.shape == (20, 2)
    assert np.all(res.U <= hi + 1e-7) and np.all(res.U >= lo - 1e-7)
    assert np.isclose(np.abs(res.U), 0.3, atol=1e-6).any()  # the bounds were active
    assert res.statuses == {"Solved": 20}


def test_infeasible_qp_raises_with_status(small_problem):
    A, B, cost, _ = small_problem
    mpc = LinearMPC(A, B, cost, 3)
    with pytest.raises(SolverError) as info:
        mpc.solve(np.ones(3), None, np.ones(2), -np.ones(2))
    assert "Infeasible" in info.value.status


def test_fast_path_equals_the_qp_and_falls_back_when_bounds_bind(small_problem):
    A, B, cost, sc = small_problem
    N = sc.horizon
    qp = LinearMPC(A, B, cost, N)
    fast = LinearMPC(A, B, cost, N, fast_path=True)
    wide, tight = 1e3 * np.ones(2), 0.05 * np.ones(2)
    for i in range(sc.count):
        a = qp.solve(sc.x0[i], sc.w_bar, -wide, wide)
        b = fast.solve(sc.x0[i], sc.w_bar, -wide, wide)
        assert b.fast_path and not a.fast_path
        np.testing.assert_allclose(b.U, a.U, atol=1e-7)
        c = fast.solve(sc.x0[i], sc.w_bar, -tight, tight)  # bounds bind: the QP answers
        assert not c.fast_path and c.status == "Solved"
        np.testing.assert_allclose(c.U, qp.solve(sc.x0[i], sc.w_bar, -tight, tight).U, atol=1e-9)
        exact = LinearMPC(A, B, cost, N, fast_path=True, active_set=True).solve(sc.x0[i], sc.w_bar, -tight, tight)
        assert exact.status == ACTIVE_SET  # opt-in: the exact active-set step answers instead
        np.testing.assert_allclose(exact.U, c.U, atol=1e-7)
        assert np.all(exact.U >= -tight) and np.all(exact.U <= tight)


def test_active_set_matches_the_closed_form_of_a_separable_box_qp():
    # diagonal H: the optimum is the unconstrained minimizer clipped to the box, coordinate by coordinate
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 3.0, size=12)
    g = rng.normal(size=12)
    lo, hi = -0.3 * np.ones(12), 0.4 * np.ones(12)
    u, at_lo, at_hi = box_qp_active_set(np.diag(d), g, lo, hi, np.zeros(12, bool), np.zeros(12, bool), 20)
    np.testing.assert_allclose(u, np.clip(-g / d, lo, hi), rtol=1e-14, atol=0)  # a Cholesky solve: to rounding
    np.testing.assert_array_equal(at_lo, -g / d < lo)
    np.testing.assert_array_equal(at_hi, -g / d > hi)


def test_active_set_solution_satisfies_the_kkt_conditions_and_equals_clarabel(small_problem):
    A, B, cost, sc = small_problem
    N = sc.horizon
    qp = LinearMPC(A, B, cost, N)
    fast = LinearMPC(A, B, cost, N, fast_path=True, active_set=True)
    H = fast._fast.H
    tight = 0.05 * np.ones(2)
    for i in range(sc.count):
        sol = fast.solve(3 * sc.x0[i], sc.w_bar, -tight, tight)
        u_unc = fast._fast.gain_x0 @ (3 * sc.x0[i]) + fast._fast.gain_w @ sc.w_bar.ravel()
        grad = H @ (sol.U.ravel() - u_unc)  # ∇ of ½uᵀHu + gᵀu with g = −H u_unc
        u = sol.U.ravel()
        free = (u > -tight[0]) & (u < tight[0])
        assert sol.status == ACTIVE_SET
        if free.any():
            assert np.abs(grad[free]).max() < 1e-9 * max(1.0, np.abs(grad).max())  # stationary where free
        assert np.all(grad[u <= -tight[0]] >= -1e-9) and np.all(grad[u >= tight[0]] <= 1e-9)  # multipliers' signs
        np.testing.assert_allclose(sol.U, qp.solve(3 * sc.x0[i], sc.w_bar, -tight, tight).U, atol=1e-7)


def test_closed_loop_with_active_set_steps_equals_clarabel_and_falls_back(small_problem, monkeypatch):
    A, B, cost, sc = small_problem
    plant = LinearPlant(A, B, AR1Disturbance(np.zeros(3), 0.05, 0.5), x0_std=1.0)
    W = plant.sample_disturbances(np.random.default_rng(1), sc.count, 30)
    bound = 0.3 * np.ones((sc.horizon, 2))

    def fly(fast_path):
        mpc = LinearMPC(A, B, cost, sc.horizon, fast_path=fast_path, active_set=fast_path)
        res = run_closed_loop(
            lambda policy: plant.simulate(3 * sc.x0, policy, W), mpc, lambda t, X: (X, None, -bound, bound)
        )
        return res

    exact, clarabel = fly(True), fly(False)
    assert exact.statuses.get(ACTIVE_SET, 0) > 0 and "Solved" not in exact.statuses
    np.testing.assert_allclose(exact.X, clarabel.X, atol=1e-6)
    # an active-set step that does not settle goes to Clarabel
    monkeypatch.setattr(box_qp, "ACTIVE_SET_ITERATIONS", 0)
    fallback = fly(True)
    assert fallback.statuses.get("Solved", 0) == exact.statuses[ACTIVE_SET]
    assert fallback.statuses[UNCONSTRAINED] == exact.statuses[UNCONSTRAINED]
