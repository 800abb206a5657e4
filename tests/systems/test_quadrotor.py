"""The quadrotor kind (spc_cli/systems/quadrotor.py): simulator physics, the structured model and its prior,
identification on plant data, Θ, the settings that reach its plant and task and its checks, the controller
that knows the prior and never the plant, and the smoke config through the CLI."""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config, parse_config
from spc_cli.errors import ConfigError
from spc_cli.lq import QuadraticCost
from spc_cli.optim import resolve_box
from spc_cli.surrogates import ScenarioSet, spc_surrogate
from spc_cli.sysid import least_squares, residuals
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import (
    WIND_ROWS,
    QuadrotorParams,
    QuadrotorPlant,
    Wind,
    WindCondition,
    nominal_theta,
    quadrotor_error_model,
)
from spc_cli.systems.references import build_reference, feedforward_from_acceleration, tracking_feedforward
from tests.support.common import QUADROTOR, ROOT, SMOKE_QUAD, central_difference
from tests.support.reference_implementations import numpy_rk4_step

# ---- The quadrotor task: simulator physics, structured model, MPC bounds, smoke CLI.


ZERO = np.zeros(3)


def still_air(**kw) -> QuadrotorPlant:
    return QuadrotorPlant(QuadrotorParams(**kw), Wind(ZERO, ZERO, ZERO, ZERO))


def test_hover_with_trim_thrust_stays_put():
    plant = still_air()
    trim = np.array([[0.0, 0.0, plant.params.mass_kg * plant.params.gravity_m_s2]])
    X, _ = plant.simulate(np.zeros((1, 8)), lambda t, x: trim, 500)
    assert np.abs(X).max() < 1e-12


def test_constant_wind_gives_expected_acceleration():
    force = np.array([0.35, -0.15, 0.0])
    plant = QuadrotorPlant(
        QuadrotorParams(drag_linear_n_s_m=0.0, drag_quadratic_n_s2_m2=0.0), Wind(force, ZERO, ZERO, ZERO)
    )
    trim = np.array([[0.0, 0.0, plant.params.mass_kg * plant.params.gravity_m_s2]])
    steps = 100
    X, _ = plant.simulate(np.zeros((1, 8)), lambda t, x: trim, steps)
    t = steps * plant.params.dt_s
    acc = force / plant.params.mass_kg
    np.testing.assert_allclose(X[0, -1, 3:6], acc * t, atol=1e-12)
    np.testing.assert_allclose(X[0, -1, 0:3], 0.5 * acc * t**2, atol=1e-12)


def test_drag_opposes_motion_and_attitude_follows_its_lag():
    plant = still_air()
    trim = np.array([[0.0, 0.0, plant.params.mass_kg * plant.params.gravity_m_s2]])
    x0 = np.zeros((1, 8))
    x0[0, 3] = 2.0
    X, _ = plant.simulate(x0, lambda t, x: trim, 50)
    assert 0 < X[0, -1, 3] < 2.0
    cmd = np.array([[0.1, 0.0, 9.81]])
    X, _ = plant.simulate(np.zeros((1, 8)), lambda t, x: cmd, 1)
    lag = np.exp(-plant.params.dt_s / plant.params.attitude_lag_s)
    np.testing.assert_allclose(X[0, 1, 6], 0.1 * (1 - lag), rtol=1e-6)


@pytest.mark.parametrize("per_flight_phase", [False, True])
def test_compiled_plant_step_equals_numpy_rk4_of_the_derivative(per_flight_phase):
    # the benchmark's baseline: NumPy RK4 over QuadrotorPlant.derivative, the readable reference
    rng = np.random.default_rng(3)
    runs = 5
    phase = rng.uniform(0, 2 * np.pi, size=(runs, 3)) if per_flight_phase else np.array([0.0, 1.0, 0.0])
    wind = Wind(np.array([0.35, -0.15, 0.1]), np.array([0.2, 0.25, 0.05]), np.array([0.05, 0.08, 0.02]), phase)
    plant = QuadrotorPlant(QuadrotorParams(), wind)
    x = rng.normal(scale=[1, 1, 1, 0.5, 0.5, 0.5, 0.2, 0.2], size=(runs, 8))
    u = np.column_stack([rng.normal(scale=0.2, size=(runs, 2)), rng.uniform(5, 15, size=runs)])
    for t_s in (0.0, 3.7):
        np.testing.assert_allclose(plant.step(x, u, t_s), numpy_rk4_step(plant, x, u, t_s), rtol=1e-13, atol=1e-13)


def test_least_squares_recovers_structured_theta_from_noise_free_model_data():
    model = quadrotor_error_model()
    theta = nominal_theta(1.0, 0.15, 0.02) * (1 + 0.1 * np.random.default_rng(1).normal(size=16))
    A, B = model.matrices(theta)
    rng = np.random.default_rng(2)
    N, T = 4, 60
    U = rng.normal(size=(N, T, 3))
    X = np.empty((N, T + 1, 8))
    X[:, 0] = rng.normal(size=(N, 8))
    for t in range(T):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T
    np.testing.assert_allclose(least_squares(model, X, U).theta, theta, rtol=1e-9, atol=1e-12)


