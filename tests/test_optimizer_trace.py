"""The optimizer's path and trace on a known quadratic, against the rules written out: Adam's textbook
recursion, each rule's recorded step, step length, gradient-mapping norm and gradient secant, U-SPC's θ_emp
updates every τ iterations, the convergence test, and a non-finite start named as iteration 0."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, RefineDiverged, optimize
from spc_cli.surrogates import SurrogateEvaluation

H = np.diag([1.0, 30.0, 4.0])
TARGET = np.array([0.3, -0.2, 0.1])
BOX = Box(np.array([-1.0, -1.0, -0.5]), np.array([1.0, 1.0, 0.5]))
D = BOX.half_widths


def quadratic(theta, _emp):
    d = theta - TARGET
    return SurrogateEvaluation(value=0.5 * float(d @ H @ d), gradient=H @ d, self_cost=0.0)


def run(rule, start=np.array([0.9, 0.6, -0.4]), objective=quadratic, **options):
    settings = OptimizerSettings(rule=rule, scaling="box", **{"tol": 0.0, "window": 0, **options})
    return optimize(objective, start, None, BOX, settings, np.random.default_rng(0))


def test_adam_is_the_textbook_recursion_in_box_coordinates():
    res = run("adam", max_iterations=12, learning_rate=0.05, betas=(0.8, 0.95))
    start = np.array([0.9, 0.6, -0.4])
    z, m1, m2 = np.zeros(3), np.zeros(3), np.zeros(3)
    lo, hi = (BOX.lower - start) / D, (BOX.upper - start) / D
    expected = [start.copy()]
    for t in range(1, 13):
        g = D * quadratic(start + D * z, None).gradient
        m1 = 0.8 * m1 + 0.2 * g
        m2 = 0.95 * m2 + 0.05 * g * g
        step = (m1 / (1 - 0.8**t)) / (np.sqrt(m2 / (1 - 0.95**t)) + 1e-12)
        z_next = np.clip(z - 0.05 * step, lo, hi)
        z = z_next
        expected.append(start + D * z)
    np.testing.assert_allclose(res.thetas, np.array(expected), rtol=0, atol=1e-13)
    np.testing.assert_allclose(res.trace["accepted_step"][:-1], 0.05, rtol=0)
    dz = np.linalg.norm(np.diff(res.thetas, axis=0) / D, axis=1)
    np.testing.assert_allclose(res.trace["gradient_mapping_norm"][:-1], dz / 0.05, rtol=1e-12)


@pytest.mark.parametrize("rule", ["armijo", "adam", "lipschitz"])
def test_each_rows_step_and_secant_are_those_of_the_path(rule):
    res = run(rule, max_iterations=8, lipschitz_samples=4)
    steps = np.linalg.norm(np.diff(res.thetas, axis=0), axis=1)
    np.testing.assert_allclose(res.trace["step"][:-1], steps, rtol=1e-12)
    # the secant of the z-gradient between consecutive iterates: ‖D H Δθ‖ / ‖Δθ / D‖
    delta = np.diff(res.thetas, axis=0)
    secant = np.linalg.norm(D * (delta @ H), axis=1) / np.linalg.norm(delta / D, axis=1)
    np.testing.assert_allclose(res.trace["local_lipschitz"][1:], secant, rtol=1e-10)
    assert np.isnan(res.trace["local_lipschitz"][0])
    if rule == "armijo":
        dz = np.linalg.norm(delta / D, axis=1)
        np.testing.assert_allclose(res.trace["gradient_mapping_norm"][:-1], dz / res.trace["accepted_step"][:-1])
    if rule == "lipschitz":
        eta = 1.0 / res.lipschitz_estimate
        np.testing.assert_allclose(res.trace["accepted_step"][:-1], eta, rtol=0)
        np.testing.assert_allclose(res.trace["gradient_mapping_norm"][:-1], np.linalg.norm(delta / D, axis=1) / eta)


def test_armijo_spends_one_evaluation_per_step_when_its_first_trial_is_accepted():
    res = run("armijo", max_iterations=6, initial_step=1e-3)  # steps so short that Armijo accepts the first trial
    np.testing.assert_array_equal(np.diff(res.trace["evaluations"]), 1.0)
    # each search starts from the last step / β (β = ½), so the accepted steps double
    np.testing.assert_allclose(res.trace["accepted_step"][:-1], 1e-3 * 2.0 ** np.arange(6), rtol=0)


@pytest.mark.parametrize("tau", [1, 3])
def test_theta_emp_is_updated_every_tau_iterations_with_its_distance(tau):
    updates = []

    def update(theta):
        updates.append(theta.copy())
        return theta.copy(), 0.125 * len(updates)

    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=7, tol=0.0, window=0, tau=tau)
    res = optimize(
        quadratic, np.zeros(3), np.zeros(3), BOX, settings, np.random.default_rng(0), update_theta_emp=update
    )
    flagged = np.flatnonzero(res.trace["theta_emp_updated"])
    np.testing.assert_array_equal(flagged, np.arange(tau, 8, tau))
    np.testing.assert_allclose(res.trace["theta_emp_distance"][flagged], 0.125 * np.arange(1, flagged.size + 1))
    assert np.all(np.isnan(np.delete(res.trace["theta_emp_distance"], flagged)))


def test_it_converges_exactly_when_the_gradient_mapping_falls_below_tol_of_its_start():
    res = run("armijo", max_iterations=500, tol=1e-4)
    gm = res.trace["gradient_mapping_z"]
    assert res.stop_reason == "converged"
    assert gm[-1] <= 1e-4 * gm[0] and np.all(gm[:-1] > 1e-4 * gm[0])


def test_a_non_finite_start_is_named_as_iteration_0():
    def broken(theta, _emp):
        return SurrogateEvaluation(value=np.nan, gradient=np.zeros(3), self_cost=0.0)

    with pytest.raises(RefineDiverged, match="non-finite loss or gradient at iteration 0$") as error:
        run("armijo", objective=broken, max_iterations=3)
    assert error.value.iteration == 0
