"""The candidates' closed-form fits (issue 16) where the weight and the noise model matter.

P-weighted least squares is tested on a model whose parameters are shared between state equations: on the
full (A, B) model any weight gives the least-squares θ (Zellner's identity), so a wrong weight would not show
there. The AR(1) fit with intercept is tested against a known disturbance, for stationarity, for its gradients
and for its refusals.
"""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import DataError
from spc_cli.model import AffineParametricModel
from spc_cli.sysid import (
    least_squares,
    noise_model_least_squares,
    noise_model_loss,
    weighted_least_squares,
    weighted_prediction_loss,
)
from tests.support.common import central_difference
from tests.test_candidates import closed_loop_data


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