def test_structured_surrogate_gradient_matches_finite_differences():
    model = quadrotor_error_model()
    theta = nominal_theta(1.0, 0.15, 0.02)
    rng = np.random.default_rng(3)
    cost = QuadraticCost(np.diag([100, 100, 100, 4, 4, 4, 25, 25.0]), np.diag([11.1, 11.1, 0.04]), np.eye(8))
    scenarios = ScenarioSet(x0=0.1 * rng.normal(size=(3, 8)), W=0.01 * rng.normal(size=(3, 15, 8)) + 0.002)
    theta_emp = theta * (1 + 0.05 * rng.normal(size=16))
    analytic = spc_surrogate(model, theta, theta_emp, scenarios, cost).gradient
    numeric = central_difference(lambda th: spc_surrogate(model, th, theta_emp, scenarios, cost).value, theta, h=1e-7)
    assert np.linalg.norm(analytic - numeric) / np.linalg.norm(numeric) < 1e-6


def test_nominal_theta_is_admissible():
    lo, hi = quadrotor_error_model().admissible_range()
    theta = nominal_theta(1.0, 0.15, 0.02)
    assert np.all(theta >= lo) and np.all(theta <= hi)


def test_preview_change_of_coordinates_leaves_the_prediction_unchanged():
    # the preview moves the wind estimate into the feedforward; the model's prediction of the plant's
    # next state must not depend on that change of coordinates, except through the thrust's
    # linearization point: the model measures thrust along the reference's tilt (its vertical
    # share T cos φ cos ϑ), and the shifted reference tilts a little differently
    task = build_task(load_config(SMOKE_QUAD))
    A, B = task.model.matrices(task.theta_nominal)
    N = task.mpc_horizon
    p = task.plant.params
    d = task.model.drift(A, B, task.horizon + N)
    rng = np.random.default_rng(4)
    e = 0.05 * np.ones(8)
    du = np.array([0.01, -0.02, 0.3])
    vertical_rows = [2, 5]
    other_rows = [0, 1, 3, 4, 6, 7]
    for t in (0, 40, task.horizon - N):
        w = 0.003 * rng.normal(size=(2, N + 1, 8))  # two runs, each its own disturbance estimate
        r_w, u_w, preview = task.shifted_references(A, B, w, t)
        acc = task.reference.acceleration[t : t + N + 1]
        _, _, thrust = feedforward_from_acceleration(acc, p.mass_kg, gravity_m_s2=p.gravity_m_s2)
        spent = thrust - (acc[:, 2] + p.gravity_m_s2) * p.mass_kg  # T (1 − cos φ cos ϑ): thrust spent on tilting
        for run in range(2):
            _, _, thrust_w = feedforward_from_acceleration(
                acc, p.mass_kg, w[run, :, 3:6] / p.dt_s, gravity_m_s2=p.gravity_m_s2
            )
            spent_w = thrust_w - (acc[:, 2] - w[run, :, 5] / p.dt_s + p.gravity_m_s2) * p.mass_kg
            for k in (0, N - 1):
                plain = A @ e + B @ du + d[t + k] + w[run, k]  # next error in nominal coordinates
                e_w = e - (r_w[run, k] - task.r[t + k])
                du_w = du - (u_w[run, k] - task.u_ff[t + k])
                shifted = A @ e_w + B @ du_w + preview[run, k] + (r_w[run, k + 1] - task.r[t + k + 1])
                np.testing.assert_allclose(shifted[other_rows], plain[other_rows], atol=1e-12)
                moved = B[vertical_rows, 2] * (spent[k] - spent_w[k])
                np.testing.assert_allclose(shifted[vertical_rows] - plain[vertical_rows], moved, atol=1e-12)


def test_mpc_closed_loop_respects_the_plant_bounds():
    cfg = load_config(SMOKE_QUAD)
    task = build_task(cfg)
    theta = task.theta_nominal.copy()
    theta[9] *= 0.05  # a poor tilt gain makes the controller push against its bounds
    flight = task.closed_loop(theta, [task.r[0] + 0.5], mode="none").flights[0]
    lo, hi = cfg.input_bounds()
    assert np.all(flight.U >= lo - 1e-9) and np.all(flight.U <= hi + 1e-9)
    assert np.isclose(flight.U, lo, atol=1e-6).any() or np.isclose(flight.U, hi, atol=1e-6).any()
    batch = task.closed_loop(theta, [task.r[0] + 0.5], mode="none")
    assert batch.statuses.get("Solved", 0) > 0  # bound-active steps went to Clarabel
    assert set(batch.statuses) <= {"Solved", "Unconstrained"}


