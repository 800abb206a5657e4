"""Numbers checked against independent computations: what a sign, index or factor mutant would change.

Each test computes its expectation another way (from the plant's own flights, by hand, or by the QP solver)
rather than restating the implementation.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spc_cli.report import aggregate, format_mean_std, gap_closed
from spc_cli.systems.quadrotor import QuadrotorParams, QuadrotorPlant, Wind, WindCondition, nominal_theta

ZERO = np.zeros(3)


def calm_plant(**physics) -> QuadrotorPlant:
    """A drag-free quadrotor in still air: the plant the hover linearization describes."""
    params = QuadrotorParams(drag_linear_n_s_m=0.0, drag_quadratic_n_s2_m2=0.0, **physics)
    return QuadrotorPlant(params, Wind(ZERO, ZERO, ZERO, ZERO))


def test_the_physics_prior_is_the_plants_own_one_step_response():
    # each prior entry measured as the plant's response over one sample to a small input from hover
    mass, lag_s, dt = 1.3, 0.12, 0.02
    plant = calm_plant(mass_kg=mass, attitude_lag_s=lag_s, dt_s=dt)
    g = plant.params.gravity_m_s2
    names = [
        "pos_vel_x", "pos_vel_y", "pos_vel_z", "pos_pitch_x", "pos_roll_y", "pos_thrust_z",
        "vel_damping_x", "vel_damping_y", "vel_damping_z", "vel_pitch_x", "vel_roll_y", "vel_thrust_z",
        "roll_lag", "pitch_lag", "roll_gain", "pitch_gain",
    ]  # fmt: skip
    theta = dict(zip(names, nominal_theta(mass, lag_s, dt, g), strict=True))
    hover = np.array([[0.0, 0.0, mass * g]])

    def step(x, u):
        return plant.step(np.atleast_2d(x).astype(float), np.atleast_2d(u).astype(float), 0.0)[0]

    # a velocity moves the position by v·dt and, without drag, stays
    x = np.zeros(8)
    x[3:6] = [0.3, -0.2, 0.1]
    after = step(x, hover)
    np.testing.assert_allclose(after[:3], x[3:6] * [theta["pos_vel_x"], theta["pos_vel_y"], theta["pos_vel_z"]])
    np.testing.assert_allclose(after[3:6], x[3:6] * [theta["vel_damping_x"], theta["vel_damping_y"], 1.0])
    # a thrust above hover accelerates upward by δT/m
    dT = 0.05
    after = step(np.zeros(8), hover + [0.0, 0.0, dT])
    np.testing.assert_allclose(after[5], theta["vel_thrust_z"] * dT, rtol=1e-12)
    np.testing.assert_allclose(after[2], theta["pos_thrust_z"] * dT, rtol=1e-12)
    # a small held pitch tilts the thrust: a_x = g sin(pitch) (the hover linearization's g·pitch)
    pitch = 1e-5
    x = np.zeros(8)
    x[7] = pitch
    after = step(x, [0.0, pitch, mass * g])
    np.testing.assert_allclose(after[3], theta["vel_pitch_x"] * pitch, rtol=1e-8)
    np.testing.assert_allclose(after[0], theta["pos_pitch_x"] * pitch, rtol=1e-8)
    roll = 1e-5
    x = np.zeros(8)
    x[6] = roll
    after = step(x, [roll, 0.0, mass * g])
    np.testing.assert_allclose(after[4], theta["vel_roll_y"] * roll, rtol=1e-8)
    np.testing.assert_allclose(after[1], theta["pos_roll_y"] * roll, rtol=1e-8)
    # the attitude follows its command through the lag: x⁺ = λ x + (1 − λ) u, λ = exp(−dt/τ)
    x = np.zeros(8)
    x[6], x[7] = 0.02, -0.01
    command = [0.05, 0.03, mass * g]
    after = step(x, command)
    # (RK4 with 4 sub-steps approximates exp(−dt/τ) to about 1e-9 here)
    np.testing.assert_allclose(after[6], theta["roll_lag"] * 0.02 + theta["roll_gain"] * 0.05, rtol=0, atol=1e-9)
    np.testing.assert_allclose(after[7], theta["pitch_lag"] * -0.01 + theta["pitch_gain"] * 0.03, rtol=0, atol=1e-9)
    assert theta["roll_lag"] == pytest.approx(np.exp(-dt / lag_s), rel=1e-15)


def test_simulate_equals_repeated_steps_under_a_time_varying_wind():
    wind = Wind(
        np.array([0.1, -0.2, 0.05]), np.array([0.3, 0.2, 0.1]), np.array([0.5, 0.3, 0.8]), np.array([0.0, 1.0, 2.0])
    )
    plant = QuadrotorPlant(QuadrotorParams(), wind)
    rng = np.random.default_rng(3)
    x0 = 0.1 * rng.standard_normal((2, 8))
    inputs = np.array([0.01, -0.02, 9.81]) + 0.01 * rng.standard_normal((40, 2, 3))
    X, U = plant.simulate(x0, lambda t, _x: inputs[t], 40)
    x = x0.copy()
    for t in range(40):
        x = plant.step(x, inputs[t], t * plant.params.dt_s)  # the wind at each sample's own time
        np.testing.assert_array_equal(X[:, t + 1], x)
    np.testing.assert_array_equal(U, inputs.transpose(1, 0, 2))


def test_a_wind_condition_scales_the_wind_force_it_names_and_nothing_else():
    wind = Wind(np.array([0.2, -0.1, 0.0]), np.array([0.4, 0.3, 0.1]), np.array([0.5, 0.3, 0.8]), np.zeros(3))
    nominal = QuadrotorPlant(QuadrotorParams(drag_linear_n_s_m=0.0, drag_quadratic_n_s2_m2=0.0), wind)
    hover_x = np.zeros((1, 8))
    hover_u = np.array([[0.0, 0.0, nominal.params.mass_kg * nominal.params.gravity_m_s2]])
    for t in (0.0, 0.7, 1.9):
        base = nominal.derivative(hover_x, hover_u, t)[0, 3:6]  # the gust force / m at hover
        scaled = WindCondition("wind-1.5", wind_scale=1.5).apply(nominal, 1)
        np.testing.assert_allclose(scaled.derivative(hover_x, hover_u, t)[0, 3:6], 1.5 * base, rtol=1e-12)
    phased = WindCondition("random-phase", random_phase=True, seed=4).apply(nominal, 5)
    assert phased.wind.phase_rad.shape == (5, 3)
    assert np.all((phased.wind.phase_rad >= 0) & (phased.wind.phase_rad < 2 * np.pi))
    np.testing.assert_array_equal(phased.wind.mean_n, wind.mean_n)  # only the phases change
    again = WindCondition("random-phase", random_phase=True, seed=4).apply(nominal, 5)
    np.testing.assert_array_equal(again.wind.phase_rad, phased.wind.phase_rad)  # reproducible from the seed
    assert WindCondition("nominal").is_nominal and not WindCondition("x", wind_scale=1.5).is_nominal


def test_aggregation_over_seeds_on_a_hand_made_table():
    per_seed = pd.DataFrame(
        {
            "seed": [0, 1, 2, 0, 1, 2, 0],
            "method": ["a", "a", "a", "b", "b", "b", "c"],
            "metric": ["V"] * 7,
            "value": [1.0, 2.0, 4.0, 3.0, np.nan, 5.0, 7.0],
        }
    )
    rows = aggregate(per_seed).set_index("method")
    assert rows.loc["a", "mean"] == pytest.approx(7 / 3)
    assert rows.loc["a", "std"] == pytest.approx(np.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2))
    assert rows.loc["a", "median"] == 2.0 and rows.loc["a", "n_seeds"] == 3
    # a seed without a value is not counted: mean and sample std over the seeds that have one
    assert rows.loc["b", "n_seeds"] == 2 and rows.loc["b", "mean"] == 4.0
    assert rows.loc["b", "std"] == pytest.approx(np.sqrt(2.0))
    assert rows.loc["c", "std"] == 0.0 and format_mean_std(7.0, 0.0, 1) == "7"
    # the gap closed: 1 at the reference, 0 at the baseline, negative when worse, undefined without a gap
    share = gap_closed(pd.Series([10.0, 10.0, 10.0, 3.0]), pd.Series([4.0, 10.0, 13.0, 6.0]), pd.Series([4.0] * 4))
    np.testing.assert_allclose(share.to_numpy()[:3], [1.0, 0.0, -0.5])
    assert np.isnan(share.iloc[3])
