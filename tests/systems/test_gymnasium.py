"""The gymnasium kind (spc_cli/systems/gymnasium_env.py): the environment's own dynamics as the plant, its prior a
central-difference linearization checked against the pendulum's equations, least squares on the environment's data
recovering it, the action space clipping the recorded inputs, MuJoCo's (qpos, qvel) state, and every bad input one
line naming its field."""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd
import pytest
import yaml

from spc_cli.config import parse_config
from spc_cli.errors import ConfigError
from spc_cli.sysid import least_squares
from spc_cli.systems import build_task
from spc_cli.systems.gymnasium_env import environment
from tests.support.cli import assert_user_error, invoke
from tests.support.common import ROOT

pytest.importorskip("gymnasium")

from tests.support.gym_envs import UNBOUNDED_PENDULUM  # noqa: E402 (it registers an environment: gymnasium first)

SMOKE_GYM = ROOT / "configs" / "smoke-gym.yaml"


def raw_config(**system) -> dict:
    raw = yaml.safe_load(SMOKE_GYM.read_text())
    raw["system"].update(system)
    return raw


def pendulum_linearization(g: float, m: float = 1.0, l: float = 1.0, dt: float = 0.05):
    """A, B of gymnasium's pendulum at upright (θ = 0) by hand: θ̈ = 3g/(2l) sin θ + 3/(m l²) u, semi-implicit Euler
    (θ̇⁺ = θ̇ + dt θ̈, θ⁺ = θ + dt θ̇⁺), so A = [[1 + a dt², dt], [a dt, 1]], B = [[b dt²], [b dt]]."""
    a, b = 3.0 * g / (2.0 * l), 3.0 / (m * l**2)
    return np.array([[1.0 + a * dt**2, dt], [a * dt, 1.0]]), np.array([[b * dt**2], [b * dt]])


@pytest.mark.parametrize("g", [10.0, 9.81])
def test_the_pendulums_prior_is_the_analytic_linearization_of_its_equations(g):
    cfg = parse_config(raw_config(make_kwargs={"g": g}))
    theta, model = cfg.system_kind.prior(cfg.system, "<test>")
    A, B = model.matrices(theta)
    A_true, B_true = pendulum_linearization(g)
    np.testing.assert_allclose(A, A_true, rtol=0, atol=1e-6)
    np.testing.assert_allclose(B, B_true, rtol=0, atol=1e-6)
    assert environment(cfg.system).linearization.error_estimate < 1e-6


def test_a_relative_prior_error_perturbs_the_prior_by_its_seed():
    exact = parse_config(raw_config())
    poor = parse_config(raw_config(prior_error=0.2, prior_seed=3))
    theta0, _ = exact.system_kind.prior(exact.system, "<test>")
    theta1, _ = poor.system_kind.prior(poor.system, "<test>")
    eps = np.random.default_rng(3).standard_normal(theta0.size)
    np.testing.assert_allclose(theta1, theta0 * (1 + 0.2 * eps), rtol=1e-15)


def _tpc_error(amplitude: float) -> tuple[float, float]:
    """(max |θ_TPC − θ_lin| on noise-free pendulum data whose initial spread and excitation are ``amplitude``, the
    largest |angle| in those data)."""
    raw = raw_config(initial_std=amplitude, process_noise_std=0.0)
    raw["data"]["policy"] = {"excitation_std": amplitude}
    cfg = parse_config(raw)
    task = build_task(cfg)
    X, U, R = task.collect(np.random.default_rng(0), 40)
    E, dU = task.model_coordinates(X, U, R)
    fit = least_squares(task.model, E, dU)
    error = float(np.max(np.abs(fit.theta - environment(cfg.system).linearization_theta)))
    return error, float(np.abs(E[..., 0]).max())


def test_least_squares_on_the_environments_noise_free_data_recovers_its_linearization():
    """The pendulum's only nonlinearity within its limits is sin θ − θ, at most |θ|³/6 in size: the linear model's
    residual in the velocity row is a dt (sin θ − θ) (a = 3g/(2l)), whose least-squares image on the coefficients is
    at most a dt Θ²/6 for data of largest angle Θ (the regression of θ³ on θ is a weighted mean of θ², and the
    angle row is dt times the velocity row). So the error is within that bound and falls as Θ²."""
    a_dt = 1.5 * 10.0 * 0.05
    err_big, amp_big = _tpc_error(0.1)
    err_small, amp_small = _tpc_error(0.05)
    assert err_big <= a_dt * amp_big**2 / 6.0 and err_small <= a_dt * amp_small**2 / 6.0
    assert 0.7 < (err_big / err_small) / (amp_big / amp_small) ** 2 < 1.4  # second order in the data's amplitude


def test_inputs_outside_the_action_space_are_clipped_in_the_recorded_data():
    raw = raw_config(process_noise_std=0.0)
    raw["data"]["policy"] = {"excitation_std": 5.0}
    task = build_task(parse_config(raw))
    X, U, _ = task.collect(np.random.default_rng(1), 6)
    assert np.abs(U).max() == pytest.approx(2.0)  # Pendulum-v1's max torque, reached: the excitation was clipped
    assert (np.abs(U) == 2.0).mean() > 0.2
    env = environment(parse_config(raw).system)
    x_next = np.array(
        [env.env_step(env.x_star + X[0, t], env.u_star + U[0, t]) - env.x_star for t in range(U.shape[1])]
    )
    np.testing.assert_array_equal(X[0, 1:], x_next)  # the recorded input is what the plant received


