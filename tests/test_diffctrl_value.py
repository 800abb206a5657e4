"""DiffCtrl's loss value computed independently: each window's plan solved by Clarabel with the controller's
own weights (and, for a tracking model, its reference term at the window's start), then flown under θ_world
with the window's recorded residuals and scored by eq. (2) with the task's weights, averaged over windows."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.diffctrl import DiffCtrlWindows, controller_cost, diffctrl_loss
from spc_cli.errors import ShapeError
from spc_cli.lq import QuadraticCost, lq_cost, rollout
from spc_cli.mpc import LinearMPC
from spc_cli.systems import build_task, full_linear_model
from tests.test_baselines import small_windows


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
