"""The spread's share of the self-evaluation (``spc_cli.surrogates.spread_share``) on a tracking model, whose plan
carries the reference propagation term d_t(θ): the share is c(A) over the plan-only objective F̄(θ) with that term,
not over the objective of the model without it."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.lq import QuadraticCost
from spc_cli.reference_propagation import ReferencePropagation
from spc_cli.surrogates import ScenarioSet, plan_only_objective, spread_cost, spread_share
from spc_cli.systems import full_linear_model


def test_on_a_tracking_model_the_spread_share_is_the_spread_over_the_plan_only_objective_with_its_term():
    rng = np.random.default_rng(11)
    n, m, T, N = 3, 2, 12, 4
    base = full_linear_model(n, m)
    reference = ReferencePropagation(rng.normal(size=(T + 1, n)), rng.normal(size=(T, m)))
    model = type(base)(**{**base.__dict__, "propagation": reference})
    plain = type(base)(**{**base.__dict__, "propagation": None})
    A = np.array([[1.02, 0.1, 0.0], [0.0, 0.95, 0.1], [0.05, 0.0, 0.9]])
    theta = np.concatenate([A.ravel(), (0.3 * rng.normal(size=(n, m))).ravel()])
    cost = QuadraticCost(np.diag([1.0, 0.5, 2.0]), np.diag([0.3, 0.2]), 2.0 * np.eye(n))
    scenarios = ScenarioSet(x0=rng.normal(size=(N, n)), W=0.1 * rng.normal(size=(N, T, n)) + 0.03)
    c, _ = spread_cost(A, scenarios.deviations, cost)
    assert c > 0.0
    with_term = spread_share(model, theta, scenarios, cost)
    assert with_term == pytest.approx(c / plan_only_objective(model, theta, scenarios, cost).value, rel=1e-12)
    # the term matters: the same θ without it plans otherwise, and its share is another number
    without = spread_share(plain, theta, scenarios, cost)
    assert without == pytest.approx(c / plan_only_objective(plain, theta, scenarios, cost).value, rel=1e-12)
    assert abs(with_term - without) > 1e-3 * without
