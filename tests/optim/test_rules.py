"""The step rules (spc_cli/optim/rules.py) and how a run ends (spc_cli/optim/results.py): the default rule,
L-BFGS-B, run through the projected-gradient loop, and the one vocabulary of stop reasons; the lipschitz rule's
estimate L̂_∇ (``estimate_gradient_lipschitz``) on quadratics with a known constant, the points it samples and its
refusals, and the step η = 1/L̂ it takes."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import NumericalError
from spc_cli.optim import (
    STOP_REASONS,
    Box,
    OptimizerSettings,
    RefineResult,
    estimate_gradient_lipschitz,
    optimize,
    stop_counts,
)
from spc_cli.surrogates import SurrogateEvaluation
from spc_cli.theory import path_diagnostics
from tests.support.quadratics import quadratic, run

# ---- L-BFGS-B, the default rule, and the one vocabulary of how a run ended


def ill_conditioned_box_qp(p=6, condition=1e6, seed=0):
    """½(θ − c)ᵀH(θ − c) with cond(H) = ``condition`` on a box; its projected minimizer θ* known by its KKT conditions."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(p, p)))
    H = Q @ np.diag(np.logspace(0, np.log10(condition), p)) @ Q.T
    lower, upper = -np.ones(p), 2.0 * np.ones(p)
    theta_star = np.array([-1.0, 2.0, 0.3, -0.2, 1.1, 0.7])[:p]  # coordinate 0 at its lower bound, 1 at its upper
    g_star = np.zeros(p)
    g_star[0], g_star[1] = 3.0, -2.0  # ∇f ≥ 0 at an active lower bound, ≤ 0 at an active upper bound, 0 elsewhere
    c = theta_star - np.linalg.solve(H, g_star)
    return quadratic(H, c), Box(lower, upper), theta_star


def test_lbfgs_reaches_the_projected_minimizer_of_an_ill_conditioned_box_qp():
    objective, box, theta_star = ill_conditioned_box_qp()
    res = run(objective, np.array([1.5, -0.5, 1.0, 1.0, -1.0, 0.0]), box, max_iterations=5000, tol=1e-14, window=0)
    np.testing.assert_allclose(res.theta, theta_star, atol=1e-8)
    assert res.stop_reason in ("converged", "stationary") and res.counts
    # and far fewer evaluations than the projected gradient needs for the same point
    armijo = run(
        objective, np.array([1.5, -0.5, 1.0, 1.0, -1.0, 0.0]), box, rule="armijo", max_iterations=5000, window=0
    )
    assert res.evaluations < armijo.evaluations


