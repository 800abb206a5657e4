"""The quadrotor's closed loop (spc_cli/systems/quadrotor.py): under each disturbance treatment against the loop
written out step by step (also where its input bounds bind), the settings that reach it, the flights a stage
uses, the numbers of its windows, plant and fast path, and TPC under the paper's conditions."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config
from spc_cli.errors import SolverError
from spc_cli.lq import QuadraticCost, rollout
from spc_cli.mpc import ACTIVE_SET, UNCONSTRAINED, LinearMPC
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import QuadrotorParams, QuadrotorPlant, Wind, WindCondition
from tests.support.common import ROOT, SMOKE_QUAD

# ---- The quadrotor's closed loop under each disturbance treatment against the loop written out step by step,
# and the settings that reach it: the wind condition, the QP path, the solver-failure policy.
#
# The written-out loop: at each step the wind estimate over the window t..t+N (``preview``: W̄'s wind rows,
# held at its last row past the flight; ``dob``: the mean of the last ``dob_window`` one-step residuals of the
# model, minus its reference term), the references shifted to cancel it, the QP solved by Clarabel, the first
# input applied to the plant for one step.


@pytest.fixture(scope="module")
def task():
    return build_task(load_config(SMOKE_QUAD))


@pytest.fixture(scope="module")
def w_bar(task):
    X, U, R = task.collect(np.random.default_rng(4), 3)
    E, dU = task.model_coordinates(X, U, R)
    return (E[:, 1:] - task.model.predict(task.theta_nominal, E, dU)).mean(axis=0)


def written_out_loop(task, theta, x0, mode, w_bar):
    A, B = task.model.matrices(theta)
    N, T = task.mpc_horizon, task.horizon
    drift = task.model.drift(A, B, T + N)
    mpc = LinearMPC(A, B, task.cost, N, with_bounds=True, fast_path=False)
    padded = np.zeros((task.r.shape[0], 8))
    if mode != "dob":
        rows = list(task.disturbance_rows_of(mode))
        padded[:T, rows] = w_bar[:, rows]
        padded[T:, rows] = w_bar[T - 1, rows]  # past the flight: the last row held
    x, X, U, residuals, previous = x0[None], [x0], [], [], None
    for t in range(T):
        e = x - task.r[t]
        if mode == "dob":
            if previous is not None:
                e_prev, du_prev = previous
                residuals.append(e - e_prev @ A.T - du_prev @ B.T - drift[t - 1])
            estimate = np.mean(residuals[-task.dob_window :], axis=0) if residuals else np.zeros((1, 8))
            window = np.repeat(estimate[:, None], N + 1, axis=1)
        else:
            window = padded[None, t : t + N + 1]
        r_w, u_ff_w, preview = task.shifted_references(A, B, window, t)
        plan = mpc.solve_qp(x[0] - r_w[0, 0], preview[0], task.u_lower - u_ff_w[0], task.u_upper - u_ff_w[0])
        u = np.clip(u_ff_w[0, 0] + plan.U[0], task.u_lower, task.u_upper)
        previous = (e, (u - task.u_ff[t])[None])
        x = task.plant.step(x, u[None], t * task.plant.params.dt_s)
        X.append(x[0])
        U.append(u)
    return np.array(X), np.array(U)


@pytest.mark.parametrize("mode", ["preview", "preview-full", "dob"])
def test_each_treatment_is_its_loop_written_out(task, w_bar, mode):
    theta = task.theta_nominal
    x0 = task.r[0] + np.array([0.05, -0.04, 0.02, 0.0, 0.01, 0.0, 0.0, 0.0])
    flight = task.closed_loop(theta, [x0], mode=mode, w_bar=w_bar).flights[0]
    X, U = written_out_loop(task, theta, x0, mode, w_bar)
    np.testing.assert_allclose(flight.X, X, atol=1e-6)
    np.testing.assert_allclose(flight.U, U, atol=1e-6)


def test_a_wind_condition_flies_its_wind(task):
    x0 = task.r[0].copy()
    doubled = dataclasses.replace(
        task,
        plant=dataclasses.replace(
            task.plant, wind=Wind(*(2.0 * f if k < 2 else f for k, f in enumerate(task.plant.wind.fields())))
        ),
    )
    under = task.closed_loop(task.theta_nominal, [x0], condition=WindCondition("wind-2", wind_scale=2.0))
    expected = doubled.closed_loop(task.theta_nominal, [x0])
    np.testing.assert_allclose(under.flights[0].X, expected.flights[0].X, atol=1e-12)
    nominal = task.closed_loop(task.theta_nominal, [x0])
    assert np.abs(nominal.flights[0].X - under.flights[0].X).max() > 1e-3


def test_the_statuses_say_which_path_solved_each_qp(task):
    x0 = [task.r[0], task.r[0] + 0.05]
    clarabel = dataclasses.replace(task, fast_path=False).closed_loop(task.theta_nominal, x0).statuses
    exact = dataclasses.replace(task, fast_path=True, exact_active_set=True).closed_loop(task.theta_nominal, x0)
    assert set(clarabel) == {"Solved"} and sum(clarabel.values()) == 2 * task.horizon
    assert set(exact.statuses) <= {UNCONSTRAINED, ACTIVE_SET} and sum(exact.statuses.values()) == 2 * task.horizon


def test_the_failure_policy_reaches_the_closed_loop(task, monkeypatch):
    solve_qp = LinearMPC.solve_qp
    calls = [0]

    def failing_at_the_third(self, *args):
        calls[0] += 1
        if calls[0] == 3:
            raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")
        return solve_qp(self, *args)

    monkeypatch.setattr(LinearMPC, "solve_qp", failing_at_the_third)
    slow = dataclasses.replace(task, fast_path=False)
    held = dataclasses.replace(slow, on_solver_failure="hold-last-input").closed_loop(task.theta_nominal, [task.r[0]])
    assert held.failures == [{"run": 0, "status": "MaxIterations", "step": 2}]
    np.testing.assert_array_equal(held.flights[0].U[2], held.flights[0].U[1])
    calls[0] = 0
    with pytest.raises(SolverError, match="at time step 2"):
        slow.closed_loop(task.theta_nominal, [task.r[0]])


# ---- The quadrotor's closed loop where its input bounds bind on both sides: far from the reference the tilt
# commands saturate, and the flight still equals the loop written out (above),
# with the exact active-set path reporting the steps it solved.


def far_start(tracking):
    return tracking.r[0] + np.array([1.5, -1.2, 0.6, 0.8, -0.8, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("mode", ["none", "preview"])
def test_saturated_flights_equal_the_written_out_loop(task, w_bar, mode):
    x0 = far_start(task)
    flight = task.closed_loop(task.theta_nominal, [x0], mode=mode, w_bar=w_bar).flights[0]
    at_lower = np.isclose(flight.U, task.u_lower, atol=1e-9).any(axis=0)
    at_upper = np.isclose(flight.U, task.u_upper, atol=1e-9).any(axis=0)
    assert at_lower[:2].any() and at_upper[:2].any()  # the tilt bounds bind, on both sides
    if mode == "none":
        X, U = written_out_none(task, x0)
    else:
        X, U = written_out_loop(task, task.theta_nominal, x0, mode, w_bar)
    np.testing.assert_allclose(flight.X, X, atol=1e-6)
    np.testing.assert_allclose(flight.U, U, atol=1e-6)


def written_out_none(tracking, x0):
    """Mode none: the nominal feedforward and reference, the model's reference term as the preview."""
    from spc_cli.mpc import LinearMPC

    A, B = tracking.model.matrices(tracking.theta_nominal)
    N, T = tracking.mpc_horizon, tracking.horizon
    drift = tracking.model.drift(A, B, T + N)
    mpc = LinearMPC(A, B, tracking.cost, N, with_bounds=True, fast_path=False)
    x, X, U = x0[None], [x0], []
    for t in range(T):
        lo, hi = tracking.u_lower - tracking.u_ff[t : t + N], tracking.u_upper - tracking.u_ff[t : t + N]
        plan = mpc.solve_qp(x[0] - tracking.r[t], drift[t : t + N], lo, hi)
        u = np.clip(tracking.u_ff[t] + plan.U[0], tracking.u_lower, tracking.u_upper)
        x = tracking.plant.step(x, u[None], t * tracking.plant.params.dt_s)
        X.append(x[0])
        U.append(u)
    return np.array(X), np.array(U)


