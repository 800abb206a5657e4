"""The LQ core against closed forms, dense solves and python-control's dlqr."""

import control
import numpy as np
import pytest
import scipy.linalg

from spc_cli.errors import NumericalError, ShapeError
from spc_cli.lq import (
    QuadraticCost,
    costate,
    dense_lq_matrices,
    lq_cost,
    lqr_gain,
    riccati_factor,
    rollout,
    solve_affine_lq,
)


def dense_optimal_inputs(A, B, cost, T, x0, w):
    H, Gx, Phi, Ew, Qbar = dense_lq_matrices(A, B, cost, T)
    free = Phi @ x0 + Ew @ w.ravel()
    return np.linalg.solve(H, -2.0 * Gx.T @ Qbar @ free).reshape(T, -1)


def test_riccati_equals_dense_solution(small_problem):
    A, B, cost, sc = small_problem
    T = sc.horizon
    U, X = solve_affine_lq(riccati_factor(A, B, cost, T), sc.x0, w=sc.w_bar)
    for i in range(sc.count):
        np.testing.assert_allclose(
            U[i], dense_optimal_inputs(A, B, cost, T, sc.x0[i], sc.w_bar), rtol=1e-10, atol=1e-12
        )
    np.testing.assert_allclose(X, rollout(A, B, sc.x0, U, sc.w_bar), atol=1e-12)


def test_riccati_per_scenario_disturbance_equals_dense(small_problem):
    A, B, cost, sc = small_problem
    U, _ = solve_affine_lq(riccati_factor(A, B, cost, sc.horizon), sc.x0, w=sc.W)
    for i in range(sc.count):
        np.testing.assert_allclose(U[i], dense_optimal_inputs(A, B, cost, sc.horizon, sc.x0[i], sc.W[i]), atol=1e-10)


def test_linear_input_term_solves_hessian_system(small_problem):
    A, B, cost, sc = small_problem
    T, m = sc.horizon, B.shape[1]
    H = dense_lq_matrices(A, B, cost, T)[0]
    lam = np.random.default_rng(1).normal(size=(2, T, m))
    V, _ = solve_affine_lq(riccati_factor(A, B, cost, T), np.zeros((2, A.shape[0])), r=-0.5 * lam)
    for i in range(2):
        np.testing.assert_allclose(H @ V[i].ravel(), lam[i].ravel(), atol=1e-10)


def test_infinite_horizon_limit_matches_dlqr(small_problem):
    A, B, cost, _ = small_problem
    K_dlqr, S_dlqr, _ = control.dlqr(A, B, cost.Q, cost.R)
    long_horizon = QuadraticCost(cost.Q, cost.R, np.zeros_like(cost.Q))
    f = riccati_factor(A, B, long_horizon, 300)
    np.testing.assert_allclose(f.K[0], K_dlqr, rtol=1e-8)
    np.testing.assert_allclose(f.S[0], S_dlqr, rtol=1e-8)
    # with the DARE solution as terminal weight every stage is the stationary LQR
    P = scipy.linalg.solve_discrete_are(A, B, cost.Q, cost.R)
    f = riccati_factor(A, B, QuadraticCost(cost.Q, cost.R, P), 20)
    for t in range(20):
        np.testing.assert_allclose(f.K[t], K_dlqr, rtol=1e-8)


def test_lqr_gain_is_python_controls_dlqr(small_problem):
    A, B, cost, _ = small_problem
    K_dlqr, _, _ = control.dlqr(A, B, cost.Q, cost.R)
    np.testing.assert_array_equal(lqr_gain(A, B, cost.Q, cost.R), np.asarray(K_dlqr))


def test_lqr_gain_without_a_stabilizing_solution_is_a_numerical_error():
    A = np.diag([2.0, 0.5])
    B = np.array([[0.0], [1.0]])  # the unstable mode is not reachable
    with pytest.raises(NumericalError, match="no stabilizing solution"):
        lqr_gain(A, B, np.eye(2), np.eye(1))


def test_scalar_closed_form():
    # a = 0, b = 1: S = q + ... reduces to S = q + r s/(r + s) -> s = (q + sqrt(q^2 + 4 q r))/2
    q, r = 2.0, 0.5
    cost = QuadraticCost(np.array([[q]]), np.array([[r]]), np.zeros((1, 1)))
    f = riccati_factor(np.array([[1.0]]), np.array([[1.0]]), cost, 400)
    s = (q + np.sqrt(q**2 + 4 * q * r)) / 2
    np.testing.assert_allclose(f.S[0, 0, 0], s, rtol=1e-10)


