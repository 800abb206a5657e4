"""Quadrotor numbers the smoke runs did not check (issue 17, the survivors of make mutate): DiffCtrl's windows,
the closed loop against a direct loop over the plant, the fast MPC path's plan, the plant's mass, collect."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.lq import QuadraticCost, rollout
from spc_cli.mpc import ACTIVE_SET, UNCONSTRAINED, LinearMPC
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import QuadrotorParams, QuadrotorPlant, Wind, WindCondition
from tests.support.common import SMOKE_QUAD


@pytest.fixture(scope="module")
def task():
    return build_task(load_config(SMOKE_QUAD))


@pytest.fixture(scope="module")
def flights(task):
    X, U, R = task.collect(np.random.default_rng(4), 3)
    E, dU = task.model_coordinates(X, U, R)
    return X, U, R, E, dU


def test_each_diffctrl_window_is_its_flights_recorded_stretch_with_the_plants_bounds(task, flights):
    _, _, _, E, dU = flights
    W = E[:, 1:] - task.model.predict(task.theta_nominal, E, dU)
    w_bar = W.mean(axis=0)
    stride, N = 7, task.mpc_horizon
    windows = task.diffctrl_windows(E, W, w_bar, stride, "preview")
    starts = list(range(0, task.horizon - N + 1, stride))
    assert windows.x0.shape == (len(starts) * E.shape[0], 8) and windows.horizon == N
    rows = list(task.disturbance_rows_of("preview"))
    other = [r for r in range(8) if r not in rows]
    for k, (t, flight) in enumerate((t, f) for t in starts for f in range(E.shape[0])):
        np.testing.assert_array_equal(windows.x0[k], E[flight, t])
        np.testing.assert_array_equal(windows.W[k], W[flight, t : t + N])
        np.testing.assert_array_equal(windows.lower[k], task.u_lower - task.u_ff[t : t + N])
        np.testing.assert_array_equal(windows.upper[k], task.u_upper - task.u_ff[t : t + N])
        np.testing.assert_array_equal(windows.preview[k][:, rows], w_bar[t : t + N][:, rows])
        assert np.all(windows.preview[k][:, other] == 0.0)
        assert windows.start[k] == t
    assert task.diffctrl_windows(E, W, w_bar, stride, "none").preview is None


def direct_closed_loop(task, theta, x0, steps):
    """The MPC loop written out: at each step the error to the reference, the QP with the model's reference term
    and the plant's bounds around the feedforward, the first input applied to the plant for one step."""
    A, B = task.model.matrices(theta)
    N = task.mpc_horizon
    drift = task.model.drift(A, B, task.horizon + N)
    mpc = LinearMPC(A, B, task.cost, N, with_bounds=True, fast_path=False)
    X, U = [x0], []
    x = x0[None]
    for t in range(steps):
        plan = mpc.solve_qp(
            x[0] - task.r[t], drift[t : t + N], task.u_lower - task.u_ff[t : t + N], task.u_upper - task.u_ff[t : t + N]
        )
        u = np.clip(task.u_ff[t] + plan.U[0], task.u_lower, task.u_upper)
        x = task.plant.step(x, u[None], t * task.plant.params.dt_s)
        X.append(x[0])
        U.append(u)
    return np.array(X), np.array(U)


def test_the_closed_loop_equals_a_direct_loop_over_the_plant(task, flights):
    X, *_ = flights
    theta = task.theta_nominal
    batch = task.closed_loop(theta, [X[0, 0], X[1, 0]], mode="none")
    steps = 25
    for r, flight in enumerate(batch.flights):
        Xd, Ud = direct_closed_loop(task, theta, X[r, 0], steps)
        np.testing.assert_allclose(flight.X[: steps + 1], Xd, atol=1e-6)
        np.testing.assert_allclose(flight.U[:steps], Ud, atol=1e-6)
        np.testing.assert_allclose(flight.E, flight.X - flight.R, atol=0)
        np.testing.assert_allclose(flight.dU, flight.U - task.u_ff[: flight.U.shape[0]], atol=0)
        assert np.all(flight.U >= task.u_lower - 1e-12) and np.all(flight.U <= task.u_upper + 1e-12)


