"""The projected-gradient loop (spc_cli/optim/projected_gradient.py) with the box it projects on (box.py), its
first-order step rules (rules.py: armijo, adam, fixed), the results it returns (results.py) and the rounds
of a continued run (rounds.py), on problems with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import ShapeError
from spc_cli.optim import (
    Box,
    OptimizerSettings,
    RefineDiverged,
    RefineResult,
    estimate_gradient_lipschitz,
    optimize,
    paired_improvement_p_value,
    trust_region,
    warm_start,
)
from spc_cli.surrogates import SurrogateEvaluation
from spc_cli.theory import gradient_mapping_bound
from tests.support.quadratics import quadratic, run

# ---- Θ's box: a coordinate is at a bound within 1e-9 of its width (of 1 for narrower boxes), and bounds of
# different shapes are refused by name.


def test_at_a_bound_means_within_1e_9_of_the_width():
    box = Box(np.array([-3.0, 0.2]), np.array([-1.0, 0.3]))  # widths 2 (tolerance 2e-9) and 0.1 (1e-9)
    np.testing.assert_array_equal(box.at_bound(np.array([-3.0 + 1.5e-9, 0.3 - 0.8e-9])), [True, True])
    np.testing.assert_array_equal(box.at_bound(np.array([-1.0 - 2.5e-9, 0.2 + 1.5e-9])), [False, False])


def test_bounds_of_different_shapes_are_refused():
    with pytest.raises(ShapeError, match=r"^box bounds differ in shape: \(2,\) vs \(3,\)$"):
        Box(np.zeros(2), np.ones(3))


# ---- The trust region: the box-scaled neighbourhood clipped to Θ.


def test_the_trust_region_is_the_box_scaled_neighbourhood_clipped_to_theta():
    box = Box(np.array([0.0, 0.0]), np.array([4.0, 1.0]))  # half-widths (2, 0.5)
    region = trust_region(box, np.array([2.0, 0.5]), 0.5)
    np.testing.assert_allclose(region.lower, [1.0, 0.25])
    np.testing.assert_allclose(region.upper, [3.0, 0.75])
    edge = trust_region(box, np.array([3.8, 0.1]), 0.5)
    np.testing.assert_allclose(edge.lower, [2.8, 0.0])
    np.testing.assert_allclose(edge.upper, [4.0, 0.35])


# ---- Projected gradient, the box and Theorem 1's bound on problems with known answers.


def test_projection_keeps_theta_in_box():
    box = Box(np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0]))
    rng = np.random.default_rng(0)
    for _ in range(100):
        p = box.project(rng.normal(scale=5, size=3))
        assert np.all(p >= box.lower) and np.all(p <= box.upper)
    inside = np.array([0.2, 0.1, 2.5])
    np.testing.assert_array_equal(box.project(inside), inside)


def known_box_qp(rng, p=5):
    """A convex quadratic ½(θ − c)ᵀH(θ − c) on a box whose minimizer θ* is known by construction (KKT)."""
    M = rng.normal(size=(p, p))
    H = M @ M.T + 0.5 * np.eye(p)  # SPD, ill-conditioned enough to need many steps
    H[0] *= 30.0
    H[:, 0] *= 30.0
    lower, upper = -np.ones(p), np.ones(p) * 2.0
    theta_star = np.array([-1.0, 2.0, 0.3, -0.2, 1.1])[:p]  # coordinate 0 at its lower bound, 1 at its upper
    g_star = np.zeros(p)
    g_star[0], g_star[1] = 2.5, -1.5  # ∇f ≥ 0 at an active lower bound, ≤ 0 at an active upper bound, 0 elsewhere
    c = theta_star - np.linalg.solve(H, g_star)
    return quadratic(H, c), Box(lower, upper), theta_star


def test_armijo_reaches_the_known_projected_minimizer_and_never_increases_the_objective():
    objective, box, theta_star = known_box_qp(np.random.default_rng(0))
    res = run(
        objective, np.array([1.5, -0.5, 1.0, 1.0, -1.0]), box, rule="armijo", max_iterations=5000, tol=1e-12, window=0
    )
    np.testing.assert_allclose(res.theta, theta_star, atol=1e-8)
    assert res.stop_reason in ("converged", "stationary")
    assert np.all(np.diff(res.trace["loss"]) <= 0.0)
    assert np.all(res.trace["accepted_step"][:-1] > 0)


@pytest.mark.parametrize("rule", ["armijo", "lbfgs"])
def test_box_scaling_makes_the_iterates_invariant_to_a_parameter_s_units(rule):
    objective, box, _ = known_box_qp(np.random.default_rng(1))
    start = np.array([1.5, -0.5, 1.0, 1.0, -1.0])
    unit = np.array([1.0, 1.0, 1e4, 1.0, 1.0])  # parameter 2 measured in units 1e4 smaller

    def rescaled(theta, emp):
        ev = objective(theta / unit, emp)
        return SurrogateEvaluation(value=ev.value, gradient=ev.gradient / unit, self_cost=ev.value)

    scaled_box = Box(box.lower * unit, box.upper * unit)
    a = run(objective, start, box, rule=rule, max_iterations=40, window=0)
    b = run(rescaled, start * unit, scaled_box, rule=rule, max_iterations=40, window=0)
    za = (a.thetas - start) / a.scale
    zb = (b.thetas - start * unit) / b.scale
    np.testing.assert_allclose(za, zb, atol=1e-10)
    np.testing.assert_allclose(a.trace["loss"], b.trace["loss"], rtol=1e-10)
    # without the scaling the same change of units changes the path
    c = run(objective, start, box, rule=rule, max_iterations=8, window=0, scaling="none")
    d = run(rescaled, start * unit, scaled_box, rule=rule, max_iterations=8, window=0, scaling="none")
    assert np.abs(c.thetas[-1] - d.thetas[-1] / unit).max() > 1e-3


def test_armijo_and_adam_stay_in_the_box():
    rng = np.random.default_rng(3)
    box = Box(np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0]))

    def bumpy(theta, _emp):  # non-convex, with its minimum outside the box
        value = float(np.sum(np.sin(3 * theta)) - 2.0 * theta @ np.array([1.0, -1.0, 1.0]))
        gradient = 3 * np.cos(3 * theta) - 2.0 * np.array([1.0, -1.0, 1.0])
        return SurrogateEvaluation(value=value, gradient=gradient, self_cost=value)

    for rule, extra in (("armijo", {}), ("adam", {"learning_rate": 0.3})):
        for _ in range(5):
            start = box.lower + rng.random(3) * box.width
            res = run(bumpy, start, box, rule=rule, max_iterations=60, **extra)
            assert np.all(res.thetas >= box.lower - 1e-15) and np.all(res.thetas <= box.upper + 1e-15), rule


def test_the_gradient_mapping_equals_the_gradient_at_an_interior_point():
    # G_η(θ) = (θ − Π(θ − η∇L)) / η is ∇L wherever the step stays inside Θ, for any η (here η = 0.3)
    H = np.diag([2.0, 0.5, 1.0])
    box = Box.around(np.zeros(3), 100.0)
    res = run(
        quadratic(H, np.ones(3)),
        np.array([0.2, -0.3, 0.1]),
        box,
        rule="fixed",
        step_size=0.3,
        max_iterations=3,
        scaling="none",
    )
    np.testing.assert_allclose(res.trace["gradient_mapping_norm"], res.trace["grad_norm"], rtol=1e-12)


def test_theorem1_bound_in_its_armijo_form_holds_and_catches_a_wrong_step():
    objective, box, _ = known_box_qp(np.random.default_rng(4))
    res = run(
        objective, np.array([1.5, -0.5, 1.0, 1.0, -1.0]), box, rule="armijo", max_iterations=50, window=0, sigma=1e-4
    )
    bound, min_gm_sq = gradient_mapping_bound(
        res.trace["loss"], res.trace["gradient_mapping_norm"], res.step_size, "armijo", 1e-4
    )
    assert np.all(min_gm_sq[1:] <= bound[1:] * (1 + 1e-9))
    # the lipschitz form with a step 10x the accepted ones does not hold on the same path
    wrong, _ = gradient_mapping_bound(res.trace["loss"], res.trace["gradient_mapping_norm"], 1e6, "lipschitz")
    assert np.any(min_gm_sq[1:] > wrong[1:])


def test_the_stopping_rules_say_why_they_stopped():
    H = np.diag([1.0, 2.0])
    box = Box.around(np.zeros(2), 5.0)
    converged = run(quadratic(H, np.ones(2)), np.zeros(2), box, tol=1e-8, max_iterations=500, window=0)
    assert converged.stop_reason in ("converged", "no-decrease")
    assert converged.trace["gradient_mapping_z"][-1] <= 1e-8 * converged.trace["gradient_mapping_z"][0] or (
        converged.stop_reason == "no-decrease"
    )
    limited = run(quadratic(H, np.ones(2)), np.zeros(2), box, rule="fixed", step_size=1e-4, max_iterations=7, window=0)
    assert limited.stop_reason == "iteration-limit" and len(limited.trace["loss"]) == 8
    stalled = run(
        quadratic(H, np.ones(2)),
        np.zeros(2),
        box,
        rule="fixed",
        step_size=1e-12,
        max_iterations=50,
        window=5,
        min_relative_decrease=1e-9,
    )
    assert stalled.stop_reason == "stalled" and len(stalled.trace["loss"]) == 6


def plateau(theta, _emp):
    """1 − min(θ₀, ½): falls along θ₀ up to ½ and is flat beyond, while its gradient keeps saying −1 in θ₁."""
    value = 1.0 - min(float(theta[0]), 0.5)
    gradient = np.array([-1.0 if theta[0] < 0.5 else 0.0, -1.0])
    return SurrogateEvaluation(value=value, gradient=gradient, self_cost=value)


def test_a_trial_that_lowers_nothing_after_accepted_steps_is_no_decrease_with_its_gradient_mapping():
    """Armijo's steps reach the flat part; from there no trial lowers f while the projected gradient is 1/√2 of its
    start (far above stationary_factor), so the run ends ``no-decrease``, in words naming the failed trials."""
    box = Box.around(np.zeros(2), 10.0)
    res = run(plateau, np.zeros(2), box, rule="armijo", scaling="none", initial_step=0.3, max_iterations=100, window=0)
    assert res.steps >= 1 and res.theta[0] >= 0.5 and res.stop_reason == "no-decrease", (res.steps, res.stop_reason)
    assert res.stop_detail.startswith("no trial step lowered the objective; projected gradient "), res.stop_detail
    assert "from the start" not in res.stop_detail


def test_a_start_no_trial_lowers_is_stationary_from_the_start_under_a_projected_gradient_rule():
    """f constant with a gradient that says otherwise: no Armijo trial lowers it from the very start, whatever the
    gradient's size, so the start is stationary to rounding (not ``no-decrease``), and θ does not move."""

    def flat(theta, _emp):
        return SurrogateEvaluation(value=1.0, gradient=np.ones_like(theta), self_cost=1.0)

    res = run(flat, np.zeros(3), Box(-np.ones(3), np.ones(3)), rule="armijo", max_iterations=50, window=0)
    assert res.stop_reason == "stationary" and res.steps == 0
    assert res.stop_detail == (
        "no trial step lowered the objective, from the start: the start is stationary to rounding"
    ), res.stop_detail
    np.testing.assert_array_equal(res.theta, np.zeros(3))