def test_every_evaluation_is_counted_and_every_iteration_is_a_trace_row():
    objective, box, _ = ill_conditioned_box_qp(condition=1e2)
    calls = []

    def counted(theta, emp):
        calls.append(theta.copy())
        return objective(theta, emp)

    res = run(counted, np.zeros(6), box, max_iterations=500, tol=1e-10, window=0)
    assert res.evaluations == len(calls)
    assert res.trace["loss"].size == res.steps + 1 == res.thetas.shape[0]
    assert res.trace["evaluations"][-1] <= res.evaluations and np.all(np.diff(res.trace["evaluations"]) >= 1)
    # each row is the objective at its own iterate
    for k in (0, res.steps // 2, res.steps):
        assert res.trace["loss"][k] == objective(res.thetas[k], None).value
    assert np.all(np.diff(res.trace["loss"]) <= 1e-12 * abs(res.trace["loss"][0]))  # a descent method


def test_an_objective_without_a_minimum_in_the_box_is_unbounded():
    # f(θ) = −1/(2 − θ₀)² + θ₁²: it falls without bound towards θ₀ = 2, inside the box (as F-SPC's surrogate does
    # where the model's closed loop turns unstable), so there is no minimum in Θ
    def singular(theta, _emp):
        d = 2.0 - theta[0]
        value = float(-1.0 / d**2 + theta[1] ** 2)
        return SurrogateEvaluation(value=value, gradient=np.array([-2.0 / d**3, 2 * theta[1]]), self_cost=value)

    box = Box(np.array([-1.0, -1.0]), np.array([3.0, 1.0]))
    res = run(singular, np.array([0.0, 1.0]), box, max_iterations=1000, unbounded_factor=1e3)
    assert res.stop_reason == "unbounded" and res.counts
    assert res.trace["loss"][-1] < -1e3 * abs(res.trace["loss"][0])
    assert np.all(res.theta > box.lower) and np.all(res.theta[:1] < box.upper[:1])  # inside Θ, not at a bound
    # with a larger M the same run goes on further down before it says so
    deeper = run(singular, np.array([0.0, 1.0]), box, max_iterations=1000, unbounded_factor=1e6)
    assert deeper.stop_reason == "unbounded" and deeper.trace["loss"][-1] < -1e6 * abs(deeper.trace["loss"][0])
    # a bounded objective on the same box is not unbounded: the same fall, cut off before the singularity
    bounded = run(singular, np.array([0.0, 1.0]), Box(np.array([-1.0, -1.0]), np.array([1.9, 1.0])), max_iterations=500)
    assert bounded.stop_reason in ("converged", "stationary") and bounded.theta[0] == 1.9


def test_an_objective_at_its_known_floor_is_converged_whatever_its_gradient_s_rounding():
    # the regret at θ_emp: value 0 (its lower bound) but a gradient of rounding noise that no step can follow
    noise = np.random.default_rng(3)

    def at_floor(theta, _emp, floor=0.0):
        value = 1e-22 + 1e-30 * float(theta @ theta)
        return SurrogateEvaluation(value, 1e-9 * noise.normal(size=2), self_cost=1e3, floor=floor)

    res = run(at_floor, np.zeros(2), Box(-np.ones(2), np.ones(2)), max_iterations=50)
    assert res.stop_reason == "converged" and res.steps == 0 and "lower bound" in res.stop_detail
    # without the floor the same start is not called converged by the gradient test
    blind = run(lambda th, e: at_floor(th, e, None), np.zeros(2), Box(-np.ones(2), np.ones(2)), max_iterations=50)
    assert "lower bound" not in blind.stop_detail
    # nor while θ_emp updates are to come (the paper's on-policy reading): the next update changes the objective
    updates = []
    scheduled = optimize(
        at_floor,
        np.zeros(2),
        np.zeros(2),
        Box(-np.ones(2), np.ones(2)),
        OptimizerSettings(rule="fixed", scaling="none", step_size=0.1, max_iterations=6, window=0, tau=3),
        np.random.default_rng(0),
        update_theta_emp=lambda th: updates.append(th) or (th, 0.0),
    )
    assert len(updates) == 2 and "lower bound" not in scheduled.stop_detail


def test_a_kink_at_the_minimum_is_stationary_not_converged():
    # f = |θ₀ − 0.3| + θ₁²: the gradient does not vanish at the minimizer, so the tolerance test cannot hold
    def kinked(theta, _emp):
        d = theta[0] - 0.3
        value = float(abs(d) + theta[1] ** 2)
        return SurrogateEvaluation(value=value, gradient=np.array([np.sign(d), 2 * theta[1]]), self_cost=value)

    res = run(kinked, np.array([0.9, 0.5]), Box(-np.ones(2), np.ones(2)), max_iterations=2000, tol=1e-12)
    assert res.stop_reason in ("stationary", "no-decrease")
    assert abs(res.theta[0] - 0.3) < 1e-6 and abs(res.theta[1]) < 1e-6
    assert res.stop_detail  # which test fired, in words


def test_a_failed_line_search_restarts_the_solver_until_a_restart_makes_no_progress():
    # Σ |θ_i − c_i| over six coordinates: L-BFGS-B's curvature pairs are wrong at every kink, so its line search
    # fails long before the minimizer; restarted from the iterate (empty memory) it goes on to c
    c = np.array([0.3, -0.2, 0.5, 0.1, -0.4, 0.25])

    def l1(theta, _emp):
        d = theta - c
        value = float(np.sum(np.abs(d)) + 1e-3 * d @ d)
        return SurrogateEvaluation(value=value, gradient=np.sign(d) + 2e-3 * d, self_cost=value)

    import re

    import scipy.optimize

    calls = []
    original = scipy.optimize.minimize

    def counted(*args, **kwargs):  # each L-BFGS-B run: the first, and one per restart
        calls.append(1)
        return original(*args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(scipy.optimize, "minimize", counted)
        res = run(l1, np.full(6, 0.9), Box(-np.ones(6), np.ones(6)), max_iterations=5000, tol=1e-12)
    restarts = re.search(r"\(after (\d+) restarts? of L-BFGS-B\)", res.stop_detail)
    assert restarts is not None, res.stop_detail
    assert int(restarts.group(1)) == len(calls) - 1 >= 1  # the detail counts the restarts the solver made
    assert np.abs(res.theta - c).max() < 1e-6
    assert res.trace["loss"][-1] < 1e-5


def test_every_restart_starts_from_the_last_iterate_and_the_detail_counts_them_all():
    """scipy's L-BFGS-B stubbed: each call takes one step of 0.1 down a linear objective and then reports a failed
    line search (status 2); the third call takes none. Two restarts made progress, the third did not: the run ends
    ``no-decrease`` after 2 restarts, each call starting from the iterate the previous one reached."""
    import scipy.optimize

    starts = []

    def stub(fun, x0, jac, method, bounds, callback, options):
        starts.append(np.array(x0, dtype=float))
        x = np.array(x0, dtype=float)
        if len(starts) < 3:
            x = x - 0.1
            fun(x)
            callback(scipy.optimize.OptimizeResult(x=x))
        return scipy.optimize.OptimizeResult(x=x, status=2, message="ABNORMAL: stub")

    def linear(theta, _emp):
        return SurrogateEvaluation(value=10.0 + theta.sum(), gradient=np.ones_like(theta), self_cost=10.0)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(scipy.optimize, "minimize", stub)
        res = run(linear, np.zeros(2), Box(-np.ones(2), np.ones(2)), scaling="none", max_iterations=50)
    assert res.stop_reason == "no-decrease" and res.steps == 2
    assert res.stop_detail.endswith("(after 2 restarts of L-BFGS-B)"), res.stop_detail
    np.testing.assert_allclose(np.array(starts), [[0.0, 0.0], [-0.1, -0.1], [-0.2, -0.2]], atol=1e-15)


def test_stationary_or_names_the_fall_of_the_projected_gradient_against_its_factor():
    from spc_cli.optim.projected_gradient import _Optimization

    opt = object.__new__(_Optimization)  # only its settings: the rule is a function of the two gradient norms
    opt.s = OptimizerSettings(stationary_factor=0.1)
    assert opt.stationary_or("no-decrease", 0.01, 1.0, "w") == (
        "stationary",
        "w; projected gradient 1.0e-02 × its start (≤ 0.1)",
    )
    assert opt.stationary_or("no-decrease", 0.1, 1.0, "w")[0] == "stationary"  # the factor itself counts
    assert opt.stationary_or("no-decrease", 0.5, 1.0, "w") == (
        "no-decrease",
        "w; projected gradient 5.0e-01 × its start (> 0.1)",
    )
    assert opt.stationary_or("no-decrease", 0.0, 0.0, "w")[0] == "stationary"  # a start with no gradient at all
    assert opt.stationary_or("no-decrease", 0.5, 1.0, "w", at_start=True) == (
        "stationary",
        "w, from the start: the start is stationary to rounding",
    )


@pytest.mark.parametrize(
    ("budget", "reason"), [({"max_iterations": 3}, "iteration-limit"), ({"max_evaluations": 5}, "evaluation-limit")]
)
def test_a_budget_ends_the_run_as_not_converged(budget, reason):
    objective, box, _ = ill_conditioned_box_qp(condition=1e4)
    res = run(objective, np.zeros(6), box, **{"max_iterations": 5000, "tol": 1e-12, **budget})
    assert res.stop_reason == reason and not res.counts
    if reason == "evaluation-limit":
        assert res.evaluations <= 5 + 1  # scipy's last call may finish the line search it started


def test_theta_emp_is_updated_every_tau_iterations_and_the_solver_restarts():
    objective, box, _ = ill_conditioned_box_qp(condition=1e2)
    calls = []

    def update(theta):
        calls.append(theta.copy())
        return theta.copy(), 0.0

    res = optimize(
        objective,
        np.zeros(6),
        np.zeros(6),
        box,
        OptimizerSettings(max_iterations=25, tol=1e-300, window=0, tau=5),
        np.random.default_rng(0),
        update_theta_emp=update,
    )
    updated = list(np.flatnonzero(res.trace["theta_emp_updated"]))
    assert updated == [5 * (j + 1) for j in range(len(calls))] and len(calls) >= 1
    for k, theta in zip(updated, calls, strict=True):
        np.testing.assert_array_equal(res.thetas[k], theta)


def test_the_vocabulary_says_which_results_count():
    assert {reason for reason, counts in STOP_REASONS.items() if counts} == {
        "converged",
        "stationary",
        "unbounded",
        "diverged",
    }
    assert not stop_counts("iteration-limit") and stop_counts("diverged")
    with pytest.raises(ValueError, match="unknown stop reason 'tired'"):
        stop_counts("tired")
    rounds = RefineResult(np.zeros(1), 0.0, 0.0, "2 rounds", 1, inner_reasons=("converged", "iteration-limit"))
    assert not rounds.counts
    rounds.inner_reasons = ("converged", "stationary", "diverged")
    assert rounds.counts


def test_a_start_no_step_lowers_is_stationary_from_the_start_and_the_detail_gives_scipys_message():
    """f constant with a gradient that says otherwise: L-BFGS-B's line search finds no lower point from the very
    start, whatever the gradient's size, so the start is stationary to rounding (not ``no-decrease``), in words
    naming L-BFGS-B's own message."""

    def flat(theta, _emp):
        return SurrogateEvaluation(value=1.0, gradient=np.ones_like(theta), self_cost=1.0)

    res = run(flat, np.zeros(3), Box(-np.ones(3), np.ones(3)), max_iterations=50)
    assert res.stop_reason == "stationary" and res.counts and res.steps == 0
    assert res.stop_detail.startswith("L-BFGS-B: ") and "from the start" in res.stop_detail, res.stop_detail
    np.testing.assert_array_equal(res.theta, np.zeros(3))


# ---- The lipschitz rule: the estimate L̂_∇ and the step η = 1/L̂ it takes

CURVATURE = np.array([1.0, 100.0, 4.0])
ESTIMATE_BOX = Box(np.array([-1.0, 0.5, -0.02]), np.array([1.0, 0.7, 0.02]))  # widths 2, 0.2, 0.04


def known_curvature(points=None):
    def objective(theta, _emp):
        if points is not None:
            points.append(theta.copy())
        return SurrogateEvaluation(value=0.5 * float(CURVATURE @ theta**2), gradient=CURVATURE * theta, self_cost=0.0)

    return objective


def estimate(objective, mode="per-coordinate", scale=None, samples=40, probe=0.1):
    return estimate_gradient_lipschitz(
        objective, None, ESTIMATE_BOX, np.random.default_rng(0), samples, probe, mode, scale
    )


def test_the_estimate_is_a_secant_of_the_quadratic():
    value = estimate(known_curvature())
    assert CURVATURE.min() <= value <= CURVATURE.max() * (1 + 1e-12)
    assert value > 10.0  # random directions meet the stiff coordinate
    # in the coordinates that make the quadratic round the constant is 1 exactly
    assert estimate(known_curvature(), scale=CURVATURE**-0.5) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("mode", ["per-coordinate", "isotropic"])
def test_the_estimate_samples_pairs_in_the_box_at_the_probe_distance(mode):
    points = []
    estimate(known_curvature(points), mode=mode, samples=30, probe=0.1)
    a, b = np.array(points[0::2]), np.array(points[1::2])
    assert (
        np.all(a >= ESTIMATE_BOX.lower)
        and np.all(a <= ESTIMATE_BOX.upper)
        and np.all(b >= ESTIMATE_BOX.lower)
        and np.all(b <= ESTIMATE_BOX.upper)
    )
    relative = (a - ESTIMATE_BOX.lower) / ESTIMATE_BOX.width
    assert np.ptp(relative, axis=1).min() > 0.0  # each coordinate drawn on its own, not one draw for all
    h = 0.1 * (ESTIMATE_BOX.width if mode == "per-coordinate" else np.full(3, ESTIMATE_BOX.width.mean()))
    step = b - a
    assert np.all(np.abs(step) <= h * (1 + 1e-12))  # at most h·|d_i|/‖d‖ ≤ h per coordinate
    inside = np.all((a + step > ESTIMATE_BOX.lower) & (a + step < ESTIMATE_BOX.upper), axis=1)
    # where the projection did not cut it, the step is h ⊙ a unit direction
    unprojected = inside & np.all(np.abs(step) < h, axis=1)
    assert unprojected.sum() >= 5
    np.testing.assert_allclose(np.linalg.norm(step[unprojected] / h, axis=1), 1.0, rtol=1e-12)


def test_a_flat_or_non_finite_objective_is_refused_naming_the_estimate():
    def flat(theta, _emp):
        return SurrogateEvaluation(value=1.0, gradient=np.zeros(3), self_cost=0.0)

    with pytest.raises(NumericalError, match=r"^refine: could not estimate the gradient Lipschitz constant"):
        estimate(flat)

    def broken(theta, _emp):
        return SurrogateEvaluation(value=1.0, gradient=np.full(3, np.nan), self_cost=0.0)

    with pytest.raises(NumericalError, match="non-finite loss or gradient while estimating the gradient Lipschitz"):
        estimate(broken)


# ---- Which point of the estimate failed.


def test_a_non_finite_gradient_at_the_second_point_of_a_pair_is_named_too():
    calls = [0]

    def second_point_broken(theta, _emp):
        calls[0] += 1
        gradient = np.full(2, np.nan) if calls[0] % 2 == 0 else theta.copy()
        return SurrogateEvaluation(value=0.0, gradient=gradient, self_cost=0.0)

    box = Box(np.zeros(2), np.ones(2))
    with pytest.raises(NumericalError, match="non-finite loss or gradient while estimating the gradient Lipschitz"):
        estimate_gradient_lipschitz(second_point_broken, None, box, np.random.default_rng(0), 4, 0.1)
    assert calls[0] == 2


# ---- The estimate of a quadratic, and the rule's step in the coordinates it measured, with Theorem 1's bound.


def test_lipschitz_estimate_of_a_quadratic_approaches_its_largest_eigenvalue_from_below():
    # every gradient secant of ½θᵀHθ is ‖H d‖/‖d‖ ∈ [λ_min, λ_max]; 200 random directions in 3-D find most of λ_max
    H = np.diag([5.0, 1.0, 0.1])
    box = Box.around(np.zeros(3), 1.0)
    for mode in ("per-coordinate", "isotropic"):
        L = estimate_gradient_lipschitz(
            quadratic(H, np.ones(3)), np.zeros(3), box, np.random.default_rng(1), 200, 1e-2, mode
        )
        assert 4.5 <= L <= 5.0 * (1 + 1e-9), mode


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
