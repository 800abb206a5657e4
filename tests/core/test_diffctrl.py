"""DiffCtrl's loss (spc_cli/diffctrl.py): its value computed independently, its exact gradient (free and
bounded windows, PC-DiffCtrl's augmented Lagrangian) against finite differences, and pooled windows."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.diffctrl import DiffCtrlWindows, box_qp_solution, concatenate_windows, controller_cost, diffctrl_loss
from spc_cli.errors import ShapeError
from spc_cli.lq import QuadraticCost, lq_cost, rollout
from spc_cli.mpc import LinearMPC
from spc_cli.optim import augmented_lagrangian
from spc_cli.sysid import PredictionLoss
from spc_cli.systems import build_task, full_linear_model
from tests.support.common import central_difference

# ---- DiffCtrl's loss value computed independently: each window's plan solved by Clarabel with the controller's
# own weights (and, for a tracking model, its reference term at the window's start), then flown under θ_world
# with the window's recorded residuals and scored by eq. (2) with the task's weights, averaged over windows.


def small_windows(rng, n=3, m=2, N=6, S=4, bound=0.15):
    x0 = rng.normal(size=(S, n))
    W = 0.1 * rng.normal(size=(S, N, n))
    lower, upper = -bound * np.ones((S, N, m)), bound * np.ones((S, N, m))
    return DiffCtrlWindows(x0=x0, W=W, preview=0.05 * np.ones((S, N, n)), lower=lower, upper=upper)


def independent_value(model, params, theta_world, task_cost, windows, drift=None, world_drift=None):
    p, n = model.n_params, model.state_dim
    A, B = model.matrices(params[:p])
    ctrl = controller_cost(params[p : p + n], params[p + n :], task_cost.P)
    Aw, Bw = model.matrices(theta_world)
    costs = []
    for s in range(windows.x0.shape[0]):
        plan_w = windows.preview[s] if windows.preview is not None else np.zeros_like(windows.W[s])
        if drift is not None:
            plan_w = plan_w + drift[s]
        U = LinearMPC(A, B, ctrl, windows.horizon).solve_qp(windows.x0[s], plan_w, windows.lower[s], windows.upper[s]).U
        W = windows.W[s] + (0.0 if world_drift is None else world_drift[s])
        X = rollout(Aw, Bw, windows.x0[s][None], U[None], W[None])
        costs.append(lq_cost(X, U[None], task_cost)[0])
    return float(np.mean(costs))


def test_the_loss_is_the_task_cost_of_the_controllers_plans_under_the_world_model(small_problem):
    A, B, cost, _ = small_problem
    model = full_linear_model(*B.shape)
    theta = np.concatenate([A.ravel(), B.ravel()])
    windows = small_windows(np.random.default_rng(11))
    params = np.concatenate([theta + 0.02, np.log([1.5, 0.7, 2.0]), np.log([0.4, 0.25])])
    task_cost = QuadraticCost(cost.Q, np.diag([0.3, 0.2]), cost.P)
    ev = diffctrl_loss(model, params, theta, task_cost, windows)
    assert ev.value == pytest.approx(independent_value(model, params, theta, task_cost, windows), rel=1e-6)
    assert ev.self_cost == ev.value
    # without a preview the controller plans with no disturbance
    bare = DiffCtrlWindows(x0=windows.x0, W=windows.W, lower=windows.lower, upper=windows.upper)
    value = diffctrl_loss(model, params, theta, task_cost, bare).value
    assert value == pytest.approx(independent_value(model, params, theta, task_cost, bare), rel=1e-6)


def test_a_tracking_models_windows_plan_and_score_with_the_reference_term_at_their_start():
    from tests.support.common import ROOT

    task = build_task(load_config(ROOT / "configs" / "smoke-quadrotor.yaml"))
    rng = np.random.default_rng(2)
    X, U, R = task.collect(rng, 2)
    E, dU = task.model_coordinates(X, U, R)
    W = E[:, 1:] - task.model.predict(task.theta_nominal, E, dU)
    windows = task.diffctrl_windows(E, W, W.mean(axis=0), 45, "preview")
    model, theta_world = task.model, task.theta_nominal
    params = np.concatenate([theta_world * 1.02, np.log(np.diag(task.cost.Q)), np.log(np.diag(task.cost.R))])
    A, B = model.matrices(params[: model.n_params])
    drift = model.propagation.terms(A, B, windows.horizon, windows.start)
    world_drift = model.propagation.terms(*model.matrices(theta_world), windows.horizon, windows.start)
    ev = diffctrl_loss(model, params, theta_world, task.cost, windows)
    expected = independent_value(model, params, theta_world, task.cost, windows, drift, world_drift)
    assert ev.value == pytest.approx(expected, rel=1e-6)
    no_start = DiffCtrlWindows(x0=windows.x0, W=windows.W, preview=windows.preview, lower=windows.lower,
                               upper=windows.upper)  # fmt: skip
    with pytest.raises(ShapeError, match="a tracking model needs each window's start step on the reference"):
        diffctrl_loss(model, params, theta_world, task.cost, no_start)


# ---- The KKT gradient with some bounds active, and the unconstrained one, against finite differences.


@pytest.fixture
def diffctrl_problem(small_problem):
    A, B, cost, _ = small_problem
    model = full_linear_model(*B.shape)
    theta = np.concatenate([A.ravel(), B.ravel()])
    windows = small_windows(np.random.default_rng(11))
    params = np.concatenate([theta, np.log(np.diag(cost.Q)), np.log([0.3, 0.2])])
    task_cost = QuadraticCost(cost.Q, np.diag([0.3, 0.2]), cost.P)
    return model, params, theta, task_cost, windows


def test_diffctrl_kkt_gradient_matches_finite_differences(diffctrl_problem):
    model, params, theta_world, task_cost, windows = diffctrl_problem
    ev = diffctrl_loss(model, params, theta_world, task_cost, windows)
    # the active set must be non-trivial and stable under the finite-difference steps
    A, B = model.matrices(params[: model.n_params])
    from spc_cli.diffctrl import controller_cost

    ctrl = controller_cost(params[15:18], params[18:], task_cost.P)
    actives = [
        box_qp_solution(A, B, ctrl, windows.x0[s], windows.preview[s], windows.lower[s], windows.upper[s])[1]
        for s in range(4)
    ]
    assert any(a.any() for a in actives) and not all(a.all() for a in actives)
    numeric = central_difference(
        lambda p: diffctrl_loss(model, p, theta_world, task_cost, windows).value, params, h=1e-6
    )
    assert np.linalg.norm(ev.gradient - numeric) / np.linalg.norm(numeric) < 1e-6


def test_diffctrl_unconstrained_gradient_matches_finite_differences(diffctrl_problem):
    model, params, theta_world, task_cost, windows = diffctrl_problem
    free = DiffCtrlWindows(x0=windows.x0, W=windows.W, preview=windows.preview)
    ev = diffctrl_loss(model, params, theta_world, task_cost, free)
    numeric = central_difference(lambda p: diffctrl_loss(model, p, theta_world, task_cost, free).value, params)
    assert np.linalg.norm(ev.gradient - numeric) / np.linalg.norm(numeric) < 1e-6


# ---- DiffCtrl's exact gradient when some windows have a bound active and others none: the adjoint then comes
# from the Riccati solve for the free windows and from the reduced KKT system for the others, in one batch.


def test_the_gradient_with_free_and_bounded_windows_in_one_batch(diffctrl_problem):
    model, params, theta_world, task_cost, _ = diffctrl_problem
    tight = small_windows(np.random.default_rng(11), S=3, bound=0.15)
    wide = small_windows(np.random.default_rng(12), S=3, bound=50.0)
    windows = DiffCtrlWindows(
        x0=np.concatenate([tight.x0, wide.x0]),
        W=np.concatenate([tight.W, wide.W]),
        preview=np.concatenate([tight.preview, wide.preview]),
        lower=np.concatenate([tight.lower, wide.lower]),
        upper=np.concatenate([tight.upper, wide.upper]),
    )
    A, B = model.matrices(params[: model.n_params])
    ctrl = controller_cost(params[15:18], params[18:], task_cost.P)
    active = [
        box_qp_solution(A, B, ctrl, windows.x0[s], windows.preview[s], windows.lower[s], windows.upper[s])[1].any()
        for s in range(6)
    ]
    assert any(active[:3]) and not any(active[3:])  # bounded windows and free ones
    ev = diffctrl_loss(model, params, theta_world, task_cost, windows)
    numeric = central_difference(lambda p: diffctrl_loss(model, p, theta_world, task_cost, windows).value, params)
    assert np.linalg.norm(ev.gradient - numeric) / np.linalg.norm(numeric) < 1e-6


# ---- PC-DiffCtrl's augmented Lagrangian gradient, and windows pooled over flights.


@pytest.mark.parametrize("multiplier", [0.0, 0.7])
@pytest.mark.parametrize("bound", [0.5, 1.5])  # the constraint's shifted value on both sides of zero
def test_pc_diffctrl_augmented_lagrangian_gradient_matches_central_differences(diffctrl_problem, multiplier, bound):
    model, params, theta_world, task_cost, windows = diffctrl_problem
    p = model.n_params
    rng = np.random.default_rng(3)
    X, U = rng.normal(size=(6, 9, 3)), rng.normal(size=(6, 8, 2))
    pred = PredictionLoss.from_data(model, X, U)
    scale = pred.value(params[:p])

    def g(par):
        grad = np.zeros_like(par)
        grad[:p] = pred.gradient(par[:p]) / scale
        return pred.value(par[:p]) / scale - bound, grad

    def al(par):
        return augmented_lagrangian(
            diffctrl_loss(model, par, theta_world, task_cost, windows), *g(par), multiplier, 10.0
        )

    shifted = multiplier + 10.0 * g(params)[0]
    assert (shifted > 0) == (bound < 1.0)  # the max(0, ·) term is active in one case, inactive in the other
    numeric = central_difference(lambda par: al(par).value, params, h=1e-6)
    assert np.linalg.norm(al(params).gradient - numeric) / np.linalg.norm(numeric) < 1e-6


def test_pooled_windows_keep_every_field_in_order_and_refuse_a_mismatch():
    rng = np.random.default_rng(0)

    def windows(S, N=4, bounded=True):
        return DiffCtrlWindows(
            x0=rng.normal(size=(S, 2)),
            W=rng.normal(size=(S, N, 2)),
            preview=rng.normal(size=(S, N, 2)),
            lower=-np.ones((S, N, 1)) if bounded else None,
            upper=np.ones((S, N, 1)) if bounded else None,
            start=np.arange(S),
        )

    a, b = windows(2), windows(3)
    both = concatenate_windows(a, b)
    for name in ("x0", "W", "preview", "lower", "upper", "start"):
        np.testing.assert_array_equal(getattr(both, name), np.concatenate([getattr(a, name), getattr(b, name)]))
    with pytest.raises(ShapeError, match="horizons 4 and 5"):
        concatenate_windows(a, windows(1, N=5))
    with pytest.raises(ShapeError, match="with and without"):
        concatenate_windows(a, windows(1, bounded=False))