@pytest.mark.end_to_end
def test_smoke_quadrotor_runs_through_the_cli(tmp_path):
    result = CliRunner().invoke(
        app,
        [
            "run",
            "--config",
            str(SMOKE_QUAD),
            "--data-root",
            str(tmp_path / "data"),
            "--out",
            str(tmp_path / "rep"),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.stderr
    run = tmp_path / "data" / "smoke-quadrotor" / "seed-0"
    traj = pd.read_parquet(run / "collect" / "trajectories.parquet")
    assert {f"r{j}" for j in range(8)} <= set(traj.columns)
    lo, hi = load_config(SMOKE_QUAD).input_bounds()
    for method in ("tpc", "f-spc", "u-spc"):
        roll = pd.read_parquet(run / "evaluate" / method / "rollout.parquet")
        U = roll[["u0", "u1", "u2"]].dropna().to_numpy()
        assert np.all(U >= lo - 1e-9) and np.all(U <= hi + 1e-9)
        # the reported numbers, recomputed from the flown trajectories by their definitions
        metrics = json.loads((run / "evaluate" / method / "metrics.json").read_text())
        squared = sum((roll[f"x{j}"] - roll[f"r{j}"]) ** 2 for j in range(3))  # the position error ‖p − p_ref‖²
        np.testing.assert_allclose(metrics["rmse"], np.sqrt(squared.mean()), rtol=1e-12)
        assert roll["run"].nunique() == metrics["n_closed_loop_runs"]
        at_bound = np.isclose(U, lo, atol=1e-6) | np.isclose(U, hi, atol=1e-6)
        np.testing.assert_allclose(metrics["input_bound_active_fraction"], at_bound.mean(), rtol=1e-12)
    md = (tmp_path / "rep" / "details.md").read_text()
    assert "Table I: ours" in md and "the paper's numbers" in md
    for fig in ("trajectories", "position_error", "surrogate_and_bound"):
        assert (tmp_path / "rep" / "figures" / f"{fig}.png").stat().st_size > 1000


@pytest.fixture
def raw():
    """The smoke-quadrotor config as a dict to edit (in this module it replaces conftest's smoke config)."""
    return yaml.safe_load(SMOKE_QUAD.read_text())


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda c: c["system"].setdefault("reference", {}).update(durations_s=[1.0, 1.0, 2.0]), "system.reference"),
        (lambda c: c["system"]["wind"].update(mean_n=[0.35, -0.15]), "system.wind.mean_n"),
        (lambda c: c["data"].update(horizon=5000), "data.horizon"),
        (lambda c: c["system"].update(thrust_bounds_weight=[0.3, 0.9]), "system.thrust_bounds_weight"),
        (lambda c: c["evaluate"]["closed_loop"].update(horizon=100), "evaluate.closed_loop.horizon"),
        (lambda c: c["evaluate"].update(methods=["tpc", "oracle"]), "evaluate.methods"),
    ],
    ids=[
        "impossible-geometry",
        "wind-shape",
        "horizon-longer-than-flight",
        "qp-infeasible-bounds",
        "mpc-horizon",
        "no-oracle",
    ],
)
def test_bad_quadrotor_config_names_the_field(raw, edit, field):
    cfg = copy.deepcopy(raw)
    edit(cfg)
    with pytest.raises(ConfigError, match=rf"q\.yaml: {field}\b"):
        parse_config(cfg, "q.yaml")


def test_bad_quadrotor_config_through_the_cli_writes_nothing(tmp_path, raw):
    raw["system"]["wind"]["phase_rad"] = [0.0]
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = CliRunner().invoke(app, ["collect", "--config", str(path), "--workdir", str(tmp_path / "run")])
    assert result.exit_code == 2
    assert "system.wind.phase_rad" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "run").exists()


def test_metrics_name_the_qp_solver_and_count_the_exact_steps(tmp_path):
    import json

    import clarabel

    args = ["--config", str(SMOKE_QUAD), "--seed", "0", "--workdir", str(tmp_path / "run"), "--quiet"]
    runner = CliRunner()
    for stage in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [stage, *args]).exit_code == 0
    assert runner.invoke(app, ["evaluate", *args, "--method", "tpc"]).exit_code == 0
    metrics = json.loads((tmp_path / "run" / "evaluate" / "tpc" / "metrics.json").read_text())
    assert metrics["qp_solver"] == f"clarabel {clarabel.__version__}"
    assert metrics["unconstrained_steps"] == metrics["solver_statuses"].get("Unconstrained", 0) > 0
    assert metrics["qp_solves"] == sum(metrics["solver_statuses"].values())


def test_refine_can_start_from_the_physics_prior(tmp_path, raw):
    raw["refine"]["start"] = "nominal"
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(raw))
    args = ["--config", str(path), "--seed", "0", "--workdir", str(tmp_path / "run"), "--quiet"]
    runner = CliRunner()
    for stage in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [stage, *args]).exit_code == 0
    result = runner.invoke(app, ["refine", *args, "--method", "plan-only", "--method", "cw-reg"])
    assert result.exit_code == 0, result.stderr
    nominal = build_task(parse_config(raw)).theta_nominal
    for method in ("plan-only", "cw-reg"):
        trace = pd.read_parquet(tmp_path / "run" / "refine" / method / "trace.parquet")
        start = trace.loc[trace["iter"] == 0, [f"theta{k}" for k in range(16)]].to_numpy()[0]
        np.testing.assert_allclose(start, nominal, rtol=1e-12)  # θ_nominal lies in the committed Θ


# ---- The plant's numbers against independent computations: the prior is its own one-step response, simulate is
# repeated steps, and a wind condition scales only its wind.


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


# ---- The states the quadrotor's RMSE reads: its position.


def test_the_quadrotors_rmse_reads_its_position():
    task = build_task(load_config(ROOT / "configs" / "smoke-quadrotor.yaml"))
    assert [task.state_names[i] for i in task.tracked] == ["px", "py", "pz"]


# ---- The quadrotor's identification: the reference propagation term, plant data, Θ and the disturbance treatments.
#
# Every identification test fits data flown by the plant (``task.collect``: the nonlinear RK4
# simulator under the data policy), never data generated by the model itself.


CALM = {"mean_n": [0, 0, 0], "amplitude_n": [0, 0, 0], "frequency_hz": [0, 0, 0], "phase_rad": [0, 0, 0]}
LAG, GAIN = (12, 13), (14, 15)  # roll_lag, pitch_lag; roll_gain, pitch_gain