def test_theta_emp_update_schedule_counts_accepted_iterations():
    calls = []

    def update(theta):
        calls.append(theta.copy())
        return theta.copy(), 0.0

    box = Box.around(np.zeros(2), 1.0)
    res = run(
        quadratic(np.eye(2), np.ones(2)),
        np.zeros(2),
        box,
        update=update,
        rule="fixed",
        step_size=0.1,
        max_iterations=25,
        tau=10,
        window=0,
    )
    assert list(np.flatnonzero(res.trace["theta_emp_updated"])) == [10, 20]
    assert len(calls) == 2


def test_a_theta_emp_update_does_not_end_the_run_as_stalled():
    # the stall window must lie within one objective: an update that raises the objective is not a stall
    state = {"shift": 0.0}

    def shifted(theta, _emp):
        d = theta - 1.0
        value = float(d @ d) + state["shift"]
        return SurrogateEvaluation(value=value, gradient=2 * d, self_cost=value)

    def update(theta):
        state["shift"] += 100.0
        return theta.copy(), 0.0

    box = Box.around(np.zeros(2), 10.0)
    res = run(
        shifted,
        np.zeros(2) - 5.0,
        box,
        update=update,
        rule="fixed",
        step_size=1e-3,
        scaling="none",
        max_iterations=40,
        tau=10,
        window=10,
        min_relative_decrease=1e-9,
    )
    assert res.stop_reason == "iteration-limit" and res.steps == 40


