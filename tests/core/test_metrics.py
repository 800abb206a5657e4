"""The deployment and closed-loop metrics (spc_cli/metrics.py) on hand-made runs and a diverging plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spc_cli.lq import QuadraticCost
from spc_cli.metrics import closed_loop_metrics, deployment_cost
from spc_cli.mpc import watching_divergence
from spc_cli.systems import full_linear_model
from spc_cli.systems.plugin import PluginPlant
from tests.support.plugins.cubic import CubicSpringOscillator


def test_the_closed_loop_metrics_on_hand_made_runs():
    # two runs, two steps, three states of which 0 and 2 are tracked; errors chosen by hand
    R = np.zeros((2, 3, 3))
    R[..., 0] = 1.0
    X = R.copy()
    X[0, 1] += [3.0, 7.0, 4.0]  # tracked error (3, 4): squared norm 25
    X[1, 2] += [0.0, -1.0, 0.0]  # untracked only: 0
    U = np.zeros((2, 2, 2))
    U[0, 0] = [1.0, 2.0]  # run 0: Σ‖u‖² = 5
    U[1, 1] = [-3.0, 0.0]  # run 1: 9
    cost = QuadraticCost(np.eye(3), np.eye(2), np.eye(3))
    m = closed_loop_metrics(X, U, R, cost, tracked=(0, 2))
    assert m["rmse"] == pytest.approx(np.sqrt(25.0 / 6.0), rel=1e-12)  # mean over 2 runs × 3 samples
    assert m["control_effort"] == pytest.approx((5.0 + 9.0) / 2.0, rel=1e-12)
    # eq. (2) on the error x − r (all states), averaged over runs: run 0: 74 + 5; run 1: 1 (terminal) + 9
    assert m["cl_cost"] == pytest.approx(((74.0 + 5.0) + (1.0 + 9.0)) / 2.0, rel=1e-12)
    everything = closed_loop_metrics(X, U, R, cost)
    assert everything["rmse"] == pytest.approx(np.sqrt((74.0 + 1.0) / 6.0), rel=1e-12)


def test_deployment_cost_is_inf_where_the_plant_diverges():
    plugin = CubicSpringOscillator(cubic_softening_n_m3=5.0)
    plant = PluginPlant(plugin)
    rng = np.random.default_rng(1)
    x0, W = plant.sample_initial_states(rng, 6), plant.sample_disturbances(rng, 6, 40)
    cost = QuadraticCost(np.diag([10.0, 1.0]), np.array([[0.1]]), np.diag([10.0, 1.0]))
    A, B = plugin.matrices(plugin.nominal_theta)
    model = full_linear_model(2, 1)
    with watching_divergence(1e6):
        good = deployment_cost(plant, model, np.concatenate([A.ravel(), B.ravel()]), cost, np.zeros((40, 2)), x0, W)
        # the model's input of the wrong sign and a large planned push: the open-loop run escapes
        wrong_sign = np.concatenate([A.ravel(), -B.ravel()])
        wrong = deployment_cost(plant, model, wrong_sign, cost, np.full((40, 2), [0.0, -3.0]), x0, W)
    assert math.isfinite(good) and wrong == math.inf