def quadrotor_raw(**system) -> dict:
    raw = yaml.safe_load(QUADROTOR.read_text())
    raw["system"].update(system)
    return raw


def plant_physics(task) -> np.ndarray:
    """The drag-free hover model of the plant itself (its true mass and lag: what identification should find)."""
    p = task.plant.params
    return nominal_theta(p.mass_kg, p.attitude_lag_s, p.dt_s, p.gravity_m_s2)


def plant_fit(raw: dict, flights: int = 3, seed: int = 0):
    """(task, θ_TPC, E, dU) from flights the plant flew under the data policy."""
    task = build_task(parse_config(raw))
    X, U, R = task.collect(np.random.default_rng(seed), flights)
    E, dU = task.model_coordinates(X, U, R)
    return task, least_squares(task.model, E, dU).theta, E, dU


@pytest.mark.parametrize("lag_s", [0.06, 0.15, 0.4])
def test_least_squares_recovers_the_attitude_lag_from_plant_data(lag_s):
    # noise-free, wind-free closed-loop flights: the attitude rows are a first-order lag, which the
    # model contains exactly (RK4 with 4 sub-steps is exp(-dt/τ) to ~1e-9), so LS must return it
    task, theta, _, _ = plant_fit(quadrotor_raw(wind=CALM, attitude_lag_s=lag_s))
    physics = np.exp(-task.plant.params.dt_s / lag_s)
    np.testing.assert_allclose(theta[list(LAG)], physics, atol=1e-4)
    np.testing.assert_allclose(theta[list(GAIN)], 1.0 - physics, atol=1e-4)


def test_the_model_without_the_term_is_biased_on_the_same_data():
    # the regression of the first build (no reference propagation term) on the same wind-free plant
    # data: the tilt-to-position and tilt-to-velocity gains come out far from the physics (the
    # term, left out, is absorbed into θ); with the term they are within a few percent
    task, theta, E, dU = plant_fit(quadrotor_raw(wind=CALM))
    without = least_squares(quadrotor_error_model(None), E, dU).theta
    tilt = [task.model.names.index(k) for k in ("pos_pitch_x", "pos_roll_y", "vel_pitch_x", "vel_roll_y")]
    assert np.min(np.abs(without[tilt] / plant_physics(task)[tilt] - 1)) > 0.2
    assert np.max(np.abs(theta[tilt] / plant_physics(task)[tilt] - 1)) < 0.05


def test_translational_gains_are_within_the_hover_linearization_error():
    # wind-free plant data with drag. The hover model leaves out the tilt nonlinearity: the thrust
    # acts along R e3 = [cos φ sin ϑ, −sin φ, cos φ cos ϑ], not [ϑ, −φ, 1]; over the reference's
    # tilts the relative size of what is left out is at most 1 − cos(tilt_max) (the vertical share;
    # sin ϑ/ϑ and tan ϑ/ϑ − 1 are smaller or equal at these tilts). Drag only enters the damping.
    task, theta, _, _ = plant_fit(quadrotor_raw(wind=CALM))
    tilt_max = float(np.abs(task.r[:, 6:8]).max())
    tolerance = 1.0 - np.cos(tilt_max)
    names = task.model.names
    for name in ("vel_pitch_x", "vel_roll_y", "vel_thrust_z", "pos_pitch_x", "pos_roll_y", "pos_thrust_z"):
        k = names.index(name)
        physics = plant_physics(task)
        assert abs(theta[k] / physics[k] - 1) < tolerance, (name, theta[k], physics[k])


def test_the_propagation_term_vanishes_at_the_prior_on_a_drag_free_calm_plant():
    raw = quadrotor_raw(wind=CALM, drag_linear_n_s_m=0.0, drag_quadratic_n_s2_m2=0.0)
    del raw["system"]["prior"]  # the prior is the plant here (the prior's tests below: a mismatched one)
    task = build_task(parse_config(raw))
    T, dt, g = task.horizon, task.plant.params.dt_s, task.plant.params.gravity_m_s2
    A, B = task.model.matrices(task.theta_nominal)
    d = task.model.drift(A, B, T)
    # the attitude rows: the feedforward inverts the prior's lag, so the prior propagates them exactly
    assert np.abs(d[:, 6:8]).max() < 1e-12
    # the translational rows: what the hover model's zero-order hold leaves out, from the reference
    # alone: the acceleration's change within a step (½dt²·|jerk|) and the tilt nonlinearity
    # (dt·|g·tilt − a| horizontally; the thrust's vertical share is exact by construction)
    acc = task.reference.acceleration[: T + 1]
    jerk = np.abs(np.diff(acc, axis=0)).max(axis=0) / dt
    tilt = task.r[:T, 6:8]
    nonlinear = np.abs(np.stack([g * tilt[:, 1] - acc[:T, 0], -g * tilt[:, 0] - acc[:T, 1]], -1)).max(axis=0)
    bound_v = 1.5 * (0.5 * dt**2 * jerk + dt * np.append(nonlinear * (1 + np.abs(acc[:, 2]).max() / g), 0.0))
    assert np.all(np.abs(d[:, 3:6]).max(axis=0) <= bound_v), (np.abs(d[:, 3:6]).max(axis=0), bound_v)
    assert np.all(np.abs(d[:, 0:3]).max(axis=0) <= dt * bound_v)
    # and the plant itself, flying the feedforward from the reference's start, follows the attitude reference
    X, _ = task.plant.simulate(task.r[:1].copy(), lambda t, x: task.u_ff[t][None], T)
    assert np.abs(X[0, :, 6:8] - task.r[: T + 1, 6:8]).max() < 1e-8


