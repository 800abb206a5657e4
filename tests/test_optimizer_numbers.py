"""The optimizer's bookkeeping on a known quadratic: every objective evaluation counted, Armijo's sufficient
decrease at every accepted step, its last step handed on, the progress callback, the bias column, the box's
at-bound test, the probe mode reaching the Lipschitz estimate, a trial with a non-finite gradient rejected,
and the settings' refusals."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, estimate_gradient_lipschitz, optimize
from spc_cli.surrogates import SurrogateEvaluation

H = np.diag([1.0, 30.0, 4.0])
TARGET = np.array([0.3, -0.2, 0.1])
BOX = Box(np.array([-1.0, -1.0, -0.5]), np.array([1.0, 1.0, 0.5]))


class Counted:
    """½ (θ − a)ᵀ H (θ − a), counting its calls."""

    def __init__(self):
        self.calls = 0

    def __call__(self, theta, _emp):
        self.calls += 1
        d = theta - TARGET
        return SurrogateEvaluation(value=0.5 * float(d @ H @ d), gradient=H @ d, self_cost=0.0)


@pytest.mark.parametrize("rule", ["armijo", "lipschitz"])
def test_every_evaluation_is_counted_in_the_trace_and_the_result(rule):
    objective = Counted()
    settings = OptimizerSettings(rule=rule, scaling="box", max_iterations=15, lipschitz_samples=3)
    res = optimize(objective, np.zeros(3), None, BOX, settings, np.random.default_rng(0))
    assert res.evaluations == objective.calls
    assert res.trace["evaluations"][-1] <= res.evaluations and res.trace["evaluations"][0] >= 1
    assert np.all(np.diff(res.trace["evaluations"]) >= 1)  # each accepted step costs at least one evaluation


def test_armijo_accepts_only_sufficient_decrease_and_hands_on_its_last_step():
    objective = Counted()
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=30, sigma=0.3, tol=0.0, window=0)
    res = optimize(objective, np.array([0.9, 0.9, -0.4]), None, BOX, settings, np.random.default_rng(0))
    D = BOX.half_widths
    assert res.steps >= 5
    for k in range(res.steps):
        theta, after = res.thetas[k], res.thetas[k + 1]
        g_z = D * objective(theta, None).gradient
        dz = (after - theta) / D
        assert res.trace["loss"][k + 1] <= res.trace["loss"][k] + 0.3 * float(g_z @ dz) + 1e-15
    assert res.last_step == res.trace["accepted_step"][res.steps - 1] and np.isfinite(res.last_step)
    assert res.step_size == np.nanmin(res.trace["accepted_step"])


def test_progress_is_reported_at_every_accepted_iterate():
    seen = []
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=6, tol=0.0, window=0)
    res = optimize(
        Counted(), np.zeros(3), None, BOX, settings, np.random.default_rng(0), progress=lambda k, K: seen.append((k, K))
    )
    assert seen == [(k, 6) for k in range(res.steps + 1)] + [(6, 6)]  # each iterate, then done


def test_the_bias_column_is_v_minus_the_surrogate():
    def V(theta):
        return float(np.sum(theta**2)) + 1.0

    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=5)
    res = optimize(Counted(), np.zeros(3), None, BOX, settings, np.random.default_rng(0), deployment_cost=V)
    np.testing.assert_allclose(res.trace["bias"], res.trace["deployment_cost"] - res.trace["loss"], rtol=0, atol=0)
    np.testing.assert_allclose(res.trace["deployment_cost"], [V(t) for t in res.thetas], rtol=1e-15)


def test_a_trial_with_a_non_finite_gradient_is_rejected_not_taken():
    def partly_defined(theta, _emp):
        d = theta - TARGET
        gradient = H @ d if theta[1] > -0.1 else np.full(3, np.nan)  # the gradient leaves its domain below −0.1
        return SurrogateEvaluation(value=0.5 * float(d @ H @ d), gradient=gradient, self_cost=0.0)

    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=40, initial_step=5.0)
    res = optimize(partly_defined, np.array([0.0, 0.5, 0.0]), None, BOX, settings, np.random.default_rng(0))
    assert np.all(res.thetas[:, 1] > -0.1) and np.all(np.isfinite(res.trace["grad_norm"]))


def test_the_probe_mode_reaches_the_lipschitz_estimate():
    for mode in ("per-coordinate", "isotropic"):
        settings = OptimizerSettings(rule="lipschitz", scaling="none", max_iterations=1, lipschitz_samples=4,
                                     lipschitz_probe_mode=mode)  # fmt: skip
        res = optimize(Counted(), np.zeros(3), None, BOX, settings, np.random.default_rng(3))
        direct = estimate_gradient_lipschitz(Counted(), None, BOX, np.random.default_rng(3), 4,
                                             settings.lipschitz_probe, mode, scale=np.ones(3))  # fmt: skip
        assert res.lipschitz_estimate == direct


def test_the_box_knows_which_coordinates_are_at_a_bound():
    box = Box(np.array([-3.0, 0.2, -0.5]), np.array([-1.0, 0.3, 0.5]))  # widths 2, 0.1, 1
    at = box.at_bound
    np.testing.assert_array_equal(at(np.array([-3.0, 0.3, 0.0])), [True, True, False])
    np.testing.assert_array_equal(at(np.array([-1.0 - 1e-10, 0.2 + 5e-10, 0.5 - 2e-9])), [True, True, False])
    np.testing.assert_array_equal(at(np.array([-2.0, 0.25, -0.5 + 5e-10])), [False, False, True])
    assert box.on_boundary_fraction(np.array([-3.0, 0.25, 0.5])) == pytest.approx(2 / 3)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (dict(rule="newton"), "^unknown step rule 'newton'; expected one of lbfgs, armijo, lipschitz, fixed, adam$"),
        (dict(rule="fixed"), "^the fixed rule needs a positive step_size$"),
        (dict(rule="fixed", step_size=0.0), "^the fixed rule needs a positive step_size$"),
        (dict(rule="fixed", step_size=-1.0), "^the fixed rule needs a positive step_size$"),
    ],
)
def test_settings_refuse_an_unknown_rule_and_a_fixed_rule_without_a_step(options, message):
    with pytest.raises(ValueError, match=message):
        OptimizerSettings(**options)
