"""Eq. (4) and eq. (6) by hand: the one-step prediction MSE of known errors, the counterfactual rollout of a
tracking model (its own reference term included), and the plan-only objective's self cost."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.surrogates import ScenarioSet, plan_only_objective
from spc_cli.sysid import counterfactual_rollout, prediction_mse
from spc_cli.systems import build_task, full_linear_model
from tests.support.common import ROOT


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


def test_the_plan_only_objectives_self_cost_is_its_value(small_problem):
    A, B, cost, scenarios = small_problem
    model = full_linear_model(*B.shape)
    ev = plan_only_objective(model, np.concatenate([A.ravel(), B.ravel()]), scenarios, cost)
    assert ev.self_cost == ev.value