def test_residuals_carry_no_attitude_part_after_the_fix():
    # the attitude rows of W̄ were mostly the missing term; with it they are rounding
    _, theta, E, dU = plant_fit(quadrotor_raw())
    task = build_task(parse_config(quadrotor_raw()))
    W = residuals(task.model, theta, E, dU)
    assert np.abs(W.mean(axis=0)[:, 6:8]).max() < 1e-12
    assert np.abs(W.mean(axis=0)[:, 3:6]).max() > 1e-3  # the wind is still there


# -- Θ, the prior and the disturbance treatments ----------------------------------------------------


def test_the_committed_box_contains_the_physics_prior():
    cfg = load_config(QUADROTOR)
    task = build_task(cfg)
    lo, hi = resolve_box(cfg.refine.box, task.theta_nominal, *task.model.admissible_range())
    assert np.all((lo <= task.theta_nominal) & (task.theta_nominal <= hi))


def test_preview_uses_only_the_wind_rows():
    cfg = load_config(SMOKE_QUAD)
    task = build_task(cfg)
    X, U, R = task.collect(np.random.default_rng(0), 2)
    E, dU = task.model_coordinates(X, U, R)
    theta = least_squares(task.model, E, dU).theta
    cases = [x0 for x0 in X[:, 0]]
    n = len(task.state_names)
    other = [k for k in range(n) if k not in WIND_ROWS]
    assert tuple(task.disturbance_rows) == WIND_ROWS == (3, 4, 5)
    w_other = np.zeros((task.horizon, n))
    w_other[:, other] = 0.01  # a mean residual that lives only outside the wind rows
    plain = task.closed_loop(theta, cases, mode="none")
    preview = task.closed_loop(theta, cases, mode="preview", w_bar=w_other)
    full = task.closed_loop(theta, cases, mode="preview-full", w_bar=w_other)
    for a, b in zip(plain.flights, preview.flights, strict=True):
        np.testing.assert_allclose(a.X, b.X, atol=1e-10)  # +preview ignored every non-wind row
    assert max(np.abs(a.X - b.X).max() for a, b in zip(plain.flights, full.flights, strict=True)) > 1e-6
    w_wind = np.zeros((task.horizon, n))
    w_wind[:, list(WIND_ROWS)] = 0.01
    windy = task.closed_loop(theta, cases, mode="preview", w_bar=w_wind)
    assert max(np.abs(a.X - b.X).max() for a, b in zip(plain.flights, windy.flights, strict=True)) > 1e-6


# -- bad input: one line naming the field, exit 2, nothing written ---------------------------------


def _fails(tmp_path, raw, field):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=field):
        load_config(path)
    res = CliRunner().invoke(app, ["collect", "--config", str(path), "--seed", "0", "--workdir", str(tmp_path / "w")])
    assert res.exit_code == 2
    assert res.output.count("\n") <= 1 and "Traceback" not in res.output
    assert not (tmp_path / "w").exists()


def test_a_box_with_no_admissible_value_is_refused(tmp_path):
    raw = copy.deepcopy(yaml.safe_load(SMOKE_QUAD.read_text()))
    p = 16
    lower, upper = [-10.0] * p, [10.0] * p
    lower[6], upper[6] = 1.5, 2.0  # vel_damping_x: physically in [0, 1]
    raw["refine"]["box"] = {"lower": lower, "upper": upper}
    _fails(tmp_path, raw, r"refine\.box.*vel_damping_x")


def test_start_nominal_without_a_prior_is_refused(tmp_path):
    raw = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
    raw["refine"]["start"] = "nominal"
    _fails(tmp_path, raw, r"refine\.start")


def test_nominal_without_a_prior_is_refused(tmp_path):
    raw = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
    raw["evaluate"]["methods"] = ["tpc", "nominal"]
    _fails(tmp_path, raw, r"evaluate\.methods\.1")


def test_an_unknown_disturbance_suffix_is_refused(tmp_path):
    raw = yaml.safe_load(SMOKE_QUAD.read_text())
    raw["evaluate"]["methods"] = ["tpc", "tpc+wind"]
    _fails(tmp_path, raw, r"evaluate\.methods\.1.*\+preview")


# ---- The quadrotor's config reaches its plant and task, and its checks say what is wrong and how to fix it.
#
# Every physical constant and closed-loop setting is set to a value different from its default, so a
# setting that is dropped on the way (and falls back to the default) shows. The flyability checks are
# tested at their edge: a reference needing a tilt (or thrust) just inside the bound is accepted and
# just outside is refused, with the bound computed from the reference's own feedforward.


