"""The quadrotor task: simulator physics, reference geometry, structured model, MPC bounds, smoke CLI."""

from __future__ import annotations

import copy
import json

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config, parse_config
from spc_cli.errors import ConfigError
from spc_cli.lq import QuadraticCost
from spc_cli.surrogates import ScenarioSet, spc_surrogate
from spc_cli.sysid import least_squares
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import (
    QuadrotorParams,
    QuadrotorPlant,
    Wind,
    nominal_theta,
    quadrotor_error_model,
)
from spc_cli.systems.references import ReferenceSpec, build_reference, feedforward_from_acceleration
from tests.support.common import SMOKE_QUAD, central_difference
from tests.support.reference_implementations import numpy_rk4_step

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


def test_reference_is_continuous_and_hits_its_waypoints():
    spec = ReferenceSpec(durations_s=(5.0, 6.0, 13.0))
    dt = 0.02
    ref = build_reference(spec, dt, 1300)
    # continuity of position and velocity: central differences match the analytic velocity/acceleration
    np.testing.assert_allclose((ref.position[2:] - ref.position[:-2]) / (2 * dt), ref.velocity[1:-1], atol=2e-3)
    np.testing.assert_allclose((ref.velocity[2:] - ref.velocity[:-2]) / (2 * dt), ref.acceleration[1:-1], atol=2e-2)
    arc = ref.phase == 0
    np.testing.assert_allclose(np.hypot(ref.position[arc, 0], ref.position[arc, 1] - 2.5), 2.5, atol=1e-12)
    descent = ref.phase == 1
    assert np.isclose(ref.position[descent, 2].min(), -2.5, atol=1e-4)
    eight = ref.phase == 2
    centre = ref.position[eight][0]
    assert np.isclose(np.abs(ref.position[eight, 0] - centre[0]).max(), 2.5, atol=1e-3)
    assert np.isclose(np.abs(ref.position[eight, 1] - centre[1]).max(), 1.25, atol=1e-3)
    assert np.allclose(ref.position[eight, 2], -2.5)
    assert np.allclose(ref.velocity[ref.phase == 3], 0.0)  # holds the last point after 24 s


def test_feedforward_inverts_the_full_rotation():
    rng = np.random.default_rng(0)
    acc = rng.normal(scale=3.0, size=(50, 3))
    roll, pitch, thrust = feedforward_from_acceleration(acc, 1.3)
    direction = np.stack([np.cos(roll) * np.sin(pitch), -np.sin(roll), np.cos(roll) * np.cos(pitch)], -1)
    np.testing.assert_allclose(thrust[:, None] * direction / 1.3 - [0, 0, 9.81], acc, atol=1e-12)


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
    md = (tmp_path / "rep" / "results.md").read_text()
    assert "Table I: ours" in md and "the paper's numbers" in md
    for fig in ("trajectories", "position_error", "surrogate_and_bound"):
        assert (tmp_path / "rep" / "figures" / f"{fig}.png").stat().st_size > 1000


@pytest.fixture
def raw_quad():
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
def test_bad_quadrotor_config_names_the_field(raw_quad, edit, field):
    cfg = copy.deepcopy(raw_quad)
    edit(cfg)
    with pytest.raises(ConfigError, match=rf"q\.yaml: {field}\b"):
        parse_config(cfg, "q.yaml")


def test_bad_quadrotor_config_through_the_cli_writes_nothing(tmp_path, raw_quad):
    raw_quad["system"]["wind"]["phase_rad"] = [0.0]
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(raw_quad))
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


def test_refine_can_start_from_the_physics_prior(tmp_path, raw_quad):
    raw_quad["refine"]["start"] = "nominal"
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(raw_quad))
    args = ["--config", str(path), "--seed", "0", "--workdir", str(tmp_path / "run"), "--quiet"]
    runner = CliRunner()
    for stage in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [stage, *args]).exit_code == 0
    result = runner.invoke(app, ["refine", *args, "--method", "plan-only", "--method", "cw-reg"])
    assert result.exit_code == 0, result.stderr
    nominal = build_task(parse_config(raw_quad)).theta_nominal
    for method in ("plan-only", "cw-reg"):
        trace = pd.read_parquet(tmp_path / "run" / "refine" / method / "trace.parquet")
        start = trace.loc[trace["iter"] == 0, [f"theta{k}" for k in range(16)]].to_numpy()[0]
        np.testing.assert_allclose(start, nominal, rtol=1e-12)  # θ_nominal lies in the committed Θ
