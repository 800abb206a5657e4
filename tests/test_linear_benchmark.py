"""The linear benchmark's data and deployment metric from their definitions: collect flies the LQR of its
policy θ (python-control's gain, computed here) plus white excitation of the configured std; V plans with
the controller's own weights when it has them; a wrongly shaped open-loop run is refused by name."""

from __future__ import annotations

import control
import numpy as np
import pytest

from spc_cli.errors import ShapeError
from spc_cli.lq import QuadraticCost
from spc_cli.metrics import deployment_cost
from tests.test_linear_closed_loop import A_TRUE, B_TRUE, benchmark


def excitation_of(task, X, U, theta):
    A = theta[:9].reshape(3, 3)
    B = theta[9:].reshape(3, 2)
    K, _, _ = control.dlqr(A, B, task.cost.Q, task.cost.R)
    return U + X[:, :-1] @ np.asarray(K).T  # u = −K x + e


def test_collect_flies_the_policy_lqr_plus_white_excitation_of_the_configured_std():
    task = benchmark()
    truth = np.concatenate([A_TRUE.ravel(), B_TRUE.ravel()])
    X, U, R = task.collect(np.random.default_rng(0), 200)
    e = excitation_of(task, X, U, truth)  # the default policy: the plant's own θ
    assert np.std(e) == pytest.approx(0.1, rel=0.05) and abs(np.mean(e)) < 0.005
    assert np.all(R == 0.0)
    other = truth * 0.9
    X2, U2, _ = task.collect(np.random.default_rng(0), 200, policy_theta=other)
    np.testing.assert_allclose(excitation_of(task, X2, U2, other), e, atol=1e-10)  # the same draws, its own LQR
    assert np.abs(excitation_of(task, X2, U2, truth) - e).max() > 1e-3


def test_v_plans_with_the_controllers_weights_when_given():
    task = benchmark()
    rng = np.random.default_rng(1)
    x0, W = rng.normal(size=(5, 3)), 0.05 * rng.normal(size=(5, 12, 3))
    w_bar = W.mean(axis=0)
    theta = np.concatenate([A_TRUE.ravel(), B_TRUE.ravel()])
    own = QuadraticCost(5.0 * task.cost.Q, 0.1 * task.cost.R, task.cost.P)
    plain = task.deployment_cost(theta, w_bar, (x0, W))
    mine = task.deployment_cost(theta, w_bar, (x0, W), controller_cost=own)
    assert mine == pytest.approx(
        deployment_cost(task.plant, task.model, theta, task.cost, w_bar, x0, W, own), rel=1e-12
    )
    assert plain == pytest.approx(deployment_cost(task.plant, task.model, theta, task.cost, w_bar, x0, W), rel=1e-12)
    assert abs(mine - plain) > 1e-3 * plain  # other weights, other plans, another V under the task's weights


def test_a_wrongly_shaped_open_loop_run_is_refused_by_name():
    plant = benchmark().plant
    with pytest.raises(
        ShapeError, match=r"^apply_inputs needs x0 \(N=2, n=3\) and U \(N, T=4, m=2\); got \(2, 3\), \(2, 4, 3\)$"
    ):
        plant.apply_inputs(np.zeros((2, 3)), np.zeros((2, 4, 3)), np.zeros((2, 4, 3)))