def test_every_setting_reaches_the_plant_and_the_task(raw):
    physics = dict(
        mass_kg=1.3,
        gravity_m_s2=9.7,
        drag_linear_n_s_m=0.17,
        drag_quadratic_n_s2_m2=0.041,
        attitude_lag_s=0.21,
        dt_s=0.025,
        rk4_substeps=3,
        measurement_noise_std=0.004,
    )
    raw["system"].update(physics)
    raw["system"]["wind"] = {"mean_n": [1, -2, 0], "amplitude_n": [0, 1, 0], "frequency_hz": [0, 1, 0],
                             "phase_rad": [0, 0, 0]}  # fmt: skip
    raw["data"]["horizon"] = 60
    raw["evaluate"]["closed_loop"].update(fast_path=True, exact_active_set=True, on_solver_failure="hold-last-input")
    raw["evaluate"]["dob_window"] = 7
    cfg = parse_config(raw, "q.yaml")
    task = build_task(cfg)
    p = task.plant.params
    got = dict(
        mass_kg=p.mass_kg,
        gravity_m_s2=p.gravity_m_s2,
        drag_linear_n_s_m=p.drag_linear_n_s_m,
        drag_quadratic_n_s2_m2=p.drag_quadratic_n_s2_m2,
        attitude_lag_s=p.attitude_lag_s,
        dt_s=p.dt_s,
        rk4_substeps=p.substeps,
        measurement_noise_std=task.plant.measurement_noise_std,
    )
    assert got == physics
    for field, value in zip(task.plant.wind.fields(), ([1, -2, 0], [0, 1, 0], [0, 1, 0], [0, 0, 0]), strict=True):
        assert field.dtype == np.float64  # integers in the YAML are forces in N, not integer arithmetic
        np.testing.assert_array_equal(field, value)
    assert (task.horizon, task.mpc_horizon, task.dob_window) == (60, 10, 7)
    # the physics prior of this plant (its gravity too), and the names the tables print
    np.testing.assert_array_equal(task.theta_nominal, nominal_theta(1.3, 0.21, 0.025, 9.7))
    assert task.input_names == ("roll_cmd", "pitch_cmd", "thrust") and len(task.state_names) == 8
    assert task.fast_path and task.exact_active_set and task.on_solver_failure == "hold-last-input"
    assert task.reference.position.shape[0] >= 60 + 10 + 1  # the flight plus the last plan's look-ahead
    # with no prior block the prior is the plant; the thrust bounds are multiples of its weight, the tilt ±tilt_max_rad
    weight = 1.3 * 9.7
    np.testing.assert_allclose(task.u_lower, [-0.5, -0.5, 0.3 * weight], rtol=1e-12)
    np.testing.assert_allclose(task.u_upper, [0.5, 0.5, 2.0 * weight], rtol=1e-12)


def test_fast_path_off_reaches_the_task(raw):
    raw["evaluate"]["closed_loop"].update(fast_path=False)
    assert not build_task(parse_config(raw, "q.yaml")).fast_path


def reference_feedforward(raw):
    """The smoke reference's feedforward over the flight, by the prior's (here: the plant's) mass and lag."""
    cfg = parse_config(raw, "q.yaml")
    s = cfg.system
    reference = build_reference(s.reference.spec(), s.dt_s, cfg.data.horizon + 1)
    lag = np.exp(-s.dt_s / s.attitude_lag_s)
    return tracking_feedforward(reference.acceleration, s.mass_kg, s.gravity_m_s2, lag).command, s, reference.phase


def test_a_reference_is_flyable_exactly_when_its_tilt_is_within_the_bound(raw):
    command, _, phase = reference_feedforward(raw)
    tilt = float(np.abs(command[:, :2]).max())
    worst = int(phase[np.abs(command[:, :2]).max(axis=1).argmax()])
    inside, outside = copy.deepcopy(raw), copy.deepcopy(raw)
    inside["system"]["tilt_max_rad"] = tilt * 1.001
    outside["system"]["tilt_max_rad"] = tilt * 0.999
    parse_config(inside, "q.yaml")
    with pytest.raises(ConfigError) as error:
        parse_config(outside, "q.yaml")
    name = ("arc", "S-descent", "figure-8")[worst]
    assert str(error.value) == (
        f'q.yaml: system.reference: got "the {name} (phase {worst + 1}) needs a tilt of {tilt:.3f} rad"; expected a '
        f"geometry and timing within system.tilt_max_rad = {tilt * 0.999} "
        f"(lengthen system.reference.durations_s[{worst}], or raise the bound)"
    )


def test_the_flyability_check_uses_the_prior_not_the_plant(raw):
    """The tilt a reference needs is the controller's feedforward: the prior's lag decides it, the plant's does not."""
    command, _, _ = reference_feedforward(raw)
    tilt = float(np.abs(command[:, :2]).max())
    raw["system"]["tilt_max_rad"] = tilt * 1.001
    raw["system"]["prior"] = {"attitude_lag_s": 0.15, "mass_kg": 1.0}  # the default plant's, stated
    slow_plant = copy.deepcopy(raw)
    slow_plant["system"]["attitude_lag_s"] = 0.6  # a slower plant: its own lag inversion would need more tilt
    parse_config(slow_plant, "q.yaml")
    slow_prior = copy.deepcopy(raw)
    slow_prior["system"]["prior"] = {"attitude_lag_s": 0.6}
    with pytest.raises(ConfigError, match="needs a tilt of"):
        parse_config(slow_prior, "q.yaml")


