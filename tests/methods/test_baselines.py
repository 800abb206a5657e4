"""The baselines and references (spc_cli/methods/cw_reg.py, references.py, ceiling.py): CW-Reg at λ = 0, TPC
with and without the preview, the ceiling (argmin_Θ V) and what it needs, and their settings' refusals."""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config, parse_config
from spc_cli.errors import ConfigError
from spc_cli.optim import Box, OptimizerSettings, optimize
from spc_cli.stages.common import rng_stream
from spc_cli.surrogates import ScenarioSet, cw_reg_objective, plan_only_objective
from spc_cli.sysid import PredictionLoss, least_squares
from spc_cli.systems import build_task, full_linear_model
from tests.support.common import ROOT, SMOKE, SMOKE_QUAD, smoke_raw

# ---- CW-Reg at λ = 0, the preview ablation, and bad baseline settings.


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


# ---- The ceiling reference (argmin_Θ V).


@pytest.mark.parametrize("lag", [0.0, 0.6])
def test_the_ceiling_gradient_matches_central_differences(lag):
    # V(θ) through the true plant, with and without an actuator lag the model does not know
    raw = smoke_raw()
    raw["system"]["actuator_lag"] = lag
    task = build_task(parse_config(raw))
    X, U, _ = task.collect(np.random.default_rng(0), 6)
    theta = least_squares(task.model, X, U).theta
    rng = np.random.default_rng(1)
    w_bar = 0.02 * rng.normal(size=(task.horizon, 2))
    deploy = task.deployment_scenarios(rng_stream(0, "deploy"))
    for _ in range(3):
        v = rng.normal(size=theta.shape)
        v /= np.linalg.norm(v)
        h = 1e-5
        analytic = task.deployment_objective(theta, w_bar, deploy).gradient @ v
        fd = (
            task.deployment_objective(theta + h * v, w_bar, deploy).value
            - task.deployment_objective(theta - h * v, w_bar, deploy).value
        ) / (2 * h)
        assert abs(analytic - fd) < 1e-6 * abs(fd)
    # and its value is V as evaluate computes it
    np.testing.assert_allclose(
        task.deployment_objective(theta, w_bar, deploy).value, task.deployment_cost(theta, w_bar, deploy), rtol=1e-12
    )


@pytest.fixture
def smoke_reports(smoke_run):
    return pd.read_csv(smoke_run / "reports" / "smoke" / "per_seed.csv")


def test_the_ceiling_is_at_or_below_every_method_on_the_smoke_config(smoke_reports):
    V = smoke_reports[smoke_reports.metric == "deployment_cost"].pivot(index="seed", columns="method", values="value")
    methods = [m for m in V.columns if m != "ceiling"]
    assert "oracle" in methods and "f-spc" in methods and "f-spc@lipschitz" in methods
    for m in methods:
        assert np.all(V["ceiling"] <= V[m] * (1 + 1e-9)), m
    gap = smoke_reports[(smoke_reports.metric == "gap_closed") & (smoke_reports.method == "ceiling")]
    np.testing.assert_allclose(gap.value, 1.0)  # the reference closes its own gap


def test_a_ceiling_needs_a_truth(tmp_path):
    raw = yaml.safe_load((ROOT / "configs" / "smoke-quadrotor.yaml").read_text())
    raw["refine"]["methods"].append("ceiling")
    with pytest.raises(ConfigError, match="refine.methods"):
        parse_config(raw, "q.yaml")


def test_v_of_a_tracking_model_plans_with_its_reference_propagation_as_the_ceiling_does():
    # the smoke benchmark (its truth known) with its model taken around a moving reference: a tracking model
    import dataclasses

    from spc_cli.reference_propagation import ReferencePropagation

    task = build_task(parse_config(smoke_raw()))
    X, U, _ = task.collect(np.random.default_rng(0), 6)
    theta = least_squares(task.model, X, U).theta
    steps = np.arange(task.horizon + 1)[:, None]
    reference = ReferencePropagation(
        states=np.hstack([2.0 * np.sin(0.2 * steps), 1.0 * np.cos(0.3 * steps)]),
        inputs=np.full((task.horizon, 1), 0.5),
    )
    tracking = dataclasses.replace(task, model=dataclasses.replace(task.model, propagation=reference))
    w_bar = np.zeros((task.horizon, 2))
    deploy = task.deployment_scenarios(rng_stream(0, "deploy"))
    V = tracking.deployment_cost(theta, w_bar, deploy)
    # the ceiling's objective (its own Riccati solve, with W̄ + d(θ)) is the same V
    assert V == pytest.approx(tracking.deployment_objective(theta, w_bar, deploy).value, rel=1e-12)
    # the term is not negligible here: planning without it gives the regulation model's V, far from it
    assert abs(V - task.deployment_cost(theta, w_bar, deploy)) > 1e-2 * V
