"""The objectives (spc_cli/surrogates.py) and the reference propagation term d_t(θ) they plan with on a tracking
model (spc_cli/reference_propagation.py): eq. (8)'s scenario decomposition, exact gradients against finite
differences, known values, the fields each objective reports besides its value, the term's algebra and chain
rule, and every objective's gradient and the prediction loss with the term."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given

from spc_cli.config import load_config
from spc_cli.diffctrl import DiffCtrlWindows, diffctrl_loss
from spc_cli.lq import QuadraticCost
from spc_cli.reference_propagation import ReferencePropagation, propagation_term
from spc_cli.surrogates import (
    ScenarioSet,
    cw_reg_objective,
    plan_only_objective,
    regret_objective,
    scenario_objective,
    scenario_objective_bruteforce,
    scenario_optimal_control,
    spc_surrogate,
    spread_share,
)
from spc_cli.sysid import PredictionLoss, residuals
from spc_cli.systems import build_task, full_linear_model
from tests.support.common import ROOT, SMOKE, central_difference
from tests.support.strategies import SETTINGS, lq_problems

# ---- The objectives: eq. (8)'s decomposition, gradients against finite differences, known values


def theta_of(A, B):
    return np.concatenate([A.ravel(), B.ravel()])


def test_wbar_decomposition_equals_bruteforce(small_problem):
    A, B, cost, sc = small_problem
    U = np.random.default_rng(3).normal(size=(sc.count, sc.horizon, B.shape[1]))
    np.testing.assert_allclose(
        scenario_objective(A, B, U, sc, cost), scenario_objective_bruteforce(A, B, U, sc, cost), rtol=1e-12
    )


def test_scenario_optimal_control_minimizes_bruteforce_objective(small_problem):
    A, B, cost, sc = small_problem
    U, _ = scenario_optimal_control(A, B, cost, sc.w_bar, sc.x0)
    base = scenario_objective_bruteforce(A, B, U, sc, cost)
    rng = np.random.default_rng(4)
    for _ in range(5):
        perturbed = U + 1e-3 * rng.normal(size=U.shape)
        assert np.all(scenario_objective_bruteforce(A, B, perturbed, sc, cost) > base)


@pytest.mark.parametrize("emp_offset", [0.0, 0.05], ids=["theta_emp=theta0", "theta_emp!=theta0"])
def test_spc_surrogate_gradient_matches_finite_differences(small_problem, emp_offset):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta0 = theta_of(A, B)
    theta_emp = theta0 + emp_offset * np.random.default_rng(5).normal(size=theta0.size)
    theta = theta0 + 0.01 * np.random.default_rng(6).normal(size=theta0.size)  # away from θ_emp
    for point in (theta0, theta):
        analytic = spc_surrogate(model, point, theta_emp, sc, cost).gradient
        numeric = central_difference(lambda th: spc_surrogate(model, th, theta_emp, sc, cost).value, point)
        assert np.linalg.norm(analytic - numeric) / np.linalg.norm(numeric) < 1e-6


def test_plan_only_gradient_matches_finite_differences(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta = theta_of(A, B)
    analytic = plan_only_objective(model, theta, sc, cost).gradient
    numeric = central_difference(lambda th: plan_only_objective(model, th, sc, cost).value, theta)
    assert np.linalg.norm(analytic - numeric) / np.linalg.norm(numeric) < 1e-6


def test_the_spread_share_is_the_brute_force_spread_over_the_brute_force_self_cost(small_problem):
    """docs/design.md §4.2: F̄(θ) = mean_i J(x0_i, U_i*; θ, W̄) + c(A), eq. (8) averaged over all (i, j) pairs at
    U*(θ); the share is c over F̄. Scenarios without spread (every W_j = W̄) have share 0."""
    from spc_cli.lq import lq_cost, rollout
    from spc_cli.surrogates import ScenarioSet

    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    U, _ = scenario_optimal_control(A, B, cost, sc.w_bar, sc.x0)
    F = scenario_objective_bruteforce(A, B, U, sc, cost).mean()
    at_mean = lq_cost(rollout(A, B, sc.x0, U, sc.w_bar), U, cost).mean()
    assert 0.0 < F - at_mean < F
    assert spread_share(model, theta_of(A, B), sc, cost) == pytest.approx((F - at_mean) / F, rel=1e-10)
    same = ScenarioSet(x0=sc.x0, W=np.broadcast_to(sc.w_bar, sc.W.shape).copy())
    assert spread_share(model, theta_of(A, B), same, cost) == 0.0


def test_surrogate_at_theta_emp_equals_self_cost(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta = theta_of(A, B)
    ev = spc_surrogate(model, theta, theta, sc, cost)
    np.testing.assert_allclose(ev.value, ev.self_cost)
    np.testing.assert_allclose(ev.value, plan_only_objective(model, theta, sc, cost).value)
    # at θ = θ_emp the evaluation term is stationary in U, so ∇L̃ = 2 ∇(plan-only)
    np.testing.assert_allclose(ev.gradient, 2 * plan_only_objective(model, theta, sc, cost).gradient, rtol=1e-9)


# ---- Property-based (hypothesis): the SPC surrogate's gradient equals finite differences on random problems.


@SETTINGS
@given(lq_problems())
def test_surrogate_gradient_equals_finite_differences_on_random_problems(problem):
    A, B, cost, sc, rng = problem
    model = full_linear_model(*B.shape)
    theta = np.concatenate([A.ravel(), B.ravel()])
    theta_emp = theta + 0.05 * rng.normal(size=theta.size)
    analytic = spc_surrogate(model, theta, theta_emp, sc, cost).gradient
    numeric = central_difference(lambda th: spc_surrogate(model, th, theta_emp, sc, cost).value, theta, h=1e-6)
    scale = max(np.linalg.norm(numeric), 1e-8)
    assert np.linalg.norm(analytic - numeric) / scale < 1e-5


# ---- The decomposition with a tracking model's reference term.


def test_the_scenario_objective_decomposition_holds_with_the_reference_term():
    """eq. (8) by W̄ plus the spread term equals the mean over scenarios, for a tracking model with d_t(θ)."""
    from spc_cli.surrogates import ScenarioSet, scenario_objective, scenario_objective_bruteforce
    from spc_cli.systems import build_task

    task = build_task(load_config(ROOT / "configs" / "smoke-quadrotor.yaml"))
    model, theta = task.model, task.theta_nominal
    A, B = model.matrices(theta)
    rng = np.random.default_rng(5)
    T = 12
    scenarios = ScenarioSet(x0=0.1 * rng.normal(size=(3, 8)), W=0.01 * rng.normal(size=(3, T, 8)))
    drift = model.drift(A, B, T)
    assert drift is not None and np.abs(drift).max() > 0
    U = 0.1 * rng.normal(size=(3, T, 3))
    cost = task.cost
    value = scenario_objective(A, B, U, scenarios, cost, drift=drift)
    assert value == pytest.approx(scenario_objective_bruteforce(A, B, U, scenarios, cost, drift=drift), rel=1e-12)
    assert value != pytest.approx(scenario_objective(A, B, U, scenarios, cost), rel=1e-6)  # the term matters


# ---- Every objective's known value (what a sign, index or factor mutant would change).


def test_every_objective_has_its_known_value(small_problem):
    # values a wrong formula would miss even where its gradient is right
    from spc_cli.surrogates import cw_reg_objective, plan_only_objective, regret_objective, spc_surrogate
    from spc_cli.sysid import PredictionLoss, least_squares
    from spc_cli.systems import full_linear_model

    A, B, cost, scenarios = small_problem
    n, m = B.shape
    model = full_linear_model(n, m)
    rng = np.random.default_rng(5)
    X = np.empty((6, 11, n))
    U = rng.normal(size=(6, 10, m))
    X[:, 0] = rng.normal(size=(6, n))
    for t in range(10):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + 0.05 * rng.normal(size=(6, n))
    theta_tpc = least_squares(model, X, U).theta
    other = theta_tpc + 0.01 * rng.normal(size=theta_tpc.size)
    pred = PredictionLoss.from_data(model, X, U)
    plan = plan_only_objective(model, theta_tpc, scenarios, cost).value
    # CW-Reg at θ_TPC: both terms normalized there, so L = 1 + λ for every λ
    for lam in (0.0, 0.3, 5.0):
        value = cw_reg_objective(model, theta_tpc, scenarios, cost, pred, lam, pred.value(theta_tpc), plan).value
        assert value == pytest.approx(1.0 + lam, rel=1e-12)
    # the SPC surrogate with θ_emp = θ is 2F(θ) − F(θ) = F(θ): the plan-only value
    assert spc_surrogate(model, other, other, scenarios, cost).value == pytest.approx(
        plan_only_objective(model, other, scenarios, cost).value, rel=1e-12
    )
    # the regret is zero at θ = θ_emp, positive away from it, plus ρ‖θ − θ_TPC‖²
    assert regret_objective(model, other, other, scenarios, cost, theta_tpc, 0.0).value == pytest.approx(0, abs=1e-9)
    assert regret_objective(model, theta_tpc, other, scenarios, cost, theta_tpc, 0.0).value > 0
    rho = 2.0
    shifted = regret_objective(model, other, other, scenarios, cost, theta_tpc, rho).value
    assert shifted == pytest.approx(rho * np.sum((other - theta_tpc) ** 2), rel=1e-6, abs=1e-12)
    # and the one-step prediction loss at the least-squares fit is the mean square of its residuals
    from spc_cli.sysid import residuals

    W = residuals(model, theta_tpc, X, U)
    assert pred.value(theta_tpc) == pytest.approx(np.mean(W**2), rel=1e-9)  # mean over samples and components


# ---- The fields an objective reports besides its value (they fill the refine trace's columns): R-SPC's regret
# splits into the cost of θ's plans under θ_emp and its floor, and V's self cost is V itself.


def test_the_regret_is_the_cost_under_theta_emp_minus_its_floor(small_problem):
    A, B, cost, scenarios = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    theta0 = theta_emp + 0.01
    floor = plan_only_objective(model, theta_emp, scenarios, cost).value
    rng = np.random.default_rng(3)
    for theta in (theta_emp, theta_emp + 0.04 * rng.normal(size=theta_emp.size)):
        ev = regret_objective(model, theta, theta_emp, scenarios, cost, theta0, rho=0.5)
        assert ev.self_cost == pytest.approx(floor, rel=1e-12)
        proximal = 0.5 * float((theta - theta0) @ (theta - theta0))
        assert ev.emp_cost - ev.self_cost == pytest.approx(ev.value - proximal, rel=1e-9, abs=1e-12)
        assert ev.emp_cost >= ev.self_cost - 1e-9 * floor
    at = regret_objective(model, theta_emp, theta_emp, scenarios, cost, theta0, rho=0.5)
    assert at.emp_cost == pytest.approx(at.self_cost, rel=1e-10)  # θ_emp's own plans are optimal under θ_emp
    assert at.floor == 0.0 and ev.floor == 0.0  # R ≥ 0, attained at θ_emp: the optimizer's known lower bound


def test_the_deployment_objectives_self_cost_is_v():
    task = build_task(load_config(SMOKE))
    deployment = task.deployment_scenarios(np.random.default_rng(0))
    w_bar = np.zeros((task.horizon, task.plant.state_dim))
    ev = task.deployment_objective(task.theta_true, w_bar, deployment)
    assert ev.self_cost == ev.value and ev.value == pytest.approx(
        task.deployment_cost(task.theta_true, w_bar, deployment)
    )


def test_a_fixed_term_is_computed_once_per_key_and_never_served_for_another(small_problem):
    _, _, _, scenarios = small_problem
    calls = []

    def compute(value):
        def run():
            calls.append(value)
            return value

        return run

    first, second = np.eye(2), 2.0 * np.eye(2)
    assert scenarios.fixed_term("spread cost", (first,), compute(1.0)) == 1.0
    assert scenarios.fixed_term("spread cost", (first,), compute(99.0)) == 1.0  # cached under its key
    assert scenarios.fixed_term("spread cost", (second,), compute(2.0)) == 2.0  # another θ_emp: computed
    assert scenarios.fixed_term("regret floor", (first,), compute(3.0)) == 3.0  # another term: computed
    assert calls == [1.0, 2.0, 3.0]


def test_cw_regs_self_cost_is_the_plan_only_cost_of_its_theta(small_problem):
    from spc_cli.surrogates import cw_reg_objective
    from spc_cli.sysid import PredictionLoss

    A, B, cost, scenarios = small_problem
    model = full_linear_model(*B.shape)
    theta = np.concatenate([A.ravel(), B.ravel()]) + 0.01
    rng = np.random.default_rng(4)
    pred = PredictionLoss.from_data(model, rng.normal(size=(4, 7, 3)), rng.normal(size=(4, 6, 2)))
    ev = cw_reg_objective(model, theta, scenarios, cost, pred, 0.5, 2.0, 3.0)
    assert ev.self_cost == pytest.approx(plan_only_objective(model, theta, scenarios, cost).value, rel=1e-12)


# ---- The plan-only objective's self cost is its value.


def test_the_plan_only_objectives_self_cost_is_its_value(small_problem):
    A, B, cost, scenarios = small_problem
    model = full_linear_model(*B.shape)
    ev = plan_only_objective(model, np.concatenate([A.ravel(), B.ravel()]), scenarios, cost)
    assert ev.self_cost == ev.value


# ---- SPC's cost under θ_emp (the trace's emp_cost).


def test_spcs_value_is_twice_its_self_cost_minus_its_cost_under_theta_emp(small_problem):
    A, B, cost, scenarios = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    theta = theta_emp + 0.03 * np.random.default_rng(6).normal(size=theta_emp.size)
    ev = spc_surrogate(model, theta, theta_emp, scenarios, cost)
    assert ev.self_cost == pytest.approx(plan_only_objective(model, theta, scenarios, cost).value, rel=1e-12)
    assert ev.value == pytest.approx(2.0 * ev.self_cost - ev.emp_cost, rel=1e-12)
    at = spc_surrogate(model, theta_emp, theta_emp, scenarios, cost)
    assert at.emp_cost == pytest.approx(at.self_cost, rel=1e-12)  # eq. (10) at θ = θ_emp: F(U*(θ_emp), θ_emp)


# ---- The bounded regret surrogate (r-spc's objective): zero at θ_emp, non-negative, its gradient, and its quadratic
# near θ_emp.


def test_regret_is_nonnegative_and_zero_at_theta_emp(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    rng = np.random.default_rng(8)
    at = regret_objective(model, theta_emp, theta_emp, sc, cost, theta_emp, rho=0.0)
    assert abs(at.value) < 1e-10 * max(1.0, at.self_cost)
    np.testing.assert_allclose(at.gradient, 0.0, atol=1e-8 * max(1.0, at.self_cost))
    for _ in range(20):
        theta = theta_emp + 0.05 * rng.normal(size=theta_emp.size)
        assert regret_objective(model, theta, theta_emp, sc, cost, theta_emp, rho=0.0).value >= -1e-10
    theta0 = theta_emp + 0.02
    prox = regret_objective(model, theta_emp, theta_emp, sc, cost, theta0, rho=3.0).value
    np.testing.assert_allclose(prox, 3.0 * np.sum((theta_emp - theta0) ** 2), rtol=1e-8)


def test_regret_gradient_matches_finite_differences(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    theta = theta_emp + 0.03 * np.random.default_rng(9).normal(size=theta_emp.size)
    theta0 = theta_emp - 0.01

    def value(th):
        return regret_objective(model, th, theta_emp, sc, cost, theta0, rho=0.7).value

    analytic = regret_objective(model, theta, theta_emp, sc, cost, theta0, rho=0.7).gradient
    numeric = central_difference(value, theta)
    assert np.linalg.norm(analytic - numeric) / np.linalg.norm(numeric) < 1e-6


def test_the_regret_near_theta_emp_is_its_quadratic_not_a_rounding_floor(small_problem):
    # F(·, θ_emp) is quadratic in U: near θ_emp the regret falls as h², down to steps where the difference of two
    # costs of size |F| would be all rounding (|F| ε ≈ 1e-14 |F|, far above h² at h = 1e-8)
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    v = np.random.default_rng(10).normal(size=theta_emp.size)
    v /= np.linalg.norm(v)
    curvature = [
        regret_objective(model, theta_emp + h * v, theta_emp, sc, cost, theta_emp, rho=0.0).value / h**2
        for h in (1e-3, 1e-5, 1e-8)
    ]
    assert curvature[0] > 0
    np.testing.assert_allclose(curvature[1:], curvature[0], rtol=1e-2)
    # and it is the cost under θ_emp minus its floor, to the rounding of that difference
    far = regret_objective(model, theta_emp + 0.05 * v, theta_emp, sc, cost, theta_emp, rho=0.0)
    np.testing.assert_allclose(far.value, far.emp_cost - far.self_cost, rtol=1e-9)


# ---- The reference propagation term d_t(θ) (spc_cli/reference_propagation.py) on a tracking model


def test_propagation_term_algebra():
    rng = np.random.default_rng(3)
    n, m, K = 3, 2, 6
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    r, u = rng.normal(size=(K + 1, n)), rng.normal(size=(K, m))
    ref = ReferencePropagation(r, u)
    d = ref.term(A, B, K)
    np.testing.assert_allclose(d, np.array([A @ r[t] + B @ u[t] - r[t + 1] for t in range(K)]), atol=1e-14)
    np.testing.assert_allclose(ref.term(A, B, 3, start=2), d[2:5], atol=1e-14)
    np.testing.assert_allclose(propagation_term(A, B, r[None], u[None])[0], d, atol=1e-14)
    # chain: the gradient in (A, B) of Σ g_t · d_t, against central differences
    g = rng.normal(size=(K, n))
    dA, dB = ref.chain(g)
    h = 1e-6
    for M, dM, which in ((A, dA, 0), (B, dB, 1)):
        for idx in np.ndindex(M.shape):
            E = np.zeros_like(M)
            E[idx] = h
            args_p = (A + E, B) if which == 0 else (A, B + E)
            args_m = (A - E, B) if which == 0 else (A, B - E)
            fd = (np.sum(g * ref.term(*args_p, K)) - np.sum(g * ref.term(*args_m, K))) / (2 * h)
            assert abs(fd - dM[idx]) < 1e-8


@pytest.fixture
def tracking_problem():
    """A 3-state, 2-input full linear model with a random reference: every objective carries d_t(θ)."""
    rng = np.random.default_rng(11)
    n, m, T, N = 3, 2, 12, 4
    base = full_linear_model(n, m)
    A = np.array([[1.02, 0.1, 0.0], [0.0, 0.95, 0.1], [0.05, 0.0, 0.9]])
    B = rng.normal(size=(n, m)) * 0.3
    ref = ReferencePropagation(rng.normal(size=(T + 1, n)), rng.normal(size=(T, m)))
    model = type(base)(**{**base.__dict__, "propagation": ref})
    theta = np.concatenate([A.ravel(), B.ravel()])
    cost = QuadraticCost(np.diag([1.0, 0.5, 2.0]), np.diag([0.3, 0.2]), 2.0 * np.eye(n))
    scenarios = ScenarioSet(x0=rng.normal(size=(N, n)), W=0.1 * rng.normal(size=(N, T, n)) + 0.03)
    return model, theta, cost, scenarios, rng


def directional_check(objective, theta, rng, h=1e-5):
    """Relative error of the analytic directional derivative against a central difference (3 directions)."""
    worst = 0.0
    for _ in range(3):
        v = rng.normal(size=theta.shape)
        v /= np.linalg.norm(v)
        analytic = float(objective(theta).gradient @ v)
        fd = (objective(theta + h * v).value - objective(theta - h * v).value) / (2 * h)
        worst = max(worst, abs(analytic - fd) / max(abs(fd), 1e-12))
    return worst


def test_surrogate_gradients_with_the_term_match_central_differences(tracking_problem):
    model, theta, cost, scenarios, rng = tracking_problem
    theta_emp = theta + 0.02 * rng.normal(size=theta.shape)
    X = rng.normal(size=(5, 13, 3))
    U = rng.normal(size=(5, 12, 2))
    pred = PredictionLoss.from_data(model, X, U)
    objectives = {
        "plan-only": lambda th: plan_only_objective(model, th, scenarios, cost),
        "f-spc": lambda th: spc_surrogate(model, th, theta_emp, scenarios, cost),
        "r-spc": lambda th: regret_objective(model, th, theta_emp, scenarios, cost, theta, 0.3),
        "cw-reg": lambda th: cw_reg_objective(model, th, scenarios, cost, pred, 1.0, 2.0, 3.0),
    }
    for name, objective in objectives.items():
        assert directional_check(objective, theta, rng) < 1e-6, name
    # the term matters: without it the same objective has another gradient
    plain = type(model)(**{**model.__dict__, "propagation": None})
    g_with = plan_only_objective(model, theta, scenarios, cost).gradient
    g_without = plan_only_objective(plain, theta, scenarios, cost).gradient
    assert np.linalg.norm(g_with - g_without) > 1e-3 * np.linalg.norm(g_with)


def test_prediction_loss_with_the_term_is_the_residual_mean_square(tracking_problem):
    model, theta, _, _, rng = tracking_problem
    X = rng.normal(size=(5, 13, 3))
    U = rng.normal(size=(5, 12, 2))
    pred = PredictionLoss.from_data(model, X, U)
    W = residuals(model, theta, X, U)
    A, B = model.matrices(theta)
    direct = X[:, 1:] - X[:, :-1] @ A.T - U @ B.T - model.drift(A, B, 12)
    np.testing.assert_allclose(W, direct, atol=1e-12)
    np.testing.assert_allclose(pred.value(theta), np.mean(direct**2), rtol=1e-10)


def test_diffctrl_gradient_with_the_term_matches_central_differences(tracking_problem):
    model, theta, cost, scenarios, rng = tracking_problem
    N = 5
    starts = np.array([0, 3, 7])
    windows = DiffCtrlWindows(
        x0=rng.normal(size=(3, 3)),
        W=0.1 * rng.normal(size=(3, N, 3)),
        preview=0.05 * rng.normal(size=(3, N, 3)),
        lower=np.full((3, N, 2), -0.8),
        upper=np.full((3, N, 2), 0.8),
        start=starts,
    )
    params = np.concatenate([theta, np.log(np.diag(cost.Q)), np.log(np.diag(cost.R))])
    world = theta + 0.01 * rng.normal(size=theta.shape)

    def objective(p):
        return diffctrl_loss(model, p, world, cost, windows)

    assert directional_check(objective, params, rng, h=1e-6) < 1e-6