def test_a_result_is_no_minimum_only_when_every_round_ended_unbounded():
    from spc_cli.optim import RefineResult

    def result(stop, inner=()):
        return RefineResult(np.zeros(1), 1.0, np.nan, stop, 1, inner_reasons=inner)

    assert result("unbounded").no_minimum and not result("converged").no_minimum
    # an on-policy method whose unbounded θ then flew flights that diverged: still the finding of no minimum
    assert result("2 rounds", ("unbounded", "unbounded", "diverged")).no_minimum
    # a round that found a minimum: the method as a whole did
    assert not result("2 rounds", ("unbounded", "converged")).no_minimum
    assert not result("1 rounds", ("diverged",)).no_minimum


# ---- The optimizer's bookkeeping on a known quadratic: every objective evaluation counted, Armijo's sufficient
# decrease at every accepted step, its last step handed on, the progress callback, the bias column, the box's
# at-bound test, the probe mode reaching the Lipschitz estimate, a trial with a non-finite gradient rejected,
# and the settings' refusals.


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


@pytest.mark.parametrize("rule", ["armijo", "lbfgs"])
def test_v_traced_every_kth_iterate_is_flown_there_and_at_the_last_only_and_changes_nothing_else(rule):
    flown = []

    def V(theta):
        flown.append(theta.copy())
        return float(np.sum(theta**2)) + 1.0

    def solve(every):
        flown.clear()
        settings = OptimizerSettings(rule=rule, scaling="box", max_iterations=11, tol=0.0, deployment_trace_every=every)
        return optimize(Counted(), np.zeros(3), None, BOX, settings, np.random.default_rng(0), deployment_cost=V)

    every = solve(1)
    assert len(flown) == every.thetas.shape[0]
    third = solve(3)
    K = third.thetas.shape[0] - 1
    rows = sorted({*range(0, K + 1, 3), K})
    assert K >= 4 and len(flown) == len(rows)  # V flown at rows 0, 3, 6, ... and the last: no more
    np.testing.assert_array_equal(third.thetas, every.thetas)  # the path never reads V
    np.testing.assert_array_equal(third.trace["deployment_cost"][rows], every.trace["deployment_cost"][rows])
    off = np.setdiff1d(np.arange(K + 1), rows)
    assert np.isnan(third.trace["deployment_cost"][off]).all() and np.isnan(third.trace["bias"][off]).all()
    for name in set(every.trace) - {"deployment_cost", "bias"}:
        np.testing.assert_array_equal(third.trace[name], every.trace[name])


