"""The ceiling reference (argmin_Θ V) and the optimizer's configuration."""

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
from spc_cli.stages.common import rng_stream
from spc_cli.sysid import least_squares
from spc_cli.systems import build_task
from tests.support.common import ROOT, SMOKE


def smoke_raw() -> dict:
    return yaml.safe_load(SMOKE.read_text())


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


# -- bad optimizer settings: one line naming the field, exit 2, nothing written ---------------------


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda r: r["refine"]["optimizer"].update(rule="newton"), "refine.optimizer.rule"),
        (lambda r: r["refine"]["optimizer"].update(tol=0.0), "refine.optimizer.tol"),
        (lambda r: r["refine"]["optimizer"].update(beta=1.0), "refine.optimizer.beta"),
        (lambda r: r["refine"]["optimizer"].update(sigma=0.5), "refine.optimizer.sigma"),
        (lambda r: r["refine"]["optimizer"].update(max_iterations=0), "refine.optimizer.max_iterations"),
        (lambda r: r["refine"]["optimizer"].update(rule="adam", learning_rate=-0.1), "refine.optimizer.learning_rate"),
        (lambda r: r["refine"]["optimizer"].update(rule="fixed"), "refine.optimizer.step_size"),
        (
            lambda r: r["refine"].update(optimizer_by_method={"f-spc": {"beta": 2}}),
            "refine.optimizer_by_method.f-spc.beta",
        ),
        (lambda r: r["refine"].update(optimizer_by_method={"nope": {}}), "refine.optimizer_by_method.nope"),
        (lambda r: r["evaluate"].update(methods=["tpc", "tpc@lipschitz"]), "evaluate.methods.1"),
        (lambda r: r["evaluate"].update(methods=["tpc", "oracle@lipschitz"]), "evaluate.methods.1"),
        (lambda r: r["evaluate"].update(methods=["tpc", "iter-ls@lipschitz"]), "evaluate.methods.1"),
    ],
    ids=[
        "unknown-rule",
        "tol-zero",
        "beta-one",
        "sigma-half",
        "no-iterations",
        "negative-lr",
        "fixed-without-step",
        "override-beta",
        "override-unknown-method",
        "tpc-lipschitz",
        "oracle-lipschitz",
        "iter-ls-lipschitz",
    ],
)
def test_bad_optimizer_settings_are_refused(tmp_path, edit, field):
    raw = copy.deepcopy(smoke_raw())
    edit(raw)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=rf"bad\.yaml: {field}\b"):
        load_config(path)
    res = CliRunner().invoke(app, ["collect", "--config", str(path), "--workdir", str(tmp_path / "w")])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert not (tmp_path / "w").exists()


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
