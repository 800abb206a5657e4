"""The reference propagation term d_t(θ) (spc_cli/reference_propagation.py): its algebra and chain rule, and
every objective's gradient and the prediction loss with the term, on a tracking model."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.diffctrl import DiffCtrlWindows, diffctrl_loss
from spc_cli.lq import QuadraticCost
from spc_cli.reference_propagation import ReferencePropagation, propagation_term
from spc_cli.surrogates import ScenarioSet, cw_reg_objective, plan_only_objective, regret_objective, spc_surrogate
from spc_cli.sysid import PredictionLoss, residuals
from spc_cli.systems.linear import full_linear_model


def test_propagation_term_algebra():
    rng = np.random.default_rng(3)
    n, m, K = 3, 2, 6
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    r, u = rng.normal(size=(K + 1, n)), rng.normal(size=(K, m))
    ref = ReferencePropagation(r, u)
    d = ref.term(A, B, K)
    np.testing.assert_allclose(d, np.array([A @ r[t] + B @ u[t] - r[t + 1] for t in range(K)]), atol=1e-14)
    np.testing.assert_allclose(ref.term(A, B, 3, start=2), d[2:5], atol=1e-14)
    np.testing.assert_allclose(propagation_term(A, B, r[None], u[None])[0], d, atol=1e-14)
    # chain: the gradient in (A, B) of Σ g_t · d_t, against central differences
    g = rng.normal(size=(K, n))
    dA, dB = ref.chain(g)
    h = 1e-6
    for M, dM, which in ((A, dA, 0), (B, dB, 1)):
        for idx in np.ndindex(M.shape):
            E = np.zeros_like(M)
            E[idx] = h
            args_p = (A + E, B) if which == 0 else (A, B + E)
            args_m = (A - E, B) if which == 0 else (A, B - E)
            fd = (np.sum(g * ref.term(*args_p, K)) - np.sum(g * ref.term(*args_m, K))) / (2 * h)
            assert abs(fd - dM[idx]) < 1e-8


@pytest.fixture
def tracking_problem():
    """A 3-state, 2-input full linear model with a random reference: every objective carries d_t(θ)."""
    rng = np.random.default_rng(11)
    n, m, T, N = 3, 2, 12, 4
    base = full_linear_model(n, m)
    A = np.array([[1.02, 0.1, 0.0], [0.0, 0.95, 0.1], [0.05, 0.0, 0.9]])
    B = rng.normal(size=(n, m)) * 0.3
    ref = ReferencePropagation(rng.normal(size=(T + 1, n)), rng.normal(size=(T, m)))
    model = type(base)(**{**base.__dict__, "propagation": ref})
    theta = np.concatenate([A.ravel(), B.ravel()])
    cost = QuadraticCost(np.diag([1.0, 0.5, 2.0]), np.diag([0.3, 0.2]), 2.0 * np.eye(n))
    scenarios = ScenarioSet(x0=rng.normal(size=(N, n)), W=0.1 * rng.normal(size=(N, T, n)) + 0.03)
    return model, theta, cost, scenarios, rng


def directional_check(objective, theta, rng, h=1e-5):
    """Relative error of the analytic directional derivative against a central difference (3 directions)."""
    worst = 0.0
    for _ in range(3):
        v = rng.normal(size=theta.shape)
        v /= np.linalg.norm(v)
        analytic = float(objective(theta).gradient @ v)
        fd = (objective(theta + h * v).value - objective(theta - h * v).value) / (2 * h)
        worst = max(worst, abs(analytic - fd) / max(abs(fd), 1e-12))
    return worst


def test_surrogate_gradients_with_the_term_match_central_differences(tracking_problem):
    model, theta, cost, scenarios, rng = tracking_problem
    theta_emp = theta + 0.02 * rng.normal(size=theta.shape)
    X = rng.normal(size=(5, 13, 3))
    U = rng.normal(size=(5, 12, 2))
    pred = PredictionLoss.from_data(model, X, U)
    objectives = {
        "plan-only": lambda th: plan_only_objective(model, th, scenarios, cost),
        "f-spc": lambda th: spc_surrogate(model, th, theta_emp, scenarios, cost),
        "r-spc": lambda th: regret_objective(model, th, theta_emp, scenarios, cost, theta, 0.3),
        "cw-reg": lambda th: cw_reg_objective(model, th, scenarios, cost, pred, 1.0, 2.0, 3.0),
    }
    for name, objective in objectives.items():
        assert directional_check(objective, theta, rng) < 1e-6, name
    # the term matters: without it the same objective has another gradient
    plain = type(model)(**{**model.__dict__, "propagation": None})
    g_with = plan_only_objective(model, theta, scenarios, cost).gradient
    g_without = plan_only_objective(plain, theta, scenarios, cost).gradient
    assert np.linalg.norm(g_with - g_without) > 1e-3 * np.linalg.norm(g_with)


def test_prediction_loss_with_the_term_is_the_residual_mean_square(tracking_problem):
    model, theta, _, _, rng = tracking_problem
    X = rng.normal(size=(5, 13, 3))
    U = rng.normal(size=(5, 12, 2))
    pred = PredictionLoss.from_data(model, X, U)
    W = residuals(model, theta, X, U)
    A, B = model.matrices(theta)
    direct = X[:, 1:] - X[:, :-1] @ A.T - U @ B.T - model.drift(A, B, 12)
    np.testing.assert_allclose(W, direct, atol=1e-12)
    np.testing.assert_allclose(pred.value(theta), np.mean(direct**2), rtol=1e-10)


def test_diffctrl_gradient_with_the_term_matches_central_differences(tracking_problem):
    model, theta, cost, scenarios, rng = tracking_problem
    N = 5
    starts = np.array([0, 3, 7])
    windows = DiffCtrlWindows(
        x0=rng.normal(size=(3, 3)),
        W=0.1 * rng.normal(size=(3, N, 3)),
        preview=0.05 * rng.normal(size=(3, N, 3)),
        lower=np.full((3, N, 2), -0.8),
        upper=np.full((3, N, 2), 0.8),
        start=starts,
    )
    params = np.concatenate([theta, np.log(np.diag(cost.Q)), np.log(np.diag(cost.R))])
    world = theta + 0.01 * rng.normal(size=theta.shape)

    def objective(p):
        return diffctrl_loss(model, p, world, cost, windows)

    assert directional_check(objective, params, rng, h=1e-6) < 1e-6