def test_a_trace_cadence_below_one_is_refused():
    with pytest.raises(ValueError, match="deployment_trace_every must be at least 1, not 0"):
        OptimizerSettings(deployment_trace_every=0)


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


# ---- The optimizer's stopping rule for a stalled objective, θ_emp without updates (τ = 0), and the trace
# columns read off each iterate (box displacement, share of coordinates at a bound, the evaluation's costs).


def offset_quadratic(scale, offset):
    def objective(theta, _emp):
        d = theta - TARGET
        value = offset + scale * float(d @ d)
        return SurrogateEvaluation(value=value, gradient=2 * scale * d, self_cost=value / 2, emp_cost=value / 3)

    return objective


@pytest.mark.parametrize(
    ("scale", "offset", "window", "share"),
    [(1.0, 1e3, 3, 1e-6), (1e-2, 1e-3, 1, 0.1), (1e-2, 1e-3, 4, 0.05)],
    ids=["large-loss", "small-loss-window-1", "small-loss-window-4"],
)
def test_it_stalls_at_the_first_window_that_falls_by_at_most_its_share(scale, offset, window, share):
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=400, tol=0.0, window=window,
                                 min_relative_decrease=share)  # fmt: skip
    res = optimize(offset_quadratic(scale, offset), np.array([0.9, 0.9, -0.4]), None, BOX, settings,
                   np.random.default_rng(0))  # fmt: skip
    loss = res.trace["loss"]
    # the window fired: stationary when the projected gradient has also fallen by stationary_factor, else stalled
    gm = res.trace["gradient_mapping_z"]
    assert res.stop_reason == ("stationary" if gm[-1] <= settings.stationary_factor * gm[0] else "stalled")
    fell = [(loss[k - window] - loss[k]) <= share * abs(loss[k - window]) for k in range(window, loss.size)]
    assert fell[-1] and not any(fell[:-1])  # the first window that qualifies, and only there


