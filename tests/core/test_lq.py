"""The LQ core (spc_cli/lq.py and its compiled loops in spc_cli/kernels.py) against closed forms, dense
solves and python-control: Riccati, affine solves, rollouts, costates, eq. (2)'s cost, and their refusals."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given

from spc_cli.errors import NumericalError, ShapeError
from spc_cli.lq import (
    QuadraticCost,
    costate,
    dare_terminal_weight,
    dense_lq_matrices,
    lq_cost,
    lqr_gain,
    riccati_factor,
    rollout,
    solve_affine_lq,
)
from spc_cli.mpc import LinearMPC
from spc_cli.surrogates import ScenarioSet
from tests.support.strategies import SETTINGS, lq_problems

# ---- The LQ core against closed forms, dense solves and python-control's dlqr.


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


# ---- rollout takes one (T, m) input sequence for every initial state, as its docstring says, and the same
# states as an (N, T, m) batch of it; eq. (2)'s cost refuses 2-D states whose sizes happen to fit.


A = np.array([[1.0, 0.1], [0.0, 0.9]])
B = np.array([[0.0], [0.1]])


def test_one_input_sequence_serves_every_initial_state():
    x0 = np.array([[1.0, 0.0], [0.0, -1.0]])
    U = np.array([[0.5], [-0.2], [0.1]])
    shared = rollout(A, B, x0, U)
    batched = rollout(A, B, x0, np.stack([U, U]))
    np.testing.assert_array_equal(shared, batched)
    assert shared.shape == (2, 4, 2)


def test_the_cost_refuses_two_dimensional_states():
    cost = QuadraticCost(np.eye(2), np.eye(1), np.eye(2))
    with pytest.raises(ShapeError, match=r"^cost needs X \(N, T\+1, n\) and U \(N, T, m\)"):
        lq_cost(np.zeros((1, 3)), np.zeros((1, 2, 1)), cost)


# ---- Property-based (hypothesis): the Riccati solve equals the dense one on random problems.


@SETTINGS
@given(lq_problems())
def test_riccati_equals_dense_on_random_problems(problem):
    A, B, cost, sc, _ = problem
    T = sc.horizon
    U, _ = solve_affine_lq(riccati_factor(A, B, cost, T), sc.x0, w=sc.w_bar)
    H, Gx, Phi, Ew, Qbar = dense_lq_matrices(A, B, cost, T)
    for i in range(sc.count):
        free = Phi @ sc.x0[i] + Ew @ sc.w_bar.ravel()
        dense = np.linalg.solve(H, -2.0 * Gx.T @ Qbar @ free).reshape(T, -1)
        scale = max(1.0, np.abs(dense).max())
        np.testing.assert_allclose(U[i], dense, atol=1e-8 * scale)


# ---- The core's refusals say what is wrong in one line (shapes, an indefinite Riccati step), and the DARE weight is
# python-control's.


COST = QuadraticCost(np.eye(2), np.eye(1), np.eye(2))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: lq_cost(np.zeros((3, 2)), np.zeros((1, 2, 1)), COST), r"^cost needs X \(N, T\+1, n\) and U"),
        (lambda: lq_cost(np.zeros((2, 3, 2)), np.zeros((1, 2, 1)), COST), r"got \(2, 3, 2\), \(1, 2, 1\)$"),
        (lambda: costate(A, np.zeros((3, 2)), COST), r"^costate needs X \(N, T\+1, n\) and A \(n, n\)"),
        (lambda: riccati_factor(np.eye(3), B, COST, 4), r"^A must be \(2, 2\) to match B \(2, 1\), got \(3, 3\)$"),
        (lambda: rollout(A, np.zeros((2, 2)), np.zeros((1, 2)), np.zeros((1, 3, 1))), r"^rollout needs A \(2, 2\)"),
        (lambda: rollout(A, B, np.zeros((1, 2)), np.zeros((1, 3, 1)), np.zeros((1, 3))), r"^disturbances must be"),
        (lambda: rollout(A, B, np.zeros((1, 2)), np.zeros((1, 3, 1)), np.zeros((3, 2, 1))), r"^disturbances must be"),
        (
            lambda: solve_affine_lq(riccati_factor(A, B, COST, 3), np.zeros((1, 2)), w=np.zeros((4, 2))),
            r"^disturbance must be \(T=3, n=2\)",
        ),  # fmt: skip
        (
            lambda: solve_affine_lq(riccati_factor(A, B, COST, 3), np.zeros((1, 3))),
            r"^initial states must be \(N, n=2\)",
        ),
        (
            lambda: solve_affine_lq(riccati_factor(A, B, COST, 3), np.zeros((1, 2)), r=np.zeros((1, 2, 1))),
            r"^linear input term must be \(N=1, T=3, m=1\)",
        ),  # fmt: skip
        (lambda: LinearMPC(np.eye(3), B, COST, 4), r"^MPC: A \(3, 3\) does not match B \(2, 1\)$"),
        (lambda: LinearMPC(A, B, COST, 4, fast_path=False, active_set=True), "^MPC: the exact active-set step starts"),
        (lambda: ScenarioSet(x0=np.zeros((2, 3)), W=np.zeros((2, 4, 2))), r"^scenarios need x0 \(N, n\) and W"),
    ],
)
def test_a_wrong_shape_is_refused_in_one_line_naming_it(call, message):
    with pytest.raises(ShapeError, match=message):
        call()


def test_an_indefinite_riccati_step_is_named():
    indefinite = QuadraticCost(np.eye(2), -np.eye(1), np.eye(2))
    with pytest.raises(NumericalError, match=r"^Riccati step t=0: R \+ B'SB is not positive definite$"):
        riccati_factor(A, B, indefinite, 1)  # one step: the failure is at t = 0


def test_the_dare_weight_is_python_controls_solution():
    P, _, _ = control.dare(A, B, np.eye(2), np.eye(1))
    np.testing.assert_allclose(dare_terminal_weight(A, B, np.eye(2), np.eye(1)), P, rtol=1e-10)