def test_a_reference_is_flyable_exactly_when_its_thrust_is_within_the_bounds(raw):
    command, s, phase = reference_feedforward(raw)
    weight = s.mass_kg * s.gravity_m_s2
    low, high = float(command[:, 2].min() / weight), float(command[:, 2].max() / weight)
    for bounds, flyable, worst in [
        ([low * 0.999, high * 1.001], True, None),
        ([low * 1.001, high * 1.001], False, int(phase[command[:, 2].argmin()])),
        ([low * 0.999, high * 0.999], False, int(phase[command[:, 2].argmax()])),
    ]:
        edited = copy.deepcopy(raw)
        edited["system"]["thrust_bounds_weight"] = bounds
        if flyable:
            parse_config(edited, "q.yaml")
            continue
        with pytest.raises(ConfigError) as error:
            parse_config(edited, "q.yaml")
        thrust = command[phase == worst, 2]
        name = ("arc", "S-descent", "figure-8")[worst]
        assert str(error.value) == (
            f"q.yaml: system.thrust_bounds_weight: got {bounds}; expected bounds containing the thrust "
            f"[{thrust.min():.2f}, {thrust.max():.2f}] N the {name} (phase {worst + 1}) needs, in units of the "
            f"prior's weight {weight:.3g} N (otherwise the QP is infeasible from the start)"
        )


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda c: c["system"]["wind"].update(phase_rad=[0.0, 1.0]),
            "system.wind.phase_rad: got [0.0, 1.0]; expected a list of 3 numbers (x, y, z)",
        ),
        (
            lambda c: c["system"].setdefault("reference", {}).update(durations_s=[4.0, 4.0]),
            "system.reference.durations_s: got [4.0, 4.0]; expected 3 durations (arc, descent, figure-8)",
        ),
        (
            lambda c: c["system"].update(thrust_bounds_weight=[1.0, 1.0]),
            "system.thrust_bounds_weight: got [1.0, 1.0]; expected [lower, upper] with lower < upper",
        ),
        (
            lambda c: c["system"].update(thrust_bounds_weight=[0.3, 2.0, 3.0]),
            "system.thrust_bounds_weight: got [0.3, 2.0, 3.0]; expected [lower, upper] with lower < upper",
        ),
        (
            lambda c: c["data"].update(horizon=2000),
            "data.horizon: got 2000; expected at most the flight's 1200 steps "
            "(sum of system.reference.durations_s / system.dt_s)",
        ),
        (
            lambda c: c["evaluate"]["closed_loop"].update(horizon=100),
            "evaluate.closed_loop.horizon: got 100; expected an MPC horizon shorter than the flight "
            "(data.horizon = 100)",
        ),
    ],
    ids=["wind-shape", "durations", "thrust-order", "thrust-length", "flight-length", "mpc-horizon"],
)
def test_each_check_names_the_file_the_field_the_value_and_the_fix(raw, edit, message):
    edit(raw)
    with pytest.raises(ConfigError) as error:
        parse_config(raw, "q.yaml")
    assert str(error.value) == f"q.yaml: {message}"


def test_the_admissible_range_holds_the_prior_and_excludes_each_couplings_sign_flip():
    model = quadrotor_error_model()
    lower, upper = model.admissible_range()
    prior = nominal_theta(1.0, 0.15, 0.02, 9.81)
    assert np.all(lower <= prior) and np.all(prior <= upper)
    for k, value in enumerate(prior):
        assert value != 0.0
        assert not lower[k] <= -value <= upper[k], model.names[k]  # a coupling of the wrong sign is not physics


def test_a_thrust_bound_of_zero_weight_is_named_not_divided_by(raw):
    raw["system"]["thrust_bounds_weight"] = [0.0, 0.5]  # a lower bound of 0 is allowed; this upper one is too low
    with pytest.raises(
        ConfigError, match=r"system\.thrust_bounds_weight: got \[0\.0, 0\.5\].* the prior's weight 9\.81 N"
    ):
        parse_config(raw, "q.yaml")


# ---- The quadrotor's controller knows the prior, never the plant.
#
# Every controller (the feedforward, the MPC with each disturbance treatment, its observer, the data
# policy) is fed the same observed states at the same times by a replaying plant. Changing the plant's
# true mass and lag must leave every input unchanged; changing the prior must change the feedforward.


PRIOR = {"mass_kg": 0.9, "attitude_lag_s": 0.12}  # the plant's are 1.0 kg and 0.15 s (the defaults)
STEPS = 30


@dataclass(frozen=True)
class ReplayPlant(QuadrotorPlant):
    """A plant that reports recorded states whatever the inputs: every controller sees the same observations."""

    recorded: np.ndarray | None = None  # (N, steps + 1, 8)

    def simulate(self, x0, policy, steps, rng=None, noise=None):
        X = self.recorded[:, : steps + 1].copy()
        U = np.stack([policy(t, X[:, t]) for t in range(steps)], axis=1)
        return X, U


def raw_config(plant_edit: dict | None = None, prior: dict | None = PRIOR) -> dict:
    raw = yaml.safe_load(SMOKE_QUAD.read_text())
    raw["data"]["horizon"] = STEPS
    raw["system"].update(plant_edit or {})
    if prior is not None:
        raw["system"]["prior"] = dict(prior)
    return raw


def replayed_task(raw: dict, recorded: np.ndarray):
    task = build_task(parse_config(raw, "q.yaml"))
    p = task.plant
    return replace(task, plant=ReplayPlant(p.params, p.wind, p.measurement_noise_std, recorded=recorded))


