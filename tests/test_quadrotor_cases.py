"""Which quadrotor flights a stage uses: DiffCtrl's windows up to the flight's end, the closed-loop starts,
and an evaluation condition that changes the wind and nothing else."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import QuadrotorParams, QuadrotorPlant, Wind, WindCondition
from tests.support.common import ROOT


@pytest.fixture(scope="module")
def task():
    return build_task(load_config(ROOT / "configs" / "smoke-quadrotor.yaml"))


def test_diffctrl_windows_reach_the_last_full_mpc_horizon_of_the_flight(task):
    N, T = task.mpc_horizon, task.horizon
    rng = np.random.default_rng(0)
    E, W = rng.normal(size=(2, T + 1, 8)), rng.normal(size=(2, T, 8))
    for stride in (T - N, (T - N) // 2, 7):  # two strides that land exactly on the last start, one that does not
        windows = task.diffctrl_windows(E, W, W.mean(axis=0), stride, "none")
        last = (T - N) // stride * stride
        assert windows.start.max() == last and windows.x0.shape[0] == 2 * (last // stride + 1)
        np.testing.assert_array_equal(windows.W[-1], W[1, last : last + N])  # a whole horizon of recorded residuals


def test_the_closed_loop_starts_from_the_test_flights_initial_states(task):
    test_X = np.random.default_rng(1).normal(size=(4, task.horizon + 1, 8))
    cases = task.closed_loop_cases(test_X, None)
    assert len(cases) == 4
    for case, flight in zip(cases, test_X, strict=True):
        np.testing.assert_array_equal(case, flight[0])


def test_a_wind_condition_changes_the_wind_and_keeps_the_plant():
    params = QuadrotorParams(mass_kg=1.4, drag_linear_n_s_m=0.2)
    wind = Wind(np.array([0.3, -0.1, 0.0]), np.array([0.2, 0.1, 0.0]), np.array([0.1, 0.2, 0.0]), np.zeros(3))
    plant = QuadrotorPlant(params, wind, measurement_noise_std=0.003)
    changed = WindCondition("wind-2", wind_scale=2.0).apply(plant, runs=3)
    assert changed.params == params and changed.measurement_noise_std == 0.003
    np.testing.assert_allclose(changed.wind.mean_n, 2.0 * wind.mean_n, rtol=0, atol=0)
    np.testing.assert_allclose(changed.wind.amplitude_n, 2.0 * wind.amplitude_n, rtol=0, atol=0)
    np.testing.assert_array_equal(changed.wind.frequency_hz, wind.frequency_hz)


def test_collect_records_the_states_through_the_measurement_noise(task):
    """Same seed, same initial states and excitation: the recorded initial states differ from the noise-free
    collect's by the noise alone, of the configured std, and every later recorded step differs too."""
    import dataclasses

    noisy = dataclasses.replace(task, plant=dataclasses.replace(task.plant, measurement_noise_std=0.01))
    X_clean, _, _ = task.collect(np.random.default_rng(5), 40)
    X_noisy, _, _ = noisy.collect(np.random.default_rng(5), 40)
    noise = X_noisy[:, 0] - X_clean[:, 0]
    assert np.std(noise) == pytest.approx(0.01, rel=0.15) and abs(np.mean(noise)) < 0.003
    assert np.all(np.abs(X_noisy[:, 1:] - X_clean[:, 1:]).max(axis=(0, 2)) > 0)
