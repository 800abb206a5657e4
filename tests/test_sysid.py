"""Least squares, residual scenarios and θ_emp."""

import numpy as np
import pytest

from spc_cli.errors import DataError
from spc_cli.surrogates import ScenarioSet
from spc_cli.sysid import (
    PooledLeastSquares,
    empirical_evaluation_parameter,
    least_squares,
    prediction_mse,
    residuals,
)
from spc_cli.systems import full_linear_model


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
