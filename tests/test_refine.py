"""Projected gradient, the box, L̂_∇ and Theorem 5's bound on problems with known answers."""

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, estimate_gradient_lipschitz, optimize
from spc_cli.surrogates import SurrogateEvaluation
from spc_cli.theory import gradient_mapping_bound, path_diagnostics


def quadratic(H, c):
    def objective(theta, _emp):
        d = theta - c
        return SurrogateEvaluation(value=0.5 * d @ H @ d, gradient=H @ d, self_cost=0.5 * d @ H @ d)

    return objective


def test_projection_keeps_theta_in_box():
    box = Box(np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0]))
    rng = np.random.default_rng(0)
    for _ in range(100):
        p = box.project(rng.normal(scale=5, size=3))
        assert np.all(p >= box.lower) and np.all(p <= box.upper)
    inside = np.array([0.2, 0.1, 2.5])
    np.testing.assert_array_equal(box.project(inside), inside)


def run(objective, start, box, rng_seed=0, update=None, **settings):
    return optimize(
        objective,
        start,
        start,
        box,
        OptimizerSettings(**settings),
        np.random.default_rng(rng_seed),
        update_theta_emp=update,
    )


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


def test_lipschitz_estimate_of_a_quadratic_approaches_its_largest_eigenvalue_from_below():
    # every gradient secant of ½θᵀHθ is ‖H d‖/‖d‖ ∈ [λ_min, λ_max]; 200 random directions in 3-D find most of λ_max
    H = np.diag([5.0, 1.0, 0.1])
    box = Box.around(np.zeros(3), 1.0)
    for mode in ("per-coordinate", "isotropic"):
        L = estimate_gradient_lipschitz(
            quadratic(H, np.ones(3)), np.zeros(3), box, np.random.default_rng(1), 200, 1e-2, mode
        )
        assert 4.5 <= L <= 5.0 * (1 + 1e-9), mode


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


def test_lipschitz_rule_takes_eta_one_over_the_estimate_and_theorem1_holds():
    H = np.diag([4.0, 1.0])
    box = Box.around(np.zeros(2), 10.0)
    res = run(
        quadratic(H, np.array([1.0, 2.0])),
        np.zeros(2),
        box,
        rng_seed=2,
        rule="lipschitz",
        scaling="none",
        max_iterations=30,
        window=0,
    )
    np.testing.assert_allclose(res.step_size, 1.0 / res.lipschitz_estimate)
    assert res.stop_reason == "iteration-limit" and len(res.trace["loss"]) == 31
    diag = path_diagnostics(res.trace, res.thetas, res.step_size, res.lipschitz_estimate, True, "lipschitz")
    assert diag["theorem1_bound_holds"]
    assert diag["surrogate_decrease"] > 0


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


def test_report_states_whether_a_probed_method_is_reproducible():
    import pandas as pd

    from spc_cli.report.sections import rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [4, 5, 4],
            "method": ["r-spc", "r-spc", "f-spc"],
            "eta_times_path_lipschitz": [1e9, 50.0, 0.1],
            "rounding_probe_parameter_change": [2e-2, 1e-11, np.nan],
            "rounding_probe_deployment_change": [5e-2, 1e-10, np.nan],
        }
    )
    (line,) = rounding_probe_lines(diag)  # f-spc stayed below the limit: no probe, no line
    assert "on 2/2 seeds" in line and "On 1 of them (seed 4) a result moved by more than 0.1%" in line
    diag.loc[0, ["rounding_probe_parameter_change", "rounding_probe_deployment_change"]] = [1e-8, 1e-8]
    (line,) = rounding_probe_lines(diag)
    assert "No result moved by more than 0.1%" in line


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


@pytest.mark.parametrize("half_width", [10.0, 0.1])
def test_the_lipschitz_rule_steps_in_the_coordinates_it_measured(half_width):
    # f = ½ L ‖θ‖²: with box scaling L̂ is the z-gradient's constant (L·D²), so η = 1/L̂ is the exact step in z
    L = 2.0

    def bowl(theta, _emp):
        return SurrogateEvaluation(value=0.5 * L * theta @ theta, gradient=L * theta, self_cost=0.0)

    box = Box.around(np.zeros(3), half_width)
    for scaling in ("box", "none"):
        res = run(
            bowl,
            np.full(3, 0.5 * half_width),
            box,
            rule="lipschitz",
            scaling=scaling,
            max_iterations=5,
            window=0,
            lipschitz_samples=20,
        )
        assert res.trace["loss"][-1] < 1e-6 * res.trace["loss"][0], scaling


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


def test_the_report_tells_a_flat_valley_from_two_minima_and_from_a_reproduced_finding_of_no_minimum():
    import pandas as pd

    from spc_cli.report.sections import rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [0, 1, 2, 3],
            "method": ["diffctrl"] * 4,
            "eta_times_path_lipschitz": [np.nan] * 4,
            "rounding_probe_parameter_change": [5e-2, 1e-1, 2e-3, 1e-12],
            "rounding_probe_deployment_change": [4e-4, 3e-3, 2e-2, 1e-12],
            "rounding_probe_objective_change": [1e-11, 2e-9, 3e-4, 0.0],
            "rounding_chaotic": [True, True, True, False],
            "no_minimum_reproduced": [False, False, True, False],
        }
    )
    (line,) = rounding_probe_lines(diag)
    assert "On seeds 0, 1, 2 the result moved by more than 1e-06" in line
    # seeds 0 and 1 moved at an equal objective (≤ 1e-6): a flat valley, with the largest of their changes
    assert (
        "On seeds 0, 1 the objective at the two results agrees to 2.0e-09 (relative) while θ moved by up to 1.0e-01"
        in line
    )
    assert "On seed 2 the rerun found no minimum in Θ either" in line and "differ by up to" not in line
    diag.loc[2, "no_minimum_reproduced"] = False
    (line,) = rounding_probe_lines(diag)
    assert "On seed 2 the two results' objectives differ by up to 3.0e-04" in line and "no minimum" not in line
