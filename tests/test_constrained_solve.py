"""PC-DiffCtrl's augmented-Lagrangian solve (``minimize_with_constraint``) on known-answer problems.

min ‖θ − a‖² s.t. ‖θ‖² ≤ 1 has the solution θ* = a/‖a‖ with λ* = ‖a‖ − 1 outside the ball and θ* = a,
λ* = 0 inside. Beyond the solution: an inactive constraint costs one round at λ = 0, the penalty grows in
exactly the rounds that do not cut the violation by 4, the rounds carry the deployment reference, and the
solve runs under the step rule that needs the random generator.
"""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, minimize_with_constraint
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