def test_lq_cost_matches_definition(small_problem):
    A, B, cost, sc = small_problem
    U = np.ones((sc.count, sc.horizon, B.shape[1]))
    X = rollout(A, B, sc.x0, U, sc.W)
    i = 2
    explicit = sum(X[i, t] @ cost.Q @ X[i, t] + U[i, t] @ cost.R @ U[i, t] for t in range(sc.horizon))
    explicit += X[i, -1] @ cost.P @ X[i, -1]
    np.testing.assert_allclose(lq_cost(X, U, cost)[i], explicit)


def test_lq_cost_matches_numpy_pairwise_sums(small_problem):
    A, B, cost, sc = small_problem
    U = np.random.default_rng(4).normal(size=(sc.count, sc.horizon, B.shape[1]))
    X = rollout(A, B, sc.x0, U, sc.W)
    numpy_cost = (
        np.sum((X[:, :-1] @ cost.Q) * X[:, :-1], axis=(1, 2))
        + np.sum((U @ cost.R) * U, axis=(1, 2))
        + np.sum((X[:, -1] @ cost.P) * X[:, -1], axis=1)
    )
    np.testing.assert_allclose(lq_cost(X, U, cost), numpy_cost, rtol=1e-13)


def test_rollout_and_costate_match_their_recursions(small_problem):
    A, B, cost, sc = small_problem
    U = np.random.default_rng(5).normal(size=(sc.count, sc.horizon, B.shape[1]))
    X = rollout(A, B, sc.x0, U, sc.W)
    x = sc.x0.copy()
    for t in range(sc.horizon):
        np.testing.assert_allclose(X[:, t], x, atol=1e-13)
        x = x @ A.T + U[:, t] @ B.T + sc.W[:, t]
    mu = costate(A, X, cost)
    m = 2.0 * X[:, -1] @ cost.P
    for t in range(sc.horizon, -1, -1):
        np.testing.assert_allclose(mu[:, t], m, atol=1e-12)
        m = 2.0 * X[:, t - 1] @ cost.Q + m @ A


def test_riccati_rejects_an_indefinite_input_weight(small_problem):
    A, B, cost, _ = small_problem
    bad = QuadraticCost(cost.Q, -np.eye(B.shape[1]), np.zeros_like(cost.Q))
    with pytest.raises(NumericalError, match="not positive definite"):
        riccati_factor(A, B, bad, 5)


def test_compiled_loops_refuse_mismatched_batches(small_problem):
    # the kernels do no bounds checks of their own: every wrapper checks shapes first
    A, B, cost, sc = small_problem
    factor = riccati_factor(A, B, cost, sc.horizon)
    with pytest.raises(ShapeError):
        solve_affine_lq(factor, sc.x0, w=sc.W[:2])
    with pytest.raises(ShapeError):
        rollout(A, B, sc.x0, np.zeros((2, sc.horizon, B.shape[1])))
    with pytest.raises(ShapeError):
        rollout(A, B, sc.x0, np.zeros((sc.horizon, B.shape[1])), sc.W[:, :-1])
    with pytest.raises(ShapeError):
        costate(A[:-1, :-1], np.zeros((1, 3, A.shape[0])), cost)
    with pytest.raises(ShapeError):
        lq_cost(np.zeros((2, 4, A.shape[0])), np.zeros((2, 4, B.shape[1])), cost)


def test_compiled_open_loop_plant_equals_its_closed_loop_simulation(small_problem):
    from spc_cli.systems import AR1Disturbance, LinearPlant

    A, B, _, sc = small_problem
    rng = np.random.default_rng(9)
    U = rng.normal(size=(sc.count, sc.horizon, B.shape[1]))
    for lag in (0.0, 0.6):
        plant = LinearPlant(A, B, AR1Disturbance(np.zeros(3), 0.05, 0.5), x0_std=1.0, actuator_lag=lag)
        closed_loop, _ = plant.simulate(sc.x0, lambda t, _x: U[:, t], sc.W)
        np.testing.assert_allclose(plant.apply_inputs(sc.x0, U, sc.W), closed_loop, rtol=1e-14, atol=1e-14)
    with pytest.raises(ShapeError):
        plant.apply_inputs(sc.x0, U[:, :-1], sc.W)