def test_without_an_update_period_theta_emp_never_moves():
    calls = []
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=5, tol=0.0, window=0, tau=0)
    res = optimize(offset_quadratic(1.0, 0.0), np.zeros(3), np.zeros(3), BOX, settings, np.random.default_rng(0),
                   update_theta_emp=lambda th: calls.append(th) or (th, 0.0))  # fmt: skip
    assert calls == [] and not res.trace["theta_emp_updated"].any()


def test_the_trace_columns_are_read_off_each_iterate():
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=6, tol=0.0, window=0)
    start = np.array([0.9, 0.9, -0.5])  # on the lower bound of the third coordinate
    res = optimize(offset_quadratic(1.0, 2.0), start, None, BOX, settings, np.random.default_rng(0))
    for k, theta in enumerate(res.thetas):
        assert res.trace["displacement_box"][k] == pytest.approx(np.max(np.abs((theta - start) / BOX.half_widths)))
        assert res.trace["on_boundary_fraction"][k] == BOX.on_boundary_fraction(theta)
        value = res.trace["loss"][k]
        assert res.trace["self_cost"][k] == value / 2 and res.trace["emp_cost"][k] == value / 3
    assert res.trace["on_boundary_fraction"][0] == pytest.approx(1 / 3) and res.trace["displacement_box"][0] == 0.0
    assert res.trace["displacement_box"][-1] > 0.1


# ---- The optimizer's path and trace on a known quadratic, against the rules written out: Adam's textbook
# recursion, each rule's recorded step, step length, gradient-mapping norm and gradient secant, U-SPC's θ_emp
# updates every τ iterations, the convergence test, and a non-finite start named as iteration 0.


D = BOX.half_widths


def quadratic_at_target(theta, _emp):
    d = theta - TARGET
    return SurrogateEvaluation(value=0.5 * float(d @ H @ d), gradient=H @ d, self_cost=0.0)


def run_rule(rule, start=np.array([0.9, 0.6, -0.4]), objective=quadratic_at_target, **options):
    settings = OptimizerSettings(rule=rule, scaling="box", **{"tol": 0.0, "window": 0, **options})
    return optimize(objective, start, None, BOX, settings, np.random.default_rng(0))


