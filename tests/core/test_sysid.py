"""Identification (spc_cli/sysid.py): least squares, residual scenarios, θ_emp, the pooled fit, eq. (4)'s
prediction loss, and the candidates' fits (P-weighted least squares, the AR(1) noise model) with their
gradients and refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from spc_cli.config import load_config
from spc_cli.errors import DataError
from spc_cli.model import AffineParametricModel
from spc_cli.surrogates import ScenarioSet
from spc_cli.sysid import (
    PooledLeastSquares,
    counterfactual_rollout,
    empirical_evaluation_parameter,
    least_squares,
    noise_model_least_squares,
    noise_model_loss,
    prediction_mse,
    residuals,
    weighted_least_squares,
    weighted_prediction_loss,
)
from spc_cli.systems import build_task, full_linear_model
from tests.support.common import ROOT, central_difference
from tests.support.strategies import SETTINGS

# ---- Least squares, residual scenarios and θ_emp.


def noise_free_data(A, B, rng, N=6, T=15):
    n, m = B.shape
    X = np.empty((N, T + 1, n))
    U = rng.normal(size=(N, T, m))
    X[:, 0] = rng.normal(size=(N, n))
    for t in range(T):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T
    return X, U


def test_noise_free_least_squares_recovers_truth(small_problem):
    A, B, _, _ = small_problem
    X, U = noise_free_data(A, B, np.random.default_rng(0))
    model = full_linear_model(*B.shape)
    fit = least_squares(model, X, U)
    np.testing.assert_allclose(fit.theta, np.concatenate([A.ravel(), B.ravel()]), atol=1e-12)
    assert prediction_mse(model, fit.theta, X, U) < 1e-24
    assert np.abs(residuals(model, fit.theta, X, U)).max() < 1e-12


def test_permuting_trajectories_leaves_theta_unchanged(small_problem):
    A, B, _, _ = small_problem
    rng = np.random.default_rng(1)
    X, U = noise_free_data(A, B, rng)
    X = X + 0.01 * rng.normal(size=X.shape)
    model = full_linear_model(*B.shape)
    perm = rng.permutation(X.shape[0])
    np.testing.assert_allclose(
        least_squares(model, X, U).theta, least_squares(model, X[perm], U[perm]).theta, atol=1e-12
    )


def test_theta_emp_equals_theta0_to_rounding(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta0 = np.concatenate([A.ravel(), B.ravel()])
    emp = empirical_evaluation_parameter(model, theta0, sc, cost)
    assert emp.at_rounding_level
    assert emp.distance < 1e-10


def test_least_squares_rejects_nan_and_rank_deficiency(small_problem):
    A, B, _, _ = small_problem
    model = full_linear_model(*B.shape)
    X, U = noise_free_data(A, B, np.random.default_rng(2))
    bad = X.copy()
    bad[0, 3, 1] = np.nan
    with pytest.raises(DataError, match="NaN"):
        least_squares(model, bad, U)
    with pytest.raises(DataError, match="determine only"):
        least_squares(model, X[:1, :2], U[:1, :1])


def test_scenario_set_checks_shapes():
    from spc_cli.errors import ShapeError

    with pytest.raises(ShapeError):
        ScenarioSet(x0=np.zeros((3, 2)), W=np.zeros((4, 5, 2)))


def test_pooled_least_squares_equals_lstsq_on_the_whole_pool(small_problem):
    A, B, _, _ = small_problem
    rng = np.random.default_rng(11)
    model = full_linear_model(*B.shape)
    batches = []
    pooled = PooledLeastSquares(model)
    for _ in range(4):
        X, U = noise_free_data(A, B, rng, N=3)
        X[:, 1:] += 0.05 * rng.normal(size=X[:, 1:].shape)  # noisy: the fit is not the truth
        batches.append((X, U))
        pooled.add(X, U)
        X_all = np.concatenate([b[0] for b in batches])
        U_all = np.concatenate([b[1] for b in batches])
        reference = least_squares(model, X_all, U_all)
        fit = pooled.fit()
        np.testing.assert_allclose(fit.theta, reference.theta, rtol=1e-11, atol=1e-13)
        assert (fit.rank, fit.n_samples) == (reference.rank, reference.n_samples)


def test_pooled_least_squares_refuses_nan_and_undetermined_parameters(small_problem):
    A, B, _, _ = small_problem
    model = full_linear_model(*B.shape)
    pooled = PooledLeastSquares(model)
    X, U = noise_free_data(A, B, np.random.default_rng(2), N=1, T=3)  # 9 equations, 15 parameters
    pooled.add(X, U)
    with pytest.raises(DataError, match="determine only 9 of 15"):
        pooled.fit()
    X[0, 1, 0] = np.nan
    with pytest.raises(DataError, match="NaN"):
        pooled.add(X, U)


# ---- Property-based (hypothesis): the order of the trajectories does not change least squares.


@SETTINGS
@given(st.integers(0, 2**32 - 1), st.integers(2, 8))
def test_permuting_trajectories_leaves_least_squares_unchanged(seed, count):
    rng = np.random.default_rng(seed)
    n, m, T = 3, 2, 6
    model = full_linear_model(n, m)
    X = rng.normal(size=(count, T + 1, n))
    U = rng.normal(size=(count, T, m))
    perm = rng.permutation(count)
    a = least_squares(model, X, U).theta
    b = least_squares(model, X[perm], U[perm]).theta
    np.testing.assert_allclose(a, b, atol=1e-9 * max(1.0, np.abs(a).max()))


# ---- The pooled least squares' rank test.


def test_the_pool_refuses_collinear_regressors_and_no_data():
    rng = np.random.default_rng(2)
    model = full_linear_model(3, 2)
    X = rng.normal(size=(6, 9, 3))
    u = rng.normal(size=(6, 8, 1))
    collinear = np.concatenate([u, 2.0 * u], axis=-1)  # the second input is twice the first: B's columns mix
    pool = PooledLeastSquares(model)
    pool.add(X, collinear)
    with pytest.raises(DataError, match=r"determine only 12 of 15 parameters"):
        pool.fit()
    with pytest.raises(DataError, match=r"determine only 0 of 15 parameters"):
        PooledLeastSquares(model).fit()


# ---- Eq. (4) and eq. (6) by hand: the one-step prediction MSE of known errors, and the counterfactual rollout of a
# tracking model (its own reference term included).


def test_the_prediction_mse_of_known_errors():
    model = full_linear_model(1, 1)
    theta = np.array([0.5, 2.0])  # x+ = 0.5 x + 2 u
    X = np.array([[[1.0], [0.5 + 2.0 + 0.3], [0.0]]])  # errors +0.3 at t = 0, then x+ − (0.5·2.8 + 0) = −1.4
    U = np.array([[[1.0], [0.0]]])
    assert prediction_mse(model, theta, X, U) == pytest.approx((0.3**2 + 1.4**2) / 2, rel=1e-12)


def test_the_counterfactual_states_are_the_models_own_predictions_plus_the_residuals():
    task = build_task(load_config(ROOT / "configs" / "smoke-quadrotor.yaml"))
    model, theta = task.model, task.theta_nominal
    rng = np.random.default_rng(0)
    scenarios = ScenarioSet(x0=0.05 * rng.normal(size=(3, 8)), W=0.01 * rng.normal(size=(3, 20, 8)))
    X_hat, U_star = counterfactual_rollout(model, theta, scenarios, task.cost)
    A, B = model.matrices(theta)
    assert np.abs(model.drift(A, B, 20)).max() > 0  # the tracking model's reference term is not zero
    np.testing.assert_allclose(X_hat[:, 1:] - model.predict(theta, X_hat, U_star), scenarios.W, atol=1e-12)
    np.testing.assert_array_equal(X_hat[:, 0], scenarios.x0)


# ---- The candidates' fits (issue 16): their losses' gradients against central differences, and what they do on
# closed-loop plant data.


def closed_loop_data(seed: int, n_traj: int = 40, T: int = 40, correlation: float = 0.9):
    """Flights of a 3-state plant under an LQR with excitation, disturbed by a biased AR(1) process."""
    rng = np.random.default_rng(seed)
    A = np.array([[1.02, 0.10, 0.0], [0.0, 0.97, 0.12], [0.04, 0.0, 0.94]])
    B = np.array([[0.0, 0.06], [0.10, 0.0], [0.02, 0.10]])
    K = np.array([[0.3, 1.2, 0.4], [0.5, 0.3, 1.4]])  # a stabilizing gain (checked below)
    assert max(abs(np.linalg.eigvals(A - B @ K))) < 0.99
    X = np.zeros((n_traj, T + 1, 3))
    U = np.zeros((n_traj, T, 2))
    X[:, 0] = rng.normal(size=(n_traj, 3))
    w = np.zeros((n_traj, 3))
    for t in range(T):
        U[:, t] = -X[:, t] @ K.T + 0.3 * rng.normal(size=(n_traj, 2))
        w = correlation * w + 0.05 * rng.normal(size=(n_traj, 3))
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + w + np.array([0.004, -0.003, 0.002])
    return np.concatenate([A.ravel(), B.ravel()]), X, U


def test_noise_model_loss_gradient_matches_central_differences_and_vanishes_at_its_fit():
    _, X, U = closed_loop_data(0, n_traj=8, T=20)
    model = full_linear_model(3, 2)
    fit = noise_model_least_squares(model, X, U)
    rng = np.random.default_rng(1)
    theta, noise = fit.theta + 0.05 * rng.normal(size=15), fit.noise_dynamics + 0.1 * rng.normal(size=(3, 3))
    intercept = fit.intercept + 0.05 * rng.normal(size=3)
    _, g_theta, g_noise, g_intercept = noise_model_loss(model, theta, noise, X, U, intercept)
    num_theta = central_difference(lambda th: noise_model_loss(model, th, noise, X, U, intercept)[0], theta)
    num_noise = central_difference(
        lambda ph: noise_model_loss(model, theta, ph.reshape(3, 3), X, U, intercept)[0], noise.ravel()
    ).reshape(3, 3)
    num_intercept = central_difference(lambda c: noise_model_loss(model, theta, noise, X, U, c)[0], intercept)
    assert np.linalg.norm(g_theta - num_theta) / np.linalg.norm(num_theta) < 1e-6
    assert np.linalg.norm(g_noise - num_noise) / np.linalg.norm(num_noise) < 1e-6
    assert np.linalg.norm(g_intercept - num_intercept) / np.linalg.norm(num_intercept) < 1e-6
    # at the fit every block is stationary: 6 decades below the gradient at the least-squares start (Φ = 0, c = 0)
    start = least_squares(model, X, U).theta
    g_start = np.concatenate([g.ravel() for g in noise_model_loss(model, start, np.zeros((3, 3)), X, U)[1:]])
    g_fit = np.concatenate(
        [g.ravel() for g in noise_model_loss(model, fit.theta, fit.noise_dynamics, X, U, fit.intercept)[1:]]
    )
    assert fit.converged and np.linalg.norm(g_fit) < 1e-6 * np.linalg.norm(g_start)
    assert fit.losses[1] < fit.losses[0]


def test_weighted_loss_gradient_matches_central_differences_and_vanishes_at_its_fit():
    _, X, U = closed_loop_data(1, n_traj=6, T=15)
    model = full_linear_model(3, 2)
    S = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.2], [0.0, 0.2, 0.5]])
    theta = weighted_least_squares(model, X, U, S).theta
    value, grad = weighted_prediction_loss(model, theta + 0.1, S, X, U)
    numeric = central_difference(lambda th: weighted_prediction_loss(model, th, S, X, U)[0], theta + 0.1)
    assert np.linalg.norm(grad - numeric) / np.linalg.norm(numeric) < 1e-6
    assert np.linalg.norm(weighted_prediction_loss(model, theta, S, X, U)[1]) < 1e-10


def test_a_one_step_weighting_is_inert_when_every_row_has_its_own_parameters_and_not_otherwise():
    """With (A, B) free entry by entry every state equation has the same regressors, so any weight S gives the
    least-squares θ (Zellner's seemingly-unrelated-regressions identity): P-weighted LS is TPC. A model whose
    parameter enters two rows (a shared input gain) is moved by the weight."""
    _, X, U = closed_loop_data(2)
    full = full_linear_model(3, 2)
    S = np.diag([10.0, 1.0, 0.1])
    np.testing.assert_allclose(
        weighted_least_squares(full, X, U, S).theta, least_squares(full, X, U).theta, rtol=1e-9, atol=1e-12
    )
    A_basis = np.zeros((1, 3, 3))
    B_basis = np.zeros((1, 3, 2))
    B_basis[0, 1, 0] = B_basis[0, 2, 1] = 1.0  # one gain shared by two rows
    A_const = np.array([[1.02, 0.10, 0.0], [0.0, 0.97, 0.12], [0.04, 0.0, 0.94]])
    B_const = np.array([[0.0, 0.06], [0.0, 0.0], [0.02, 0.0]])
    shared = AffineParametricModel(A_const=A_const, B_const=B_const, A_basis=A_basis, B_basis=B_basis, names=("b",))
    weighted, plain = weighted_least_squares(shared, X, U, S).theta, least_squares(shared, X, U).theta
    assert abs(weighted[0] - plain[0]) > 1e-4


def test_the_noise_model_removes_most_of_the_closed_loop_bias_on_plant_data():
    """Closed-loop flights under an AR(1) disturbance (correlation 0.9): least squares is biased, the fit with
    the noise model is consistent in the noise's colour; over 5 seeds its error is less than half of LS's."""
    errors_ls, errors_ar = [], []
    model = full_linear_model(3, 2)
    for seed in range(5):
        truth, X, U = closed_loop_data(seed, n_traj=60)
        errors_ls.append(np.linalg.norm(least_squares(model, X, U).theta - truth))
        errors_ar.append(np.linalg.norm(noise_model_least_squares(model, X, U).theta - truth))
    assert np.mean(errors_ar) < 0.5 * np.mean(errors_ls), (errors_ls, errors_ar)


# ---- The candidates' closed-form fits (issue 16) where the weight and the noise model matter.
#
# P-weighted least squares is tested on a model whose parameters are shared between state equations: on the
# full (A, B) model any weight gives the least-squares θ (Zellner's identity), so a wrong weight would not show
# there. The AR(1) fit with intercept is tested against a known disturbance, for stationarity, for its gradients
# and for its refusals.


def shared_gain_model() -> AffineParametricModel:
    """Three parameters, two of them entering two state equations each (so the weight moves the fit)."""
    A_basis, B_basis = np.zeros((3, 3, 3)), np.zeros((3, 3, 2))
    A_basis[0, 0, 0] = A_basis[0, 1, 1] = 1.0  # one pole shared by two states
    B_basis[1, 1, 0] = B_basis[1, 2, 1] = 1.0  # one input gain shared by two states
    A_basis[2, 2, 0] = 1.0
    A_const = np.array([[0.0, 0.10, 0.0], [0.0, 0.0, 0.12], [0.0, 0.0, 0.94]])
    B_const = np.array([[0.0, 0.06], [0.0, 0.0], [0.02, 0.0]])
    return AffineParametricModel(A_const=A_const, B_const=B_const, A_basis=A_basis, B_basis=B_basis,
                                 names=("pole", "gain", "coupling"))  # fmt: skip


def rotated(eigenvalues, seed=0) -> np.ndarray:
    Q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return Q @ np.diag(eigenvalues) @ Q.T


def test_the_weighted_fit_is_the_stationary_point_of_its_loss_and_moves_with_the_weight():
    _, X, U = closed_loop_data(3, n_traj=20, T=20)
    model = shared_gain_model()
    S = rotated([4.0, 1.0, 0.2])
    fit = weighted_least_squares(model, X, U, S)
    assert fit.rank == 3 and fit.n_samples == X.shape[0] * 20 * 3
    value, grad = weighted_prediction_loss(model, fit.theta, S, X, U)
    assert np.linalg.norm(grad) < 1e-12 * max(1.0, value)
    numeric = central_difference(lambda th: weighted_prediction_loss(model, th, S, X, U)[0], fit.theta + 0.05)
    assert np.linalg.norm(
        weighted_prediction_loss(model, fit.theta + 0.05, S, X, U)[1] - numeric
    ) < 1e-6 * np.linalg.norm(numeric)
    # the weight matters here (no SUR identity), and only up to its scale
    assert np.linalg.norm(fit.theta - least_squares(model, X, U).theta) > 1e-4
    np.testing.assert_allclose(weighted_least_squares(model, X, U, 3.0 * S).theta, fit.theta, rtol=1e-10)
    # S and its transpose's symmetric part define the same loss, so the same fit
    skew = np.array([[0.0, 0.7, -0.2], [-0.7, 0.0, 0.4], [0.2, -0.4, 0.0]])
    np.testing.assert_allclose(weighted_least_squares(model, X, U, S + skew).theta, fit.theta, rtol=1e-10)


def test_a_semidefinite_weight_is_accepted_and_an_indefinite_one_refused():
    _, X, U = closed_loop_data(4, n_traj=20, T=20)
    model = shared_gain_model()
    for seed in range(20):  # a rotation whose zero eigenvalue rounds to a negative number
        singular = rotated([2.0, 1.0, 0.0], seed)
        if np.linalg.eigvalsh(0.5 * (singular + singular.T)).min() < 0.0:
            break
    else:
        pytest.fail("no rotation rounded the zero eigenvalue below zero")
    theta = weighted_least_squares(model, X, U, singular).theta
    assert np.all(np.isfinite(theta))
    value, grad = weighted_prediction_loss(model, theta, singular, X, U)
    assert np.linalg.norm(grad) < 1e-10 * max(1.0, value)
    with pytest.raises(DataError, match="weighted least squares: the weight S is not positive semidefinite"):
        weighted_least_squares(model, X, U, rotated([2.0, 1.0, -0.5]))


def ar1_data(seed: int, model, truth, N=200, T=60, mean=(0.3, -0.2, 0.1), rho=0.8, std=0.1):
    """Open-loop flights of the true model under an AR(1) disturbance of nonzero mean: w_t = μ + v_t,
    v_t = ρ v_{t−1} + η_t. Plain least squares is biased by both the colour and the mean."""
    rng = np.random.default_rng(seed)
    A, B = model.matrices(truth)
    X, U = np.zeros((N, T + 1, 3)), rng.normal(size=(N, T, 2))
    X[:, 0] = rng.normal(size=(N, 3))
    v = np.zeros((N, 3))
    for t in range(T):
        v = rho * v + std * rng.normal(size=(N, 3))
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + np.array(mean) + v
    return X, U


def test_the_noise_model_fit_with_intercept_recovers_theta_within_a_tenth_of_least_squares_bias():
    model, truth = shared_gain_model(), np.array([0.9, 0.1, 0.05])
    X, U = ar1_data(0, model, truth)
    bias = np.linalg.norm(least_squares(model, X, U).theta - truth)
    fit = noise_model_least_squares(model, X, U)
    assert fit.converged and bias > 0.04  # least squares is far off here
    assert np.linalg.norm(fit.theta - truth) <= bias / 10
    # the noise model it found is the disturbance's: Φ = ρ I and c = (I − Φ)μ
    np.testing.assert_allclose(fit.noise_dynamics, 0.8 * np.eye(3), atol=0.03)
    np.testing.assert_allclose(fit.intercept, 0.2 * np.array([0.3, -0.2, 0.1]), atol=0.01)


def test_the_noise_model_fit_is_a_stationary_point_of_its_loss_and_reports_that_loss():
    _, X, U = closed_loop_data(5, n_traj=20, T=20)
    model = shared_gain_model()
    fit = noise_model_least_squares(model, X, U, tol=1e-6)
    value, *gradient = noise_model_loss(model, fit.theta, fit.noise_dynamics, X, U, fit.intercept)
    _, *start = noise_model_loss(model, least_squares(model, X[:, 1:], U[:, 1:]).theta, np.zeros((3, 3)), X, U)
    flat = np.concatenate([g.ravel() for g in gradient])
    assert fit.converged and fit.gradient_ratio <= 1e-6
    assert np.linalg.norm(flat) <= 1e-6 * np.linalg.norm(np.concatenate([g.ravel() for g in start]))
    np.testing.assert_allclose(fit.losses[-1], value, rtol=1e-12)
    assert fit.losses[-1] < fit.losses[0]
    cut = noise_model_least_squares(model, X, U, max_evaluations=1)
    assert cut.converged is False and cut.evaluations <= 2


def test_the_noise_model_fit_in_a_box_stops_on_the_bound_that_holds_it_with_the_gradient_pointing_out():
    _, X, U = closed_loop_data(5, n_traj=20, T=20)
    model = shared_gain_model()
    free = noise_model_least_squares(model, X, U)
    lower, upper = free.theta - 1.0, free.theta + 1.0
    lower[0] = free.theta[0] + 0.05  # Θ excludes the free optimum's first parameter: the fit must rest on it
    fit = noise_model_least_squares(model, X, U, bounds=(lower, upper))
    assert fit.converged and np.all((lower <= fit.theta) & (fit.theta <= upper))
    assert abs(fit.theta[0] - lower[0]) <= 1e-8
    _, g_theta, g_noise, g_intercept = noise_model_loss(model, fit.theta, fit.noise_dynamics, X, U, fit.intercept)
    scale = np.linalg.norm(noise_model_loss(model, free.theta + 0.05, np.zeros((3, 3)), X, U)[1])
    assert g_theta[0] > 1e-3 * scale  # the loss would fall below the bound (KKT: the multiplier is positive)
    assert np.linalg.norm(np.concatenate([g_theta[1:], g_noise.ravel(), g_intercept])) <= 1e-6 * scale
    assert fit.losses[1] > free.losses[1]  # a constrained minimum is no lower than the free one


def test_the_noise_model_loss_gradients_are_its_finite_differences():
    _, X, U = closed_loop_data(8, n_traj=6, T=8)
    model = shared_gain_model()
    rng = np.random.default_rng(1)
    theta, F, c = rng.normal(size=3) * 0.3, rng.normal(size=(3, 3)) * 0.2, rng.normal(size=3) * 0.1
    _, g_theta, g_noise, g_intercept = noise_model_loss(model, theta, F, X, U, c)
    np.testing.assert_allclose(
        g_theta, central_difference(lambda th: noise_model_loss(model, th, F, X, U, c)[0], theta), rtol=1e-6
    )
    numeric_noise = central_difference(lambda f: noise_model_loss(model, theta, f.reshape(3, 3), X, U, c)[0], F.ravel())
    np.testing.assert_allclose(g_noise.ravel(), numeric_noise, rtol=1e-6)
    np.testing.assert_allclose(
        g_intercept, central_difference(lambda cc: noise_model_loss(model, theta, F, X, U, cc)[0], c), rtol=1e-6
    )


def test_the_noise_model_fit_takes_two_steps_and_refuses_fewer_or_non_finite_data():
    _, X, U = closed_loop_data(6, n_traj=30, T=2)
    model = shared_gain_model()
    assert np.all(np.isfinite(noise_model_least_squares(model, X, U).theta))  # T = 2 is enough
    with pytest.raises(DataError, match="noise-model least squares: each trajectory needs at least 2 steps"):
        noise_model_least_squares(model, X[:, :2], U[:, :1])
    for bad_X, bad_U in [(X.copy(), U), (X, U.copy())]:
        (bad_X if bad_X is not X else bad_U)[0, 1, 0] = np.nan
        with pytest.raises(DataError, match="least squares: states or inputs contain NaN or Inf"):
            noise_model_least_squares(model, bad_X, bad_U)


def test_the_noise_model_fit_names_an_undetermined_parameter():
    _, X, U = closed_loop_data(7, n_traj=10, T=10)
    model = shared_gain_model()
    with pytest.raises(DataError, match=r"noise-model least squares: the data determine only 2 of 3 parameters"):
        noise_model_least_squares(model, X, np.zeros_like(U))  # no input: the gain is not identified
    with pytest.raises(DataError, match=r"weighted least squares: the data determine only 2 of 3 parameters"):
        weighted_least_squares(model, X, np.zeros_like(U), np.eye(3))
