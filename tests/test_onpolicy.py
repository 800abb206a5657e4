"""On-policy θ_emp and the bounded regret surrogate (r-spc), with the iter-LS baseline."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config, parse_config
from spc_cli.errors import ConfigError
from spc_cli.surrogates import regret_objective
from spc_cli.systems import full_linear_model
from tests.support.common import SMOKE, central_difference

runner = CliRunner()


def test_regret_is_nonnegative_and_zero_at_theta_emp(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    rng = np.random.default_rng(8)
    at = regret_objective(model, theta_emp, theta_emp, sc, cost, theta_emp, rho=0.0)
    assert abs(at.value) < 1e-10 * max(1.0, at.self_cost)
    np.testing.assert_allclose(at.gradient, 0.0, atol=1e-8 * max(1.0, at.self_cost))
    for _ in range(20):
        theta = theta_emp + 0.05 * rng.normal(size=theta_emp.size)
        assert regret_objective(model, theta, theta_emp, sc, cost, theta_emp, rho=0.0).value >= -1e-10
    theta0 = theta_emp + 0.02
    prox = regret_objective(model, theta_emp, theta_emp, sc, cost, theta0, rho=3.0).value
    np.testing.assert_allclose(prox, 3.0 * np.sum((theta_emp - theta0) ** 2), rtol=1e-8)


def test_regret_gradient_matches_finite_differences(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    theta = theta_emp + 0.03 * np.random.default_rng(9).normal(size=theta_emp.size)
    theta0 = theta_emp - 0.01

    def value(th):
        return regret_objective(model, th, theta_emp, sc, cost, theta0, rho=0.7).value

    analytic = regret_objective(model, theta, theta_emp, sc, cost, theta0, rho=0.7).gradient
    numeric = central_difference(value, theta)
    assert np.linalg.norm(analytic - numeric) / np.linalg.norm(numeric) < 1e-6


def test_the_regret_near_theta_emp_is_its_quadratic_not_a_rounding_floor(small_problem):
    # F(·, θ_emp) is quadratic in U: near θ_emp the regret falls as h², down to steps where the difference of two
    # costs of size |F| would be all rounding (|F| ε ≈ 1e-14 |F|, far above h² at h = 1e-8)
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    theta_emp = np.concatenate([A.ravel(), B.ravel()])
    v = np.random.default_rng(10).normal(size=theta_emp.size)
    v /= np.linalg.norm(v)
    curvature = [
        regret_objective(model, theta_emp + h * v, theta_emp, sc, cost, theta_emp, rho=0.0).value / h**2
        for h in (1e-3, 1e-5, 1e-8)
    ]
    assert curvature[0] > 0
    np.testing.assert_allclose(curvature[1:], curvature[0], rtol=1e-2)
    # and it is the cost under θ_emp minus its floor, to the rounding of that difference
    far = regret_objective(model, theta_emp + 0.05 * v, theta_emp, sc, cost, theta_emp, rho=0.0)
    np.testing.assert_allclose(far.value, far.emp_cost - far.self_cost, rtol=1e-9)


def test_refit_on_the_original_flights_only_returns_theta_tpc(tmp_path):
    from spc_cli.methods.onpolicy import OnPolicyData
    from spc_cli.stages.common import RunContext, load_trajectories
    from spc_cli.stages.refine import method_inputs

    run = tmp_path / "run"
    for stage in ("collect", "identify"):
        assert runner.invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, run)
    assert runner.invoke(app, ["build-scenarios", "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    E, U = ctx.task.model_coordinates(*load_trajectories(ctx).split("train"))
    theta_emp, scenarios = OnPolicyData(method_inputs(ctx, "r-spc"), E, U, budget=2).refit()
    np.testing.assert_allclose(theta_emp, np.load(run / "identify" / "model.npz")["theta"], rtol=1e-12, atol=1e-14)
    assert scenarios.count == E.shape[0]


@pytest.mark.end_to_end
def test_onpolicy_methods_write_their_flights_as_artifacts(tmp_path):
    result = runner.invoke(
        app,
        [
            "run",
            "--config",
            str(SMOKE),
            "--seeds",
            "0",
            "--data-root",
            str(tmp_path / "d"),
            "--out",
            str(tmp_path / "rep"),
            "--no-figures",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.stderr
    run = tmp_path / "d" / "smoke" / "seed-0"
    cfg = load_config(SMOKE)
    budget = cfg.n_train + cfg.refine.onpolicy.flights_per_update * cfg.refine.n_updates
    for method in ("u-spc-onpolicy", "r-spc", "iter-ls"):
        metrics = json.loads((run / "evaluate" / method / "metrics.json").read_text())
        diag = json.loads((run / "refine" / method / "manifest.json").read_text())["diagnostics"]
        # every update flies its batch, unless the method's own controller destabilized the plant (then it ends
        # there, a result that counts, with the flights it flew)
        ended_early = "failed" in diag["stop_reason"]
        assert metrics["n_plant_flights"] == budget or (ended_early and metrics["n_plant_flights"] < budget)
        flown = (metrics["n_plant_flights"] - cfg.n_train) // cfg.refine.onpolicy.flights_per_update
        for j in range(1, flown + 1):
            folder = run / "refine" / method / "flights" / f"update-{j}"
            manifest = json.loads((folder / "manifest.json").read_text())
            assert manifest["stage"] == "onpolicy-collect" and manifest["n_flights"] == 2
            assert pd.read_parquet(folder / "trajectories.parquet").traj.nunique() == 2
        assert not (run / "refine" / method / "flights" / f"update-{flown + 1}").exists()
        trace = pd.read_parquet(run / "refine" / method / "trace.parquet")
        assert trace.flights.iloc[-1] == metrics["n_plant_flights"]
    assert (
        json.loads((run / "refine" / "r-spc" / "manifest.json").read_text())["diagnostics"]["n_plant_flights"] == budget
    )
    assert json.loads((run / "evaluate" / "tpc" / "metrics.json").read_text())["n_plant_flights"] == cfg.n_train
    assert "On-policy refinement at an equal flight budget" in (tmp_path / "rep" / "results.md").read_text()


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda c: c["refine"].update(onpolicy={"flights_per_update": 0}), "refine.onpolicy.flights_per_update"),
        (lambda c: c["refine"].update(onpolicy={"rho": -0.1}), "refine.onpolicy.rho"),
        (lambda c: c["refine"].update(tau=600), "refine.tau"),
    ],
    ids=["budget-below-one", "negative-rho", "tau-above-K"],
)
def test_bad_onpolicy_config_names_the_field(tmp_path, edit, field):
    raw = yaml.safe_load(SMOKE.read_text())
    edit(raw)
    with pytest.raises(ConfigError, match=rf"s\.yaml: {field}\b"):
        parse_config(raw, "s.yaml")
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = runner.invoke(app, ["collect", "--config", str(path), "--workdir", str(tmp_path / "run")])
    assert result.exit_code == 2 and field in result.stderr and not (tmp_path / "run").exists()