def test_the_exact_active_set_path_solves_the_saturated_steps(task):
    exact = dataclasses.replace(task, fast_path=True, exact_active_set=True)
    batch = exact.closed_loop(task.theta_nominal, [far_start(task)])
    assert batch.statuses.get(ACTIVE_SET, 0) > 0 and "Solved" not in batch.statuses
    slow = task.closed_loop(task.theta_nominal, [far_start(task)])  # the smoke config: fast path, no active set
    np.testing.assert_allclose(batch.flights[0].X, slow.flights[0].X, atol=1e-6)


def test_collect_starts_level_at_the_references_first_attitude(task):
    X, _, _ = task.collect(np.random.default_rng(3), 8)
    assert np.all(task.initial_std[6:] == 0.0)
    np.testing.assert_array_equal(X[:, 0, 6:], np.broadcast_to(task.r[0, 6:], (8, 2)))


# ---- Quadrotor numbers the smoke runs did not check (issue 17, the survivors of make mutate): DiffCtrl's windows,
# the closed loop against a direct loop over the plant, the fast MPC path's plan, the plant's mass, collect.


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


# ---- Which quadrotor flights a stage uses: DiffCtrl's windows up to the flight's end, the closed-loop starts,
# and an evaluation condition that changes the wind and nothing else.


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