def test_adam_is_the_textbook_recursion_in_box_coordinates():
    res = run_rule("adam", max_iterations=12, learning_rate=0.05, betas=(0.8, 0.95))
    start = np.array([0.9, 0.6, -0.4])
    z, m1, m2 = np.zeros(3), np.zeros(3), np.zeros(3)
    lo, hi = (BOX.lower - start) / D, (BOX.upper - start) / D
    expected = [start.copy()]
    for t in range(1, 13):
        g = D * quadratic_at_target(start + D * z, None).gradient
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
    res = run_rule(rule, max_iterations=8, lipschitz_samples=4)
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
    res = run_rule("armijo", max_iterations=6, initial_step=1e-3)  # steps so short that Armijo accepts the first trial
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
        quadratic_at_target, np.zeros(3), np.zeros(3), BOX, settings, np.random.default_rng(0), update_theta_emp=update
    )
    flagged = np.flatnonzero(res.trace["theta_emp_updated"])
    np.testing.assert_array_equal(flagged, np.arange(tau, 8, tau))
    np.testing.assert_allclose(res.trace["theta_emp_distance"][flagged], 0.125 * np.arange(1, flagged.size + 1))
    assert np.all(np.isnan(np.delete(res.trace["theta_emp_distance"], flagged)))


def test_it_converges_exactly_when_the_gradient_mapping_falls_below_tol_of_its_start():
    res = run_rule("armijo", max_iterations=500, tol=1e-4)
    gm = res.trace["gradient_mapping_z"]
    assert res.stop_reason == "converged"
    assert gm[-1] <= 1e-4 * gm[0] and np.all(gm[:-1] > 1e-4 * gm[0])


def test_a_non_finite_start_is_named_as_iteration_0():
    def broken(theta, _emp):
        return SurrogateEvaluation(value=np.nan, gradient=np.zeros(3), self_cost=0.0)

    with pytest.raises(RefineDiverged, match="non-finite loss or gradient at iteration 0$") as error:
        run_rule("armijo", objective=broken, max_iterations=3)
    assert error.value.iteration == 0


# ---- A diverging objective stops with the path up to the failure.


def test_a_diverging_objective_stops_with_the_path_up_to_the_failure():
    """The refine stage keeps trace.failed.parquet for diagnosis: the error carries the iteration and every θ."""
    from spc_cli.optim import RefineDiverged, optimize

    calls = {"n": 0}

    def objective(theta, _emp):
        calls["n"] += 1
        value = float(theta @ theta) if calls["n"] < 4 else float("nan")
        return SurrogateEvaluation(value=value, gradient=2 * theta, self_cost=value)

    settings = OptimizerSettings(rule="fixed", scaling="none", step_size=0.1, max_iterations=20)
    start = np.array([1.0, -2.0])
    with pytest.raises(RefineDiverged, match="non-finite|NaN") as info:
        optimize(objective, start, start, Box.around(np.zeros(2), 5.0), settings, np.random.default_rng(0))
    error = info.value
    assert error.iteration >= 1 and len(error.trace["loss"]) == error.iteration
    np.testing.assert_allclose(error.trace["theta0"][0], 1.0)
    np.testing.assert_allclose(error.trace["theta1"][:2], [-2.0, -2.0 * 0.8])  # θ ← θ − 0.1·2θ


# ---- A run that continues earlier rounds starts Armijo's search at the step the last round accepted last, and
# keeps its settings when there is no such step (no rounds yet, or a rule without Armijo steps).


def result(last_step):
    return RefineResult(theta=np.zeros(2), step_size=0.1, lipschitz_estimate=np.nan, stop_reason="converged",
                        evaluations=3, last_step=last_step)  # fmt: skip


def test_a_continued_run_starts_from_the_last_accepted_step():
    settings = OptimizerSettings(rule="armijo", initial_step=1.0, sigma=0.3)
    continued = warm_start(settings, [result(0.5), result(0.25), result(0.125)])  # the last round's, not another's
    assert continued.initial_step == 0.125 and continued.sigma == 0.3 and continued.rule == "armijo"
    assert warm_start(settings, []) is settings
    assert warm_start(settings, [result(0.5), result(0.25), result(np.nan)]) is settings


# ---- The rounds' paired test on common flights.


