"""Clarabel MPC: known answers, equality with LQ, bounds, infeasibility."""

import numpy as np
import pytest

from spc_cli.errors import SolverError
from spc_cli.lq import QuadraticCost, riccati_factor, solve_affine_lq
from spc_cli.mpc import LinearMPC, run_closed_loop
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