# ---- configs/quadrotor-paper.yaml: TPC's row lies in the paper's range on every seed.
#
# The values the paper leaves open (noise, split, tilt bound, Q) were chosen for TPC's numbers alone:
# its one-step prediction MSE within ×3 of the paper's 1.5e-3, its RMSE within ×1.5 of 0.199 m. This
# runs the stages for TPC only, on the config's 3 seeds, and checks both on each.


CONFIG = ROOT / "configs" / "quadrotor-paper.yaml"
PAPER_PRED_MSE, PAPER_RMSE = 1.5e-3, 0.199  # Table I, TPC's column
TPC_ONLY = [
    "--set",
    "refine.methods=[]",
    "--set",
    "refine.lipschitz_ablation=false",
    "--set",
    "refine.rounding_probe=false",
    "--set",
    "evaluate.methods=[tpc]",
]


def test_tpc_under_the_papers_conditions_is_within_the_papers_range_on_every_seed(tmp_path):
    runner = CliRunner()
    common = ["--config", str(CONFIG), "--seeds", "0,1,2", "--data-root", str(tmp_path), "-q", *TPC_ONLY]
    for stage in ("collect", "identify", "build-scenarios", "refine", "evaluate"):
        result = runner.invoke(app, [stage, *common])
        assert result.exit_code == 0, result.output
    from spc_cli.stages.provenance import experiment_folder

    sets = [item for flag, item in zip(TPC_ONLY[::2], TPC_ONLY[1::2], strict=True) if flag == "--set"]
    folder = experiment_folder(tmp_path, "quadrotor-paper", sets)  # a run with --set items has its own folder
    for seed in (0, 1, 2):
        metrics = json.loads((folder / f"seed-{seed}" / "evaluate" / "tpc" / "metrics.json").read_text())
        assert PAPER_PRED_MSE / 3 <= metrics["pred_mse"] <= PAPER_PRED_MSE * 3, (seed, metrics["pred_mse"])
        assert PAPER_RMSE / 1.5 <= metrics["rmse"] <= PAPER_RMSE * 1.5, (seed, metrics["rmse"])
