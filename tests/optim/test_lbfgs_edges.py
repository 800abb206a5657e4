"""L-BFGS-B's edges in the optimizer (``spc_cli.optim``): an objective not finite at the start is a RefineDiverged at
iteration 0 with no trace row; a budget of one iteration takes exactly one step."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, RefineDiverged, optimize
from spc_cli.surrogates import SurrogateEvaluation

BOX = Box(-10.0 * np.ones(1), 10.0 * np.ones(1))


def _run(objective, start: float, **settings):
    options = {"rule": "lbfgs", "scaling": "none", "max_iterations": 200, "tol": 1e-9, **settings}
    return optimize(
        objective, np.array([start]), np.zeros(1), BOX, OptimizerSettings(**options), np.random.default_rng(0)
    )


def _bowl_defined_above(edge: float):
    """f(θ) = θ² where θ > edge, not defined (NaN) below."""

    def objective(theta, _emp):
        if theta[0] <= edge:
            return SurrogateEvaluation(value=np.nan, gradient=np.full(1, np.nan), self_cost=np.nan)
        return SurrogateEvaluation(value=float(theta[0] ** 2), gradient=2.0 * theta, self_cost=float(theta[0] ** 2))

    return objective


@pytest.mark.parametrize("rule", ["lbfgs", "armijo"])
def test_an_objective_not_finite_at_the_start_diverges_at_iteration_zero(rule):
    with pytest.raises(RefineDiverged, match="at iteration 0$") as error:
        _run(_bowl_defined_above(1.0), 0.5, rule=rule)
    assert error.value.iteration == 0 and all(len(column) == 0 for column in error.value.trace.values())


def test_a_budget_of_one_iteration_takes_one_step():
    bowl = _bowl_defined_above(-np.inf)
    res = _run(bowl, 3.0, max_iterations=1)
    assert res.steps == 1 and res.stop_reason == "iteration-limit" and len(res.trace["loss"]) == 2
    assert res.trace["loss"][1] < res.trace["loss"][0]