def test_mujocos_state_is_qpos_then_qvel_and_its_linearization_predicts_a_small_step():
    pytest.importorskip("mujoco")
    cfg = parse_config(raw_config(env="InvertedPendulum-v5", initial_std=0.01, structure="linearization"))
    env = environment(cfg.system)
    assert (env.state_dim, env.input_dim) == (4, 1)
    lin = env.linearization
    assert np.all(lin.A[:, 0] == np.eye(4)[:, 0])  # the cart's position enters nothing but itself
    assert env.model.n_params < 4 * 4 + 4  # linearization: its structural zeros are not parameters
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1e-4):
        dx, du = scale * rng.standard_normal(4), scale * rng.standard_normal(1)
        predicted = lin.A @ dx + lin.B @ du
        moved = env.env_step(env.x_star + dx, env.u_star + du) - env.x_star
        assert np.max(np.abs(moved - predicted)) < 100 * scale**2  # a first-order model of the step


def mujoco_cartpole():
    pytest.importorskip("mujoco")
    return environment(parse_config(raw_config(env="InvertedPendulum-v5", initial_std=0.01)).system)


def rowwise_steps(env, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The environment's own ``step``, one row after another (deviation coordinates, inputs clipped)."""
    return np.array([env.env_step(env.x_star + xr, env.u_star + ur) - env.x_star for xr, ur in zip(x, u, strict=True)])


def test_mujocos_batched_step_is_the_environments_step_bit_for_bit_inputs_clipped():
    env = mujoco_cartpole()
    assert env.batch is not None  # InvertedPendulum-v5 passes the check, so flights use it
    rng = np.random.default_rng(3)
    x = 0.05 * rng.standard_normal((50, 4))
    u = 4.0 * rng.standard_normal((50, 1))  # a third of them beyond the action space [-3, 3]
    assert np.mean(np.abs(u) > 3.0) > 0.2
    np.testing.assert_array_equal(env.step(x, u, 0, np.zeros_like(x)), rowwise_steps(env, x, u))


def test_mujocos_batched_step_of_a_row_does_not_depend_on_the_other_rows():
    env = mujoco_cartpole()
    rng = np.random.default_rng(4)
    x = 2.0 * rng.standard_normal((40, 4))  # far enough out that joint limits are active on some rows
    u = 3.0 * rng.standard_normal((40, 1))
    noise = np.zeros_like(x)
    whole = env.step(x, u, 0, noise)
    order = rng.permutation(40)
    np.testing.assert_array_equal(env.step(x[order], u[order], 0, noise), whole[order])
    alone = np.concatenate([env.step(x[r : r + 1], u[r : r + 1], 0, noise[:1]) for r in range(40)])
    np.testing.assert_array_equal(alone, whole)


def test_classic_control_has_no_batched_step_and_is_stepped_row_by_row():
    env = environment(parse_config(raw_config()).system)  # Pendulum-v1
    assert env.batch is None
    rng = np.random.default_rng(5)
    x, u = 0.1 * rng.standard_normal((5, 2)), rng.standard_normal((5, 1))
    np.testing.assert_array_equal(env.step(x, u, 0, np.zeros_like(x)), rowwise_steps(env, x, u))


@pytest.mark.parametrize(
    "system, field",
    [
        ({"env": "NoSuchEnv-v0"}, "system.env"),
        ({"env": "no_such_module:NoSuchEnv-v0"}, "system.env"),
        ({"env": "CartPole-v1"}, "system.env"),
        ({"equilibrium": {"state": [0.0], "input": [0.0]}}, "system.equilibrium.state"),
        ({"equilibrium": {"state": [0.5, 0.0], "input": [0.0]}}, "system.equilibrium"),
        ({"process_noise_std": -0.1}, "system.process_noise_std"),
        ({"structure": "diagonal"}, "system.structure"),
        ({"initial_std": [0.1, 0.1, 0.1]}, "system.initial_std"),
        ({"env": "MountainCarContinuous-v0"}, "system.equilibrium"),
    ],
    ids=[
        "unknown-id",
        "unimportable-module",
        "discrete",
        "equilibrium-length",
        "not-a-rest-point",
        "negative-noise",
        "structure",
        "initial-std-length",
        "no-known-equilibrium",
    ],
)
def test_bad_gymnasium_input_is_one_line_naming_the_field_and_writes_nothing(tmp_path, system, field):
    with pytest.raises(ConfigError, match=f": {field}: "):
        parse_config(raw_config(**system))
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw_config(**system)))
    result = invoke("run", "--config", path, "--data-root", tmp_path / "d", "--out", tmp_path / "r", "-q")
    assert_user_error(result, field)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]  # nothing written