def test_the_paired_test_on_common_flights():
    rng = np.random.default_rng(0)
    incumbent = 100.0 + 30.0 * rng.standard_normal(8)  # the flights differ much more than the controllers
    better = incumbent - 1.0 + 0.1 * rng.standard_normal(8)  # 1 lower on every flight: clear, though 1 ≪ 30
    assert paired_improvement_p_value(better, incumbent) < 1e-6
    # the same comparison unpaired (another draw of flights for the candidate) could not tell
    other = 100.0 + 30.0 * rng.standard_normal(8) - 1.0
    import scipy.stats

    assert scipy.stats.ttest_ind(other, incumbent, alternative="less").pvalue > 0.05
    # against scipy's paired test, and one-sided: a worse candidate has p near 1
    worse = incumbent + 1.0 + 0.1 * rng.standard_normal(8)
    assert paired_improvement_p_value(worse, incumbent) > 0.99
    expected = scipy.stats.ttest_rel(better, incumbent, alternative="less").pvalue
    assert paired_improvement_p_value(better, incumbent) == pytest.approx(expected, rel=1e-12)
    # the edge cases: identical costs, a constant shift, a diverged flight on either side
    assert paired_improvement_p_value(incumbent, incumbent) == 1.0
    assert paired_improvement_p_value(incumbent - 2.0, incumbent) == 0.0
    assert paired_improvement_p_value(np.where(np.arange(8) == 3, np.inf, better), incumbent) == 1.0
    assert paired_improvement_p_value(better, np.where(np.arange(8) == 3, np.inf, incumbent)) == 0.0
    with pytest.raises(ValueError, match="K ≥ 2"):
        paired_improvement_p_value(np.ones(1), np.ones(1))


def test_each_rule_records_its_step_size_and_armijo_none_without_an_accepted_step():
    from types import SimpleNamespace

    from spc_cli.optim import STEP_RULES

    run = SimpleNamespace(alphas=[], eta=0.3, s=SimpleNamespace(learning_rate=0.05))
    assert np.isnan(STEP_RULES["armijo"].step_size(run)) and np.isnan(STEP_RULES["lbfgs"].step_size(run))
    run.alphas = [0.5, 0.125, 0.25]
    assert STEP_RULES["armijo"].step_size(run) == 0.125  # α_min, the form of Theorem 5's bound
    assert STEP_RULES["lipschitz"].step_size(run) == STEP_RULES["fixed"].step_size(run) == 0.3
    assert STEP_RULES["adam"].step_size(run) == 0.05


# ---- Rounds as one result.


def _round(loss, evaluations, thetas, step_size, reason, detail="", steps=1, scale=None):
    from spc_cli.optim import RefineResult

    thetas = np.asarray(thetas, dtype=float)
    trace = {"loss": np.asarray(loss, dtype=float), "evaluations": np.asarray(evaluations)}
    return RefineResult(thetas[-1], step_size, 7.0, reason, int(evaluations[-1]), trace, thetas, scale, steps=steps,
                        stop_detail=detail)  # fmt: skip


