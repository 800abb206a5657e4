"""The on-policy methods (spc_cli/methods/onpolicy.py, least_squares.py): θ_emp refit on their own flights
(r-spc, iter-LS), the flights they write as artifacts, and their settings' refusals."""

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
from tests.support.common import SMOKE

runner = CliRunner()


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
    assert "On-policy refinement at an equal flight budget" in (tmp_path / "rep" / "details.md").read_text()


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
