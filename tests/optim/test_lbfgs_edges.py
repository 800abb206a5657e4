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


def test_an_accepted_iterate_is_not_evaluated_again():
    # scipy's last trial of a line search is the iterate it accepts: the callback reuses that evaluation (each
    # objective evaluation is one whole surrogate solve), so the one point evaluated twice in a row is the start
    # (by the optimizer for its first trace row, then by scipy's first call)
    calls: list[np.ndarray] = []
    scale = np.array([30.0, 1.0, 4.0])

    def bowl(theta, _emp):
        calls.append(theta.copy())
        r = theta - 0.3
        return SurrogateEvaluation(value=float(r @ (scale * r)), gradient=2.0 * scale * r, self_cost=0.0)

    box = Box(-np.ones(3), np.ones(3))
    settings = OptimizerSettings(rule="lbfgs", scaling="none", max_iterations=200, tol=1e-10)
    res = optimize(bowl, np.zeros(3), np.zeros(3), box, settings, np.random.default_rng(0))
    assert res.stop_reason == "converged" and res.steps >= 3
    assert res.evaluations == len(calls)
    again = [k for k, (a, b) in enumerate(zip(calls, calls[1:], strict=False)) if np.array_equal(a, b)]
    assert again == [0] and "restart" not in res.stop_detail
