"""The step-rule methods' rounding probe (spc_cli/methods/step_rule.py): a rerun from a perturbed start tells a
reproducible result from a rounding-chaotic one, a reproduced finding of no minimum, and how far the objective
moved between the two results."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, optimize
from spc_cli.surrogates import SurrogateEvaluation
from tests.support.quadratics import quadratic


class ProbeContext:
    """What the rounding probe reads of a method's inputs: its name, θ_TPC and θ_emp, named random streams, a log."""

    def __init__(self, start=None):
        from spc_cli.methods import parse_method

        self.messages = []
        self.method = parse_method("plan-only")
        self.theta0 = self.theta_emp0 = start

    def rng(self, stream):
        from spc_cli.stages.common import rng_stream

        return rng_stream(0, stream)

    def log(self, message):
        self.messages.append(message)

    detail = log


def probe(objective, start, box, settings):
    # the probe's rerun in this process (a refine run reruns in a worker under another BLAS kernel)
    from spc_cli.methods import Problem
    from spc_cli.methods.step_rule import rerun_perturbed, rounding_probe

    def setup_again():
        return Problem(objective, start, box, lambda p: (p, None))

    res = optimize(objective, start, start, box, settings, np.random.default_rng(0))
    ctx = ProbeContext(start)

    def rerun(kept_start):
        return rerun_perturbed(ctx, setup_again(), settings, kept_start)

    V = lambda th: float(1 + th @ th)  # noqa: E731
    return rounding_probe(ctx, res, setup_again(), V, rerun, "this process"), ctx


@pytest.mark.parametrize("rule", ["lbfgs", "armijo"])
def test_rounding_probe_finds_a_converged_result_reproducible_under_every_rule(rule):
    out, ctx = probe(
        quadratic(np.diag([30.0, 1.0]), np.ones(2)),
        np.zeros(2),
        Box(-np.ones(2) * 5, np.ones(2) * 5),
        OptimizerSettings(rule=rule, max_iterations=500, tol=1e-10),
    )
    assert out["rounding_probe_parameter_change"] < 1e-9 and out["rounding_probe_deployment_change"] < 1e-9
    assert out["rounding_chaotic"] is False and "rounding probe" in ctx.messages[0]


def test_rounding_probe_separates_a_contraction_from_a_chaotic_iteration():
    settings = OptimizerSettings(rule="fixed", scaling="none", step_size=1.0, max_iterations=100, window=0, tol=1e-300)
    # a contraction: the perturbation dies out
    out, _ = probe(
        quadratic(np.diag([1.5, 0.5]), np.ones(2)), np.zeros(2), Box(-np.ones(2) * 5, np.ones(2) * 5), settings
    )
    assert out["rounding_probe_parameter_change"] < 1e-11
    assert out["rounding_probe_deployment_change"] < 1e-11 and out["rounding_chaotic"] is False

    # gradient steps that are the logistic map θ ← 3.9 θ (1 − θ): chaotic, so 1e-12 grows to O(1)
    def logistic(theta, _emp):
        g = theta - 3.9 * theta * (1 - theta)
        return SurrogateEvaluation(value=0.0, gradient=g, self_cost=0.0)

    out, ctx = probe(logistic, np.array([0.3]), Box(np.zeros(1), np.ones(1)), settings)
    assert out["rounding_probe_parameter_change"] > 1e-3 and out["rounding_chaotic"] is True
    assert "rounding probe" in ctx.messages[0]


def test_the_probe_says_whether_a_finding_of_no_minimum_reproduces():
    # f(θ) = −1/(2 − θ₀)² + θ₁²: no minimum in the box; the rerun from a perturbed start finds none either
    def singular(theta, _emp):
        d = 2.0 - theta[0]
        value = float(-1.0 / d**2 + theta[1] ** 2)
        return SurrogateEvaluation(value=value, gradient=np.array([-2.0 / d**3, 2 * theta[1]]), self_cost=value)

    settings = OptimizerSettings(rule="lbfgs", max_iterations=1000, unbounded_factor=1e3)
    out, _ = probe(singular, np.array([0.0, 1.0]), Box(np.array([-1.0, -1.0]), np.array([3.0, 1.0])), settings)
    assert out["no_minimum_reproduced"] is True
    # a bounded objective has a minimum: nothing to reproduce, whatever the rerun does
    out, _ = probe(
        quadratic(np.diag([30.0, 1.0]), np.ones(2)), np.zeros(2), Box(-np.ones(2) * 5, np.ones(2) * 5), settings
    )
    assert out["no_minimum_reproduced"] is False


def test_the_probe_measures_the_objective_between_the_two_results():
    from spc_cli.methods import Problem as MethodSetup
    from spc_cli.methods.step_rule import fixed_objective as _fixed_objective
    from spc_cli.methods.step_rule import rounding_probe

    bowl = quadratic(np.diag([4.0, 1.0]), np.ones(2))

    def objective(theta, emp):  # the bowl lifted to a floor of 1, so a relative change is defined
        f = bowl(theta, emp)
        return SurrogateEvaluation(value=f.value + 1.0, gradient=f.gradient, self_cost=f.value + 1.0)

    box = Box(-np.ones(2) * 5, np.ones(2) * 5)
    setup = MethodSetup(objective, np.zeros(2), box, lambda p: (p, None))
    res = optimize(objective, np.zeros(2), np.zeros(2), box, OptimizerSettings(tol=1e-12), np.random.default_rng(0))
    f = _fixed_objective(setup, np.zeros(2), paper_reading=False)
    moved = res.theta + np.array([0.0, 1e-2])  # a rerun that ended elsewhere, where the objective is higher
    out = rounding_probe(ProbeContext(), res, setup, None, lambda _k: ("ok", (moved, False)), "p", f)
    expected = abs(objective(moved, None).value - objective(res.theta, None).value) / abs(
        objective(res.theta, None).value
    )
    assert out["rounding_probe_objective_change"] == pytest.approx(expected, rel=1e-12) and expected > 1e-6
    assert out["rounding_chaotic"] is True  # θ moved by 1e-2 (no V here)
    # an objective that changes with θ_emp updates has no one value to compare
    assert (
        _fixed_objective(MethodSetup(objective, np.zeros(2), box, lambda p: p, update_theta_emp=abs), None, False)
        is None
    )
