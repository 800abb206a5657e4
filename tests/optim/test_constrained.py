"""PC-DiffCtrl's augmented-Lagrangian solve (spc_cli/optim/constrained.py, ``minimize_with_constraint``) on
known-answer problems: the Lagrangian's value, the constraint and multiplier at the solution, the penalty's
growth, the rounds it reports and its outer stopping rule."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, augmented_lagrangian, minimize_with_constraint
from spc_cli.surrogates import SurrogateEvaluation

ARMIJO = OptimizerSettings(rule="armijo", scaling="box", max_iterations=500, tol=1e-10)


def ball_problem(target):
    def objective(theta):
        d = theta - target
        return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=float(d @ d))

    def constraint(theta):
        return float(theta @ theta) - 1.0, 2 * theta

    return objective, constraint


def solve(target, settings=ARMIJO, **options):
    objective, constraint = ball_problem(target)
    box = Box.around(np.zeros(target.size), 5.0)
    return minimize_with_constraint(objective, constraint, np.zeros(target.size), box, settings,
                                    np.random.default_rng(0), **options)  # fmt: skip


def test_an_inactive_constraint_costs_one_round_at_zero_multiplier():
    target = np.array([0.8, 0.5, -0.2])  # ‖a‖² = 0.93: inside, 0.07 from the boundary
    run = solve(target)
    assert len(run.rounds) == 1 and run.kkt and run.met
    assert run.multiplier == 0.0 and run.penalty == 10.0
    np.testing.assert_allclose(run.rounds[0].theta, target, atol=1e-6)  # the unconstrained minimizer
    assert run.constraint_value == pytest.approx(target @ target - 1.0, abs=1e-6)


def test_the_penalty_grows_in_exactly_the_rounds_that_do_not_cut_the_violation_by_four():
    target = np.array([2.4, -1.0])
    for penalty in (0.05, 0.3, 1.0, 30.0):
        run = solve(target, penalty=penalty, max_rounds=8)
        _, constraint = ball_problem(target)
        violations = [max(constraint(r.theta)[0], 0.0) for r in run.rounds]
        # μ is updated after every round but one that stopped on the KKT test; the first has no earlier violation
        updated = range(1, len(violations) - (1 if run.kkt else 0))
        grown = sum(1 for k in updated if violations[k] > 0.25 * violations[k - 1])
        assert run.penalty == pytest.approx(penalty * 10.0**grown, rel=1e-12), (penalty, violations)
        if penalty < 0.1:  # too small to reach the tolerance in 8 rounds: stopped at the round limit
            assert len(run.rounds) == 8 and not run.kkt and not run.met
            continue
        assert run.kkt and run.met
        np.testing.assert_allclose(run.rounds[-1].theta, target / np.linalg.norm(target), atol=1e-4)
        assert run.multiplier == pytest.approx(np.linalg.norm(target) - 1.0, abs=1e-3)


def test_every_round_carries_the_deployment_reference_at_its_iterates():
    target = np.array([1.5, 0.5])

    def reference(theta):
        return float(np.sum(theta**3))

    run = solve(target, deployment_cost=reference)
    assert len(run.rounds) >= 2
    for r in run.rounds:
        np.testing.assert_allclose(r.trace["deployment_cost"], [reference(th) for th in r.thetas], rtol=1e-12)


def test_the_solve_runs_under_the_lipschitz_rule_which_samples_with_the_generator():
    settings = OptimizerSettings(rule="lipschitz", scaling="box", max_iterations=3000, tol=1e-8,
                                 lipschitz_samples=4)  # fmt: skip
    target = np.array([1.2, -0.9])
    run = solve(target, settings=settings, max_rounds=10)
    assert run.met
    assert all(np.isfinite(r.lipschitz_estimate) for r in run.rounds)
    np.testing.assert_allclose(run.rounds[-1].theta, target / np.linalg.norm(target), atol=1e-3)


def test_no_rounds_is_refused():
    with pytest.raises(ValueError, match="max_rounds must be at least 1, not 0"):
        solve(np.array([2.0, 0.0]), max_rounds=0)


def test_the_kkt_test_asks_stationarity_of_the_lagrangian():
    target = np.array([2.4, -1.0])
    # at the solution θ* = a/‖a‖ the Lagrangian's gradient 2(θ − a) + 2λθ vanishes: stationary, to the inner tol
    run = solve(target)
    assert run.kkt and run.complementary and run.stationarity <= ARMIJO.stationary_factor
    # the measure is the unit-step projected gradient in z = θ/5 (the box's half-widths): of f + λg at the solution,
    # far inside Θ, over f's at the start θ = 0, where the step −5·∇f = 10a is cut at z's bounds ±1 (norm √2)
    theta, lam = run.rounds[-1].theta, run.multiplier
    by_hand = np.linalg.norm(5 * (2 * (theta - target) + 2 * lam * theta)) / np.sqrt(2)
    assert run.stationarity == pytest.approx(by_hand, rel=1e-9, abs=1e-15)
    # an inner solve cut off after 2 iterations, inside the ball: feasible and complementary (λ = 0), but the
    # Lagrangian's gradient is still far from 0: the KKT test fails on stationarity alone
    inside = np.array([0.5, -0.3])
    cut = solve(inside, settings=OptimizerSettings(rule="fixed", scaling="box", step_size=1e-3, max_iterations=2))
    assert cut.complementary and cut.met and cut.multiplier == 0.0
    assert cut.stationarity > ARMIJO.stationary_factor and not cut.kkt


def test_pc_diffctrl_constraint_is_the_prediction_loss_ratio_minus_one_plus_epsilon():
    from spc_cli.sysid import PredictionLoss, least_squares, prediction_constraint
    from spc_cli.systems import full_linear_model

    rng = np.random.default_rng(5)
    model = full_linear_model(2, 1)
    X, U = rng.normal(size=(5, 11, 2)), rng.normal(size=(5, 10, 1))
    loss = PredictionLoss.from_data(model, X, U)
    tpc = least_squares(model, X, U).theta
    epsilon = 0.05
    g = prediction_constraint(loss, tpc, epsilon)
    log_weights = np.array([0.3, -0.2, 0.1])  # DiffCtrl's extra parameters: g does not depend on them
    value, gradient = g(np.concatenate([tpc, log_weights]))
    assert value == pytest.approx(-epsilon, abs=1e-12)  # at θ_TPC the ratio is 1
    assert np.all(gradient[tpc.size :] == 0.0) and np.linalg.norm(gradient[: tpc.size]) < 1e-10
    # along d from the minimizer θ_TPC the loss grows by t² dᵀGd / M: at t² = ε L(θ_TPC) M / dᵀGd it is (1 + ε) ×
    d = rng.normal(size=tpc.size)
    t = np.sqrt(epsilon * loss.value(tpc) * loss.n_samples / (d @ loss.gram @ d))
    assert g(np.concatenate([tpc + t * d, log_weights]))[0] == pytest.approx(0.0, abs=1e-12)
    # twice as far: 4ε above θ_TPC's loss, 3ε beyond the tolerance
    assert g(np.concatenate([tpc + 2 * t * d, log_weights]))[0] == pytest.approx(3 * epsilon, rel=1e-9)


# ---- The constraint at the solution, the Lagrangian's known value, and the rounds reported.


@pytest.mark.parametrize("target", [np.array([1.6, -1.2, 0.0]), np.array([0.3, 0.2, -0.1])])
def test_the_constraint_holds_at_the_solution_with_the_kkt_multiplier(target):
    """min ‖θ − a‖² s.t. ‖θ‖² ≤ 1: θ* = a/‖a‖ with λ* = ‖a‖ − 1 when ‖a‖ > 1 (KKT), θ* = a with λ* = 0 inside."""

    def objective(theta):
        d = theta - target
        return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=float(d @ d))

    def constraint(theta):
        return float(theta @ theta) - 1.0, 2 * theta

    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=500, tol=1e-10)
    run = minimize_with_constraint(
        objective, constraint, np.zeros(3), Box.around(np.zeros(3), 5.0), settings, np.random.default_rng(0)
    )
    norm = np.linalg.norm(target)
    expected, multiplier = (target / norm, norm - 1.0) if norm > 1 else (target, 0.0)
    assert run.met and run.constraint_value <= 1e-4
    np.testing.assert_allclose(run.rounds[-1].theta, expected, atol=1e-4)
    assert abs(run.multiplier - multiplier) < 1e-3


def test_the_augmented_lagrangian_has_its_known_value_on_both_sides_of_the_kink():
    f = SurrogateEvaluation(value=1.0, gradient=np.array([1.0, 0.0]), self_cost=3.0, emp_cost=4.0)
    dg = np.array([0.0, 2.0])
    active = augmented_lagrangian(f, 0.2, dg, 0.5, 10.0)  # λ + μg = 2.5 > 0
    assert active.value == pytest.approx(1.0 + (2.5**2 - 0.5**2) / 20.0)
    np.testing.assert_allclose(active.gradient, [1.0, 5.0])
    inactive = augmented_lagrangian(f, -1.0, dg, 0.5, 10.0)  # λ + μg < 0: the constraint term is −λ²/(2μ)
    assert inactive.value == pytest.approx(1.0 - 0.25 / 20.0)
    np.testing.assert_allclose(inactive.gradient, [1.0, 0.0])
    assert (active.self_cost, active.emp_cost) == (3.0, 4.0)  # what the trace records passes through


def test_the_constrained_solve_reports_its_rounds_its_penalty_and_when_it_gave_up():
    target = np.array([3.0, 0.0])

    def objective(theta):
        d = theta - target
        return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=0.0)

    def constraint(theta):
        return float(theta @ theta) - 1.0, 2 * theta

    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=500, tol=1e-10)
    seen = []

    def solve(**options):
        box = Box.around(np.zeros(2), 5.0)
        return minimize_with_constraint(
            objective, constraint, np.zeros(2), box, settings, np.random.default_rng(0), **options
        )

    run = solve(progress=lambda k, total: seen.append((k, total)))
    assert run.kkt and run.met and seen == [(k, 6) for k in range(1, len(run.rounds) + 1)]
    assert run.penalty >= 10.0 and run.multiplier == pytest.approx(2.0, abs=1e-3)  # λ* = ‖a‖ − 1
    cut = solve(penalty=0.01, max_rounds=2)
    # two rounds at a tiny penalty stay far outside the constraint: not met, not stopped by the KKT test, and
    # the second round, which did not cut the first one's violation by 4, grew μ tenfold
    assert not cut.met and not cut.kkt and cut.constraint_value > 0.5 and len(cut.rounds) == 2
    assert cut.penalty == pytest.approx(0.1)


# ---- The augmented-Lagrangian solve's outer stopping rule (``minimize_with_constraint``): it stops on the KKT
# test only where complementary slackness holds (λ = 0 or g ≈ 0), even when a multiplier overshoots λ* and a
# round ends strictly inside the constraint; and one round is a valid budget.


TARGET = np.array([2.4, -1.0])


def objective(theta):
    d = theta - TARGET
    return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=0.0)


def constraint(theta):
    return float(theta @ theta) - 1.0, 2 * theta


def solve_from_outside(max_iterations, penalty, max_rounds=30):
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=max_iterations, tol=1e-10)
    # from far outside with short inner solves: the first multiplier estimate overshoots λ* = ‖a‖ − 1
    return minimize_with_constraint(objective, constraint, 3 * TARGET, Box.around(np.zeros(2), 10.0), settings,
                                    np.random.default_rng(0), penalty=penalty, max_rounds=max_rounds)  # fmt: skip


@pytest.mark.parametrize(("max_iterations", "penalty"), [(3, 10.0), (5, 10.0)])
def test_the_kkt_stop_needs_complementary_slackness(max_iterations, penalty):
    run = solve_from_outside(max_iterations, penalty)
    inside_with_multiplier = [
        k for k, r in enumerate(run.rounds[:-1]) if constraint(r.theta)[0] < -1e-4
    ]  # rounds that ended strictly inside: the loop went on after them (their multiplier was still positive)
    assert inside_with_multiplier, "the problem must make a round end strictly inside"
    assert run.kkt and run.met
    assert run.multiplier == 0.0 or abs(run.constraint_value) <= 1e-4
    assert run.multiplier == pytest.approx(np.linalg.norm(TARGET) - 1.0, abs=1e-2)


def test_one_round_is_a_budget():
    run = solve_from_outside(500, 10.0, max_rounds=1)
    assert len(run.rounds) == 1 and not run.kkt


def test_the_projected_gradient_norm_has_its_known_value_on_both_sides_of_the_box():
    from spc_cli.optim import projected_gradient_norm

    # z = D⁻¹θ with D = 2: the unit step −D∇f = ∓2 is cut to the box's reach (lower − θ)/D = −0.75, (upper − θ)/D = 0.25
    box, theta, scale = Box(-np.ones(2), np.ones(2)), np.full(2, 0.5), np.full(2, 2.0)
    assert projected_gradient_norm(np.ones(2), theta, box, scale) == pytest.approx(0.75 * np.sqrt(2), rel=1e-15)
    assert projected_gradient_norm(-np.ones(2), theta, box, scale) == pytest.approx(0.25 * np.sqrt(2), rel=1e-15)
    # inside the reach the step is the whole unit step: ‖D∇f‖
    assert projected_gradient_norm(np.array([0.1, 0.0]), theta, box, scale) == pytest.approx(0.2, rel=1e-15)


def test_the_kkt_stationarity_is_the_lagrangians_projected_gradient_in_the_optimizers_coordinates_over_the_starts():
    """``stationarity`` = ‖P(∇f + λ∇g)‖ / ‖P∇f(θ⁰)‖ with P the unit-step projected gradient in z = D⁻¹θ, D the
    optimizer's scaling (half-widths for ``box``, ones for ``none``), on a box that is not a cube (the two differ);
    and a start gradient below 1 is divided by, not floored at 1."""
    from spc_cli.optim.constrained import projected_gradient_norm

    target = np.array([0.15, -0.1])  # outside the ball of radius 0.05: the constraint binds; ∇f(0) is below 1
    objective, _ = ball_problem(target)

    def constraint(theta):
        return float(theta @ theta) - 0.0025, 2 * theta

    box = Box(lower=np.array([-1.0, -0.5]), upper=np.array([1.0, 0.5]))
    for scaling, scale in (("none", np.ones(2)), ("box", np.array([1.0, 0.5]))):
        settings = OptimizerSettings(rule="armijo", scaling=scaling, max_iterations=500, tol=1e-10)
        run = minimize_with_constraint(objective, constraint, np.zeros(2), box, settings, np.random.default_rng(0))
        theta = run.rounds[-1].theta
        lagrangian = objective(theta).gradient + run.multiplier * constraint(theta)[1]
        start = projected_gradient_norm(objective(np.zeros(2)).gradient, np.zeros(2), box, scale)
        assert start < 1.0
        expected = projected_gradient_norm(lagrangian, theta, box, scale) / start
        assert expected > 0 and run.stationarity == pytest.approx(expected, rel=1e-12, abs=0), scaling


def test_feasible_means_g_at_most_the_tolerance_so_a_tolerance_equal_to_g_is_met():
    target = np.array([2.4, -1.0])
    first = solve(target)
    assert first.met and first.constraint_value > 0  # approached from outside, within the tolerance
    again = solve(target, feasibility_tol=first.constraint_value)  # the same rounds (g ≤ tol at the same last one)
    assert again.constraint_value == first.constraint_value
    assert again.met