def test_rounds_concatenate_end_to_end_with_their_evaluations_summed_and_their_reasons_counted():
    from spc_cli.optim import Box, concatenate_rounds

    first = _round([3.0, 2.0], [1, 4], [[0.0, 0.0], [1.0, 0.0]], 0.5, "converged", "a", steps=1, scale=np.ones(2))
    second = _round([2.0, 1.0, 0.5], [1, 2, 5], [[1.0, 0.0], [1.0, 1.0], [2.0, 1.0]], 0.25, "stationary", steps=2)
    box = Box(np.array([-2.0, -4.0]), np.array([2.0, 4.0]))  # half-widths 2 and 4
    res = concatenate_rounds([first, second], np.array([0.5, 0.0]), box)
    np.testing.assert_array_equal(res.trace["evaluations"], [1, 4, 5, 6, 9])
    np.testing.assert_array_equal(res.trace["iter"], np.arange(5))
    np.testing.assert_array_equal(res.trace["round"], [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(res.trace["loss"], [3.0, 2.0, 2.0, 1.0, 0.5])
    np.testing.assert_allclose(res.trace["displacement_box"], [0.25, 0.25, 0.25, 0.25, 0.75], rtol=0, atol=0)
    assert (res.evaluations, res.steps, res.step_size) == (9, 3, 0.25)
    assert np.isnan(res.lipschitz_estimate) and res.scale is first.scale
    assert res.stop_reason == "2 rounds: converged ×1, stationary ×1" and res.stop_detail == "round 1: a"
    assert res.inner_reasons == ("converged", "stationary")
    np.testing.assert_array_equal(res.theta, [2.0, 1.0])
    np.testing.assert_array_equal(res.thetas[[0, 4]], [[0.0, 0.0], [2.0, 1.0]])
    # the same reason twice is counted; a round without a finite step leaves the others' smallest
    again = concatenate_rounds(
        [
            _round([1.0], [2], [[0.0, 0.0]], np.nan, "converged"),
            _round([1.0], [3], [[0.0, 0.0]], 0.5, "converged", "b"),
        ],
        np.zeros(2),
        box,
    )
    assert (
        again.stop_reason == "2 rounds: converged ×2" and again.stop_detail == "round 2: b" and again.step_size == 0.5
    )
    assert np.isnan(
        concatenate_rounds([_round([1.0], [2], [[0.0, 0.0]], np.nan, "converged")], np.zeros(2), box).step_size
    )


def test_the_paired_test_refuses_costs_that_are_not_two_flights_each():
    for candidate, incumbent in (
        (np.ones(3), np.ones(4)),
        (np.ones((2, 2)), np.ones((2, 2))),
        (np.ones(1), np.ones(1)),
    ):
        with pytest.raises(ValueError, match="two \\(K,\\) cost arrays with K ≥ 2"):
            paired_improvement_p_value(candidate, incumbent)


# ---- L-BFGS-B's edges: an objective not finite at the start is a RefineDiverged at iteration 0 with no trace row; a
# budget of one iteration takes exactly one step; an accepted iterate is not evaluated again

BOX_1D = Box(-10.0 * np.ones(1), 10.0 * np.ones(1))


LBFGS_1D = {"rule": "lbfgs", "scaling": "none", "max_iterations": 200, "tol": 1e-9}


def _run_1d(objective, start: float, **settings):
    return run(objective, np.array([start]), BOX_1D, **{**LBFGS_1D, **settings})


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
        _run_1d(_bowl_defined_above(1.0), 0.5, rule=rule)
    assert error.value.iteration == 0 and all(len(column) == 0 for column in error.value.trace.values())


def test_a_budget_of_one_iteration_takes_one_step():
    bowl = _bowl_defined_above(-np.inf)
    res = _run_1d(bowl, 3.0, max_iterations=1)
    assert res.steps == 1 and res.stop_reason == "iteration-limit" and len(res.trace["loss"]) == 2
    assert res.trace["loss"][1] < res.trace["loss"][0]


def test_an_accepted_iterate_is_not_evaluated_again():
    # scipy's last trial of a line search is the iterate it accepts: the callback reuses that evaluation (each
    # objective evaluation is one whole surrogate solve), so the one point evaluated twice in a row is the start
    # (by the optimizer for its first trace row, then by scipy's first call)
    calls: list[np.ndarray] = []
    bowl = quadratic(2.0 * np.diag([30.0, 1.0, 4.0]), 0.3 * np.ones(3))

    def counted(theta, emp):
        calls.append(theta.copy())
        return bowl(theta, emp)

    res = run(counted, np.zeros(3), Box(-np.ones(3), np.ones(3)), **{**LBFGS_1D, "tol": 1e-10})
    assert res.stop_reason == "converged" and res.steps >= 3
    assert res.evaluations == len(calls)
    again = [k for k, (a, b) in enumerate(zip(calls, calls[1:], strict=False)) if np.array_equal(a, b)]
    assert again == [0] and "restart" not in res.stop_detail