def controller_inputs(task, flights: int = 3) -> dict[str, np.ndarray]:
    """Every input the task's controllers give for the replayed observations."""
    theta = task.theta_nominal * (1 + 0.01 * np.cos(np.arange(task.theta_nominal.size)))  # an identified-like θ
    w_bar = 0.01 * np.sin(np.arange(task.horizon * 8, dtype=float)).reshape(task.horizon, 8)
    cases = list(task.plant.recorded[:flights, 0])
    inputs = {"feedforward": task.u_ff, "reference": task.r, "theta_nominal": task.theta_nominal}
    for mode in ("none", "preview", "preview-full", "dob"):
        batch = task.closed_loop(theta, cases, mode=mode, w_bar=w_bar)
        inputs[f"mpc {mode}"] = np.stack([f.U for f in batch.flights])
    inputs["data policy"] = task.collect(np.random.default_rng(3), flights)[1]
    inputs["data policy gain"] = task.baseline_gain()
    return inputs


@pytest.fixture(scope="module")
def recorded() -> np.ndarray:
    task = build_task(parse_config(raw_config(), "q.yaml"))
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((3, STEPS + 1, 8)) * np.array([0.1] * 3 + [0.1] * 3 + [0.02] * 2)
    return task.r[None, : STEPS + 1] + noise


def test_the_plants_true_mass_and_lag_change_no_controllers_input(recorded):
    base = controller_inputs(replayed_task(raw_config(), recorded))
    other = controller_inputs(replayed_task(raw_config({"mass_kg": 1.4, "attitude_lag_s": 0.3}), recorded))
    assert base.keys() == other.keys()
    for name in base:
        np.testing.assert_array_equal(base[name], other[name], err_msg=name)


def test_the_prior_changes_the_feedforward_and_the_nominal_model(recorded):
    base = controller_inputs(replayed_task(raw_config(), recorded))
    other = controller_inputs(replayed_task(raw_config(prior={"mass_kg": 1.1, "attitude_lag_s": 0.12}), recorded))
    lighter = np.abs(other["feedforward"][:, 2] / base["feedforward"][:, 2] - 1.1 / 0.9)
    assert lighter.max() < 1e-12  # the thrust feedforward scales with the prior's mass, exactly
    for name in ("theta_nominal", "mpc none", "data policy"):
        assert np.abs(base[name] - other[name]).max() > 1e-6, name


def test_a_prior_left_out_is_the_plants_and_a_stated_one_is_used():
    same = build_task(parse_config(raw_config(prior=None), "q.yaml"))
    np.testing.assert_array_equal(same.theta_nominal, nominal_theta(1.0, 0.15, 0.02, 9.81))
    told = build_task(parse_config(raw_config(), "q.yaml"))
    np.testing.assert_array_equal(told.theta_nominal, nominal_theta(0.9, 0.12, 0.02, 9.81))
    # the thrust bounds are in the prior's weight: the actuator's rating, which the controller knows
    np.testing.assert_allclose(told.u_lower[2], 0.3 * 0.9 * 9.81, rtol=1e-12)
    assert parse_config(raw_config(prior=None), "q.yaml").system.prior_is_the_plant
    assert not parse_config(raw_config(), "q.yaml").system.prior_is_the_plant


def attitude_propagation(task, theta) -> float:
    """max |d_t(θ)| over the flight in the attitude rows (the reference propagation term)."""
    A, B = task.model.matrices(theta)
    return float(np.abs(task.model.drift(A, B, task.horizon)[:, 6:8]).max())


def test_the_reference_attitudes_are_propagated_exactly_by_the_priors_own_model_only():
    plant_physics = nominal_theta(1.0, 0.15, 0.02, 9.81)  # the drag-free hover model of the true plant
    same = build_task(parse_config(raw_config(prior=None), "q.yaml"))
    assert attitude_propagation(same, same.theta_nominal) < 1e-12
    assert attitude_propagation(same, plant_physics) < 1e-12  # the prior is the plant here
    told = build_task(parse_config(raw_config(), "q.yaml"))
    assert attitude_propagation(told, told.theta_nominal) < 1e-12  # the feedforward inverts the prior's lag
    # ... which is not the plant's: the true lag does not follow the commanded attitudes
    assert attitude_propagation(told, plant_physics) > 1e-4


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda c: c["system"]["prior"].update(mass_kg=0.0), "system.prior.mass_kg"),
        (lambda c: c["system"]["prior"].update(attitude_lag_s=-0.1), "system.prior.attitude_lag_s"),
        (lambda c: c["system"].update(measurement_noise_std=-0.01), "system.measurement_noise_std"),
    ],
    ids=["mass", "lag", "noise"],
)
def test_a_bad_prior_or_noise_is_one_line_naming_the_field_exit_2_and_nothing_written(tmp_path, edit, field):
    raw = raw_config()
    edit(raw)
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(raw))
    before = sorted(tmp_path.rglob("*"))
    result = CliRunner().invoke(app, ["collect", "--config", str(path), "--data-root", str(tmp_path / "data")])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in result.output, result.output
    assert sorted(tmp_path.rglob("*")) == before


def test_a_prior_block_on_a_kind_without_one_is_refused(tmp_path):
    raw = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
    raw["system"]["prior"] = copy.deepcopy(PRIOR)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = CliRunner().invoke(app, ["collect", "--config", str(path), "--data-root", str(tmp_path / "data")])
    assert result.exit_code == 2
    assert result.output.strip() == (
        f"spc: error: {path}: system.prior: the linear kind has no prior block (kind: quadrotor has one); remove it"
    )
