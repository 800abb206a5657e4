"""The fields an objective reports besides its value (they fill the refine trace's columns): R-SPC's regret
splits into the cost of θ's plans under θ_emp and its floor, and V's self cost is V itself."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.surrogates import plan_only_objective, regret_objective
from spc_cli.systems import build_task, full_linear_model
from tests.support.common import SMOKE


def test_the_regret_is_the_cost_under_theta_emp_minus_its_floor(small_problem):
    A, B, cost, scenarios = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    theta0 = theta_emp + 0.01
    floor = plan_only_objective(model, theta_emp, scenarios, cost).value
    rng = np.random.default_rng(3)
    for theta in (theta_emp, theta_emp + 0.04 * rng.normal(size=theta_emp.size)):
        ev = regret_objective(model, theta, theta_emp, scenarios, cost, theta0, rho=0.5)
        assert ev.self_cost == pytest.approx(floor, rel=1e-12)
        proximal = 0.5 * float((theta - theta0) @ (theta - theta0))
        assert ev.emp_cost - ev.self_cost == pytest.approx(ev.value - proximal, rel=1e-9, abs=1e-12)
        assert ev.emp_cost >= ev.self_cost - 1e-9 * floor
    at = regret_objective(model, theta_emp, theta_emp, scenarios, cost, theta0, rho=0.5)
    assert at.emp_cost == pytest.approx(at.self_cost, rel=1e-10)  # θ_emp's own plans are optimal under θ_emp


def test_the_deployment_objectives_self_cost_is_v():
    task = build_task(load_config(SMOKE))
    deployment = task.deployment_scenarios(np.random.default_rng(0))
    w_bar = np.zeros((task.horizon, task.plant.state_dim))
    ev = task.deployment_objective(task.theta_true, w_bar, deployment)
    assert ev.self_cost == ev.value and ev.value == pytest.approx(
        task.deployment_cost(task.theta_true, w_bar, deployment)
    )


def test_a_fixed_term_is_computed_once_per_key_and_never_served_for_another(small_problem):
    _, _, _, scenarios = small_problem
    calls = []

    def compute(value):
        def run():
            calls.append(value)
            return value

        return run

    first, second = np.eye(2), 2.0 * np.eye(2)
    assert scenarios.fixed_term("spread cost", (first,), compute(1.0)) == 1.0
    assert scenarios.fixed_term("spread cost", (first,), compute(99.0)) == 1.0  # cached under its key
    assert scenarios.fixed_term("spread cost", (second,), compute(2.0)) == 2.0  # another θ_emp: computed
    assert scenarios.fixed_term("regret floor", (first,), compute(3.0)) == 3.0  # another term: computed
    assert calls == [1.0, 2.0, 3.0]


def test_cw_regs_self_cost_is_the_plan_only_cost_of_its_theta(small_problem):
    from spc_cli.surrogates import cw_reg_objective
    from spc_cli.sysid import PredictionLoss

    A, B, cost, scenarios = small_problem
    model = full_linear_model(*B.shape)
    theta = np.concatenate([A.ravel(), B.ravel()]) + 0.01
    rng = np.random.default_rng(4)
    pred = PredictionLoss.from_data(model, rng.normal(size=(4, 7, 3)), rng.normal(size=(4, 6, 2)))
    ev = cw_reg_objective(model, theta, scenarios, cost, pred, 0.5, 2.0, 3.0)
    assert ev.self_cost == pytest.approx(plan_only_objective(model, theta, scenarios, cost).value, rel=1e-12)
