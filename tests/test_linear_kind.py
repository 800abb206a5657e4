"""The linear kind from its config to its task: the AR(1) disturbance by its definition, the initial
states' spread, the settings that reach the task and the plant, the task's labels and truth, and the checks'
messages."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from spc_cli.config import parse_config
from spc_cli.errors import ConfigError
from spc_cli.systems import build_task
from spc_cli.systems.linear import AR1Disturbance, LinearBenchmark, LinearPlant
from tests.support.common import SMOKE


@pytest.fixture
def raw():
    return yaml.safe_load(SMOKE.read_text())


def test_the_ar1_disturbance_is_its_recursion_started_stationary():
    process = AR1Disturbance(mean=np.array([0.3, -0.1]), std=0.2, correlation=0.7)
    W = process.sample(np.random.default_rng(5), 3, 6)
    eps = np.random.default_rng(5).standard_normal((3, 6, 2)) * 0.2  # the same draws
    e = np.empty_like(eps)
    e[:, 0] = eps[:, 0]  # stationary from the start: the first deviation has the stationary std
    for t in range(1, 6):
        e[:, t] = 0.7 * e[:, t - 1] + np.sqrt(1 - 0.7**2) * eps[:, t]
    np.testing.assert_allclose(W, process.mean + e, rtol=1e-14, atol=1e-15)
    # and in law: stationary std and lag-1 correlation over many draws
    many = process.sample(np.random.default_rng(6), 4000, 3) - process.mean
    assert np.std(many[:, 2]) == pytest.approx(0.2, rel=0.05)
    assert np.corrcoef(many[:, 1, 0], many[:, 2, 0])[0, 1] == pytest.approx(0.7, abs=0.03)


def test_initial_states_have_the_configured_spread():
    plant = LinearPlant(np.eye(2), np.ones((2, 1)), AR1Disturbance(np.zeros(2), 0.0, 0.0), x0_std=0.3)
    x0 = plant.sample_initial_states(np.random.default_rng(0), 5000)
    assert np.std(x0) == pytest.approx(0.3, rel=0.03) and abs(np.mean(x0)) < 0.02


def test_every_setting_reaches_the_task_and_the_plant(raw):
    raw["system"]["actuator_lag"] = 0.3
    raw["system"]["x0_std"] = 0.7
    raw["evaluate"]["closed_loop"].update(fast_path=True, exact_active_set=True, on_solver_failure="hold-last-input")
    raw["evaluate"]["dob_window"] = 4
    task = build_task(parse_config(raw, "s.yaml"))
    assert task.plant.actuator_lag == 0.3 and task.plant.x0_std == 0.7
    assert task.fast_path and task.exact_active_set and task.on_solver_failure == "hold-last-input"
    assert task.dob_window == 4
    raw["evaluate"]["closed_loop"].update(fast_path=False, exact_active_set=False, on_solver_failure="abort")
    task = build_task(parse_config(raw, "s.yaml"))
    assert not task.fast_path and not task.exact_active_set and task.on_solver_failure == "abort"
    np.testing.assert_array_equal(task.plant.disturbance.mean, [0.03, -0.02])
    assert task.plant.disturbance.std == 0.05 and task.plant.disturbance.correlation == 0.8


def test_integer_matrices_in_the_config_are_float_dynamics(raw):
    raw["system"]["A"] = [[1, 1], [0, 1]]
    raw["system"]["B"] = [[0], [1]]
    task = build_task(parse_config(raw, "s.yaml"))
    assert task.plant.A.dtype == np.float64 and task.plant.B.dtype == np.float64
    assert task.theta_true.dtype == np.float64


def test_the_task_labels_every_state_and_input_and_keeps_a_given_truth():
    plant = LinearPlant(np.eye(3), np.ones((3, 2)), AR1Disturbance(np.zeros(3), 0.1, 0.0), x0_std=1.0)
    common = dict(plant=plant, cost=None, horizon=5, excitation_std=0.1, n_deploy=2, mpc_horizon=2, n_closed_loop=1,
                  u_bounds=None)  # fmt: skip
    task = LinearBenchmark(**common)
    assert task.state_names == ("x0", "x1", "x2") and task.input_names == ("u0", "u1")
    assert task.tracked == (0, 1, 2) and task.disturbance_rows == (0, 1, 2)
    np.testing.assert_array_equal(task.theta_true, plant.theta_true)
    np.testing.assert_array_equal(task.policy_theta, plant.theta_true)
    given = np.arange(15.0)
    assert LinearBenchmark(**common, truth=given).theta_true is given


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.update(A=[[1.0, 0.1]]), 'system.A: got "1 x 2 matrix"; expected a 1 x 1 matrix'),
        (lambda s: s.update(A=[[1.0, 0.1], [0.0]]), "system.A: got [[1.0, 0.1], [0.0]]; expected rows of equal length"),
        (lambda s: s.update(B=[[0.0], [0.1], [0.2]]), 'system.B: got "3 x 1 matrix"; expected a 2 x any matrix'),
        (
            lambda s: s["disturbance"].update(mean=[0.0]),
            "system.disturbance.mean: got [0.0]; expected a list of length n = 2",
        ),
    ],
    ids=["A-not-square", "A-ragged", "B-rows", "disturbance-length"],
)
def test_each_check_names_the_file_the_field_the_value_and_the_fix(raw, edit, message):
    edited = copy.deepcopy(raw)
    edit(edited["system"])
    with pytest.raises(ConfigError) as error:
        parse_config(edited, "s.yaml")
    assert str(error.value) == f"s.yaml: {message}"


def test_a_plugins_model_fields_reach_its_regulation_task(raw):
    from spc_cli.lq import QuadraticCost
    from spc_cli.systems.linear import regulation_task

    cfg = parse_config(raw, "s.yaml")
    plant = LinearPlant(np.eye(2), np.ones((2, 1)), AR1Disturbance(np.zeros(2), 0.1, 0.0), x0_std=1.0)
    model = build_task(cfg).model
    prior = np.arange(6.0)
    task = regulation_task(cfg, plant, QuadraticCost(np.eye(2), np.eye(1), np.eye(2)), model=model, prior=prior)
    assert task.model is model and task.theta_nominal is prior
