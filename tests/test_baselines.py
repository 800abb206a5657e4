"""Baselines and ablations: DiffCtrl's KKT gradient, CW-Reg at λ = 0, the preview ablation, the observer."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config, parse_config
from spc_cli.diffctrl import DiffCtrlWindows
from spc_cli.errors import ConfigError
from spc_cli.lq import QuadraticCost
from spc_cli.optim import Box, OptimizerSettings, optimize
from spc_cli.surrogates import ScenarioSet, cw_reg_objective, plan_only_objective
from spc_cli.sysid import PredictionLoss, least_squares
from spc_cli.systems import build_task, full_linear_model
from spc_cli.systems.linear import ResidualObserver
from tests.support.common import SMOKE, SMOKE_QUAD


def small_windows(rng, n=3, m=2, N=6, S=4, bound=0.15):
    x0 = rng.normal(size=(S, n))
    W = 0.1 * rng.normal(size=(S, N, n))
    lower, upper = -bound * np.ones((S, N, m)), bound * np.ones((S, N, m))
    return DiffCtrlWindows(x0=x0, W=W, preview=0.05 * np.ones((S, N, n)), lower=lower, upper=upper)


@pytest.fixture
def diffctrl_problem(small_problem):
    A, B, cost, _ = small_problem
    model = full_linear_model(*B.shape)
    theta = np.concatenate([A.ravel(), B.ravel()])
    windows = small_windows(np.random.default_rng(11))
    params = np.concatenate([theta, np.log(np.diag(cost.Q)), np.log([0.3, 0.2])])
    task_cost = QuadraticCost(cost.Q, np.diag([0.3, 0.2]), cost.P)
    return model, params, theta, task_cost, windows


def test_cw_reg_with_zero_lambda_stays_at_tpc(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    rng = np.random.default_rng(5)
    X = np.empty((6, 11, 3))
    U = rng.normal(size=(6, 10, 2))
    X[:, 0] = rng.normal(size=(6, 3))
    for t in range(10):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + 0.05 * rng.normal(size=(6, 3))
    theta_tpc = least_squares(model, X, U).theta
    pred = PredictionLoss.from_data(model, X, U)
    scenarios = ScenarioSet(x0=X[:, 0], W=sc.W[:, :10].repeat(2, axis=0)[:6])
    scale_ctrl = plan_only_objective(model, theta_tpc, scenarios, cost).value

    def objective(lam):
        return lambda th, _e: cw_reg_objective(model, th, scenarios, cost, pred, lam, pred.value(theta_tpc), scale_ctrl)

    settings = OptimizerSettings(max_iterations=50)
    box = Box.around(theta_tpc, 0.2)
    res = optimize(objective(0.0), theta_tpc, theta_tpc, box, settings, np.random.default_rng(0))
    np.testing.assert_allclose(res.theta, theta_tpc, atol=1e-10)
    moved = optimize(objective(5.0), theta_tpc, theta_tpc, box, settings, np.random.default_rng(0))
    # the control term pulls θ away from θ_TPC, to a point where CW-Reg is lower than at θ_TPC
    assert np.linalg.norm(moved.theta - theta_tpc) > 1e-3 * np.linalg.norm(theta_tpc)
    assert objective(5.0)(moved.theta, None).value < objective(5.0)(theta_tpc, None).value - 1e-6


def test_tpc_plus_preview_differs_from_tpc_only_in_the_preview():
    cfg = load_config(SMOKE_QUAD)
    assert cfg.disturbance_mode("tpc") == "none" and cfg.disturbance_mode("tpc+preview") == "preview"
    task = build_task(cfg)
    theta = task.theta_nominal
    x0 = [task.r[0] + 0.05]
    plain = task.closed_loop(theta, x0, mode="none").flights[0]
    zero = task.closed_loop(theta, x0, mode="preview", w_bar=np.zeros((task.horizon, 8))).flights[0]
    np.testing.assert_allclose(zero.U, plain.U, atol=1e-10)  # a zero preview is exactly TPC's controller
    w_bar = np.zeros((task.horizon, 8))
    w_bar[:, 3] = 0.35 * task.plant.params.dt_s  # the steady wind's velocity increment per step
    shifted = task.closed_loop(theta, x0, mode="preview", w_bar=w_bar).flights[0]
    assert np.abs(shifted.U - plain.U).max() > 1e-3


def test_residual_observer_recovers_a_constant_disturbance(small_problem):
    A, B, _, _ = small_problem
    d = np.array([0.05, -0.02, 0.01])
    obs = ResidualObserver(A, B, window=5, runs=1, n=3)
    x = np.zeros((1, 3))
    rng = np.random.default_rng(0)
    for t in range(12):
        estimate = obs.update(t, x)
        u = rng.normal(size=(1, 2))
        obs.applied(u)
        x = x @ A.T + u @ B.T + d
    np.testing.assert_allclose(estimate[0], d, atol=1e-12)


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda c: c["refine"].update(cw_reg={"lambda": -1.0}), "refine.cw_reg.lambda"),
        (lambda c: c["cost"].update(Q=[1.0, 0.0]), "cost.Q"),
        (lambda c: c["evaluate"].update(methods=["tpc", "magic-spc"]), "evaluate.methods.1"),
        (lambda c: c["evaluate"].update(methods=["tpc", "f-spc+warp"]), "evaluate.methods.1"),
    ],
    ids=["negative-lambda", "diffctrl-indefinite-Q", "unknown-method", "unknown-variant"],
)
def test_bad_baseline_config_names_the_field(edit, field):
    raw = yaml.safe_load(SMOKE.read_text())
    edit(raw)
    with pytest.raises(ConfigError, match=rf"s\.yaml: {field}\b"):
        parse_config(copy.deepcopy(raw), "s.yaml")


def test_bad_baseline_config_through_the_cli_writes_nothing(tmp_path):
    raw = yaml.safe_load(SMOKE.read_text())
    raw["refine"]["cw_reg"] = {"lambda": -0.5}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = CliRunner().invoke(app, ["collect", "--config", str(path), "--workdir", str(tmp_path / "run")])
    assert result.exit_code == 2 and "refine.cw_reg.lambda" in result.stderr
    assert not (tmp_path / "run").exists()