@pytest.mark.parametrize("mode", ["preview", "dob"])
def test_a_disturbance_treatment_changes_the_flight_and_keeps_the_bounds(task, flights, mode):
    X, _, _, E, dU = flights
    theta = task.theta_nominal
    w_bar = (E[:, 1:] - task.model.predict(theta, E, dU)).mean(axis=0)
    plain = task.closed_loop(theta, [X[0, 0]], mode="none").flights[0]
    treated = task.closed_loop(theta, [X[0, 0]], mode=mode, w_bar=w_bar).flights[0]
    assert np.abs(treated.U - plain.U).max() > 1e-6
    assert np.all(treated.U >= task.u_lower - 1e-12) and np.all(treated.U <= task.u_upper + 1e-12)
    # the tracking error is smaller with the wind estimate than without (the wind is the bias to cancel)
    assert np.sqrt(np.mean(treated.E[:, :3] ** 2)) < np.sqrt(np.mean(plain.E[:, :3] ** 2))


def test_a_wind_condition_flies_a_different_wind_and_random_phases_span_the_circle(task):
    scaled = WindCondition("wind-2", wind_scale=2.0).apply(task.plant, 2)
    np.testing.assert_allclose(scaled.wind.force(3.0), 2.0 * task.plant.wind.force(3.0))
    assert scaled.measurement_noise_std == task.plant.measurement_noise_std
    phased = WindCondition("phase", random_phase=True, seed=1).apply(task.plant, 400)
    phases = np.asarray(phased.wind.phase_rad)
    assert phases.shape[0] == 400 and phases.min() >= 0.0 and phases.max() < 2 * np.pi
    assert phases.max() > 1.9 * np.pi and phases.min() < 0.1 * np.pi  # uniform on [0, 2π), not on [0, 1)


def test_the_plant_divides_force_by_its_mass():
    """Level attitude and thrust m·g: zero vertical acceleration for any mass, the only hover."""
    for mass in (0.5, 2.0):
        params = QuadrotorParams(mass_kg=mass, drag_linear_n_s_m=0.0, drag_quadratic_n_s2_m2=0.0)
        plant = QuadrotorPlant(params, Wind(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)))
        hover = np.array([[0.0, 0.0, mass * params.gravity_m_s2]])
        derivative = plant.derivative(np.zeros((1, 8)), hover, 0.0)
        np.testing.assert_allclose(derivative, 0.0, atol=1e-12)
        lifted = plant.derivative(np.zeros((1, 8)), 2 * hover, 0.0)
        np.testing.assert_allclose(lifted[0, 5], params.gravity_m_s2, rtol=1e-12)  # (2mg − mg)/m


def test_collect_starts_around_the_reference_and_flies_the_policy_it_is_given(task):
    rng = np.random.default_rng(0)
    X, U, R = task.collect(rng, 64)
    spread = X[:, 0] - task.r[0]
    assert abs(spread[:, :3].mean()) < 3 * task.initial_std[:3].max() / 8  # centred on the reference's start
    assert np.all(U >= task.u_lower - 1e-12) and np.all(U <= task.u_upper + 1e-12)
    other = task.theta_nominal * 1.3
    X2, _, _ = task.collect(np.random.default_rng(0), 64, policy_theta=other)
    assert np.abs(X2 - X).max() > 1e-6  # another θ's LQR flies other flights from the same draws


def test_the_fast_path_returns_the_model_rollout_of_its_plan_and_reports_no_solver_work():
    rng = np.random.default_rng(2)
    A = np.array([[1.0, 0.1], [0.0, 0.95]])
    B = np.array([[0.0], [0.1]])
    cost = QuadraticCost(np.eye(2), 0.5 * np.eye(1), 2 * np.eye(2))
    mpc = LinearMPC(A, B, cost, 6, with_bounds=True, fast_path=True, active_set=True)
    x0, w = np.array([1.0, -0.5]), 0.05 * rng.normal(size=(6, 2))
    for bound, status in ((10.0, UNCONSTRAINED), (0.15, ACTIVE_SET)):  # then a plan where a bound binds
        lo, hi = -bound * np.ones((6, 1)), bound * np.ones((6, 1))
        sol = mpc.solve(x0, w, lo, hi)
        X = rollout(A, B, x0[None], sol.U[None], w[None])[0]
        np.testing.assert_allclose(sol.X, X, atol=1e-12)
        assert sol.status == status and sol.iterations == 0 and sol.solve_time_s == 0.0
        assert np.all(sol.U >= lo - 1e-12) and np.all(sol.U <= hi + 1e-12)
        qp = mpc.solve_qp(x0, w, lo, hi)
        np.testing.assert_allclose(sol.U, qp.U, atol=1e-6)
    assert np.any(np.isclose(np.abs(sol.U), 0.15))  # the bound was active
