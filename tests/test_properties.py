"""Property-based tests of the LQ core and of least squares (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spc_cli.lq import QuadraticCost, dense_lq_matrices, riccati_factor, solve_affine_lq
from spc_cli.surrogates import ScenarioSet, spc_surrogate
from spc_cli.sysid import least_squares
from spc_cli.systems import full_linear_model
from tests.support.common import central_difference

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def lq_problems(draw):
    """Random (A, B) with spectral radius in [0.3, 1.3] (stable and unstable), Q ⪰ 0, R ≻ 0, P ⪰ 0."""
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 3))
    T = draw(st.integers(1, 12))
    radius = draw(st.floats(0.3, 1.3))
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= radius / max(np.abs(np.linalg.eigvals(A)).max(), 1e-9)
    B = rng.normal(size=(n, m))
    L = rng.normal(size=(n, n)) * (rng.random((n, n)) < 0.7)
    Q = L @ L.T  # positive semidefinite, possibly singular
    M = rng.normal(size=(m, m))
    R = M @ M.T + 0.1 * np.eye(m)
    P = np.diag(rng.random(n))
    scenarios = ScenarioSet(x0=rng.normal(size=(3, n)), W=0.3 * rng.normal(size=(3, T, n)))
    return A, B, QuadraticCost(Q, R, P), scenarios, rng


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


@SETTINGS
@given(lq_problems())
def test_surrogate_gradient_equals_finite_differences_on_random_problems(problem):
    A, B, cost, sc, rng = problem
    model = full_linear_model(*B.shape)
    theta = np.concatenate([A.ravel(), B.ravel()])
    theta_emp = theta + 0.05 * rng.normal(size=theta.size)
    analytic = spc_surrogate(model, theta, theta_emp, sc, cost).gradient
    numeric = central_difference(lambda th: spc_surrogate(model, th, theta_emp, sc, cost).value, theta, h=1e-6)
    scale = max(np.linalg.norm(numeric), 1e-8)
    assert np.linalg.norm(analytic - numeric) / scale < 1e-5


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