@pytest.mark.end_to_end
def test_the_pendulum_runs_the_whole_cli(tmp_path):
    result = invoke(
        "run", "--config", SMOKE_GYM, "--data-root", tmp_path / "d", "--out", tmp_path / "r", "-q", "--no-figures"
    )
    assert result.exit_code == 0, result.stderr
    results = (tmp_path / "r" / "results.md").read_text()
    assert "| nominal (physics prior)† |" in results and "| TPC |" in results
    assert "central-difference linearization of Pendulum-v1" in (tmp_path / "r" / "details.md").read_text()


UNBOUNDED = {"env": UNBOUNDED_PENDULUM, "equilibrium": {"state": [0.0, 0.0], "input": [0.0]}}


def test_an_unbounded_action_space_gives_unbounded_inputs_none_clipped():
    env = environment(parse_config(raw_config(**UNBOUNDED)).system)
    lower, upper = env.input_bounds
    assert np.all(np.isneginf(lower)) and np.all(np.isposinf(upper))
    x_next = env.step(np.zeros((1, 2)), np.array([[50.0]]), 0, np.zeros((1, 2)))  # 25× Pendulum-v1's torque limit
    a, b = pendulum_linearization(10.0)  # from upright at rest, one step is exactly B u (sin 0 = 0)
    np.testing.assert_allclose(x_next[0], (b * 50.0).ravel(), rtol=1e-12)


@pytest.mark.end_to_end
def test_an_unbounded_action_space_runs_the_whole_cli_and_says_the_inputs_are_unbounded(tmp_path):
    overrides = [f"system.env={UNBOUNDED_PENDULUM}", "system.equilibrium={state: [0.0, 0.0], input: [0.0]}"]
    sets = [arg for item in overrides for arg in ("--set", item)]
    result = invoke(
        "run", "--config", SMOKE_GYM, "--data-root", tmp_path / "d", "--out", tmp_path / "r", "-q", "--no-figures",
        *sets,
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    details = (tmp_path / "r" / "details.md").read_text()
    assert "the action space is unbounded (no input is clipped)" in details and "-inf" not in details
    assert "MPC (horizon 5, no input bounds)" in details and "≤ inf" not in details


def test_without_the_extra_a_gymnasium_config_is_one_line_naming_the_extra(monkeypatch):
    import spc_cli.systems.gymnasium_env as kind

    monkeypatch.setattr(kind, "_ENVIRONMENTS", {})
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # import gymnasium raises ImportError
    with pytest.raises(ConfigError, match=r"system.kind: gymnasium needs the optional extra gym: pip install"):
        parse_config(raw_config())


def test_the_readmes_inverted_pendulum_equilibrium_is_the_one_the_kind_knows():
    text = (ROOT / "README.md").read_text()
    block = text[text.index("## On Gymnasium environments") :].split("```yaml\n", 1)[1].split("```", 1)[0]
    system = yaml.safe_load(block)["system"]
    cfg = parse_config(raw_config(**system))  # the README's block is a valid section
    known = environment(parse_config(raw_config(env="InvertedPendulum-v5")).system)
    np.testing.assert_allclose(environment(cfg.system).x_star, known.x_star, atol=1e-7)


def test_v_traced_every_kth_iterate_leaves_theta_and_the_final_v_as_traced_at_every_iterate(tmp_path):
    from spc_cli.api import run_stage, trace

    fast = ["refine.methods=[f-spc, plan-only]", "refine.lipschitz_ablation=false", "evaluate.methods=[tpc]"]
    work = tmp_path / "run"
    for stage in ("collect", "identify", "build-scenarios"):
        run_stage(stage, SMOKE_GYM, 0, workdir=work, overrides=fast)
    traces, thetas = {}, {}
    for every in (1, 4):
        cadence = [*fast, f"refine.deployment_trace_every={every}"]
        run_stage("refine", SMOKE_GYM, 0, workdir=work, force=True, overrides=cadence)
        traces[every] = trace(work, "plan-only")
        thetas[every] = np.load(work / "refine" / "plan-only" / "model.npz")["theta"]
    np.testing.assert_array_equal(thetas[4], thetas[1])
    V1, V4 = traces[1]["deployment_cost"].to_numpy(), traces[4]["deployment_cost"].to_numpy()
    K = V1.size - 1
    assert K >= 5 and np.isfinite(V1).all()
    rows = sorted({*range(0, K + 1, 4), K})
    np.testing.assert_array_equal(V4[rows], V1[rows])  # V at the traced rows and at the last, bit for bit
    assert np.isnan(np.delete(V4, rows)).all()


def test_the_plant_step_benchmark_steps_the_same_flights_as_gymnasiums_vector_api():
    pytest.importorskip("mujoco")
    from tests.support.bench_gym import GYM_ENVIRONMENTS, bench_gym_plant_steps, gym_section

    rows = bench_gym_plant_steps(SMOKE_GYM, flights=4, steps=30, repeats=1)  # asserts the same end states
    assert [r["variant"] for r in rows] == list(GYM_ENVIRONMENTS)
    text = "\n".join(gym_section(pd.DataFrame(rows)))
    assert all(f"| {env} |" in text for env in GYM_ENVIRONMENTS)
