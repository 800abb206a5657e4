"""The candidates' closed-form fits (issue 16) where the weight and the noise model matter.

P-weighted least squares is tested on a model whose parameters are shared between state equations: on the
full (A, B) model any weight gives the least-squares θ (Zellner's identity), so a wrong weight would not show
there. The AR(1) fit is tested for its stopping rule, its flags and its refusals.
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

from .conftest import central_difference
from .test_candidates import closed_loop_data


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


def test_the_noise_model_fit_stops_at_the_first_alternation_that_gains_less_than_tol():
    _, X, U = closed_loop_data(5, n_traj=20, T=20)
    model = shared_gain_model()
    for tol in (0.99, 1e-3, 1e-9):
        fit = noise_model_least_squares(model, X, U, max_alternations=500, tol=tol)
        gains = [(a - b) / abs(a) for a, b in zip(fit.losses, fit.losses[1:], strict=False)]
        assert fit.converged is True and len(gains) >= 1
        assert gains[-1] <= tol and all(g > tol for g in gains[:-1]), (tol, gains)
        # the losses are the loss of the fit's own (θ, Φ) at the end
        np.testing.assert_allclose(fit.losses[-1], noise_model_loss(model, fit.theta, fit.noise_dynamics, X, U)[0])
    cut = noise_model_least_squares(model, X, U, max_alternations=1)
    assert cut.converged is False and len(cut.losses) == 1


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
