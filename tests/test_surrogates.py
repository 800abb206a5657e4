"""Scenario objective decomposition and exact gradients against finite differences."""

import numpy as np
import pytest

from spc_cli.surrogates import (
    plan_only_objective,
    scenario_objective,
    scenario_objective_bruteforce,
    scenario_optimal_control,
    spc_surrogate,
)
from spc_cli.systems import full_linear_model
from tests.support.common import central_difference


def theta_of(A, B):
    return np.concatenate([A.ravel(), B.ravel()])


def test_wbar_decomposition_equals_bruteforce(small_problem):
    A, B, cost, sc = small_problem
    U = np.random.default_rng(3).normal(size=(sc.count, sc.horizon, B.shape[1]))
    np.testing.assert_allclose(
        scenario_objective(A, B, U, sc, cost), scenario_objective_bruteforce(A, B, U, sc, cost), rtol=1e-12
    )


def test_scenario_optimal_control_minimizes_bruteforce_objective(small_problem):
    A, B, cost, sc = small_problem
    U, _ = scenario_optimal_control(A, B, cost, sc.w_bar, sc.x0)
    base = scenario_objective_bruteforce(A, B, U, sc, cost)
    rng = np.random.default_rng(4)
    for _ in range(5):
        perturbed = U + 1e-3 * rng.normal(size=U.shape)
        assert np.all(scenario_objective_bruteforce(A, B, perturbed, sc, cost) > base)


@pytest.mark.parametrize("emp_offset", [0.0, 0.05], ids=["theta_emp=theta0", "theta_emp!=theta0"])
def test_spc_surrogate_gradient_matches_finite_differences(small_problem, emp_offset):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta0 = theta_of(A, B)
    theta_emp = theta0 + emp_offset * np.random.default_rng(5).normal(size=theta0.size)
    theta = theta0 + 0.01 * np.random.default_rng(6).normal(size=theta0.size)  # away from θ_emp
    for point in (theta0, theta):
        analytic = spc_surrogate(model, point, theta_emp, sc, cost).gradient
        numeric = central_difference(lambda th: spc_surrogate(model, th, theta_emp, sc, cost).value, point)
        assert np.linalg.norm(analytic - numeric) / np.linalg.norm(numeric) < 1e-6


def test_plan_only_gradient_matches_finite_differences(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta = theta_of(A, B)
    analytic = plan_only_objective(model, theta, sc, cost).gradient
    numeric = central_difference(lambda th: plan_only_objective(model, th, sc, cost).value, theta)
    assert np.linalg.norm(analytic - numeric) / np.linalg.norm(numeric) < 1e-6


def test_surrogate_at_theta_emp_equals_self_cost(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta = theta_of(A, B)
    ev = spc_surrogate(model, theta, theta, sc, cost)
    np.testing.assert_allclose(ev.value, ev.self_cost)
    np.testing.assert_allclose(ev.value, plan_only_objective(model, theta, sc, cost).value)
    # at θ = θ_emp the evaluation term is stationary in U, so ∇L̃ = 2 ∇(plan-only)
    np.testing.assert_allclose(ev.gradient, 2 * plan_only_objective(model, theta, sc, cost).gradient, rtol=1e-9)
