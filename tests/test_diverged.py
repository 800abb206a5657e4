"""A controller that destabilizes the true plant is a result, "diverged", not an error that ends the run.

The plugin plant (tests/support/plugins/cubic.py) has a softening cubic spring: once pushed past |pos| = sqrt(k/k₃)
it escapes and its Euler step overflows. A refined model whose input gain has the wrong sign drives it there;
θ_TPC and the prior hold it at the origin.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from spc_cli.artifacts import write_npz
from spc_cli.cli import app
from spc_cli.config import load_config
from spc_cli.mpc import (
    DIVERGENCE_FACTOR,
)
from spc_cli.stages.common import RunContext
from spc_cli.stages.evaluate import write_metrics
from tests.support.common import PLUGINS

runner = CliRunner()


CONFIG = PLUGINS / "cubic.yaml"


HEADLINE = ("deployment_cost", "rmse", "cl_cost")


def wrong_refined_model(run, theta_sign: float = -1.0) -> np.ndarray:
    """Replace refine/f-spc/model.npz by θ_TPC with its input gain of the wrong sign (a refined θ gone wrong),
    with the manifest a refine run would write; return that θ."""
    cfg = load_config(CONFIG)
    ctx = RunContext.create(cfg, CONFIG, 0, run)
    identified = dict(np.load(ctx.model_path))
    theta = identified["theta"].copy()
    theta[2] *= theta_sign
    path = ctx.refined_model_path("f-spc")
    write_npz(path, theta=theta, names=identified["names"])
    ctx.write_manifest(path.parent, "refine", [ctx.model_path, ctx.scenarios_path], [path], 0.0, {"method": "f-spc"})
    return theta


def metrics(run, method: str) -> dict:
    return json.loads((run / "evaluate" / method / "metrics.json").read_text())


def test_a_destabilizing_controller_is_recorded_as_diverged_and_the_others_go_on(tmp_path):
    run = tmp_path / "run"
    args = ["--config", str(CONFIG), "--workdir", str(run)]
    for stage in ("collect", "identify", "build-scenarios"):
        res = runner.invoke(app, [stage, *args, "-q"])
        assert res.exit_code == 0, (stage, res.stderr)
    wrong_refined_model(run)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = runner.invoke(app, ["evaluate", *args])
    assert res.exit_code == 0, res.stderr
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]

    for method in ("f-spc", "f-spc+dob"):  # the wrong model's MPC, with and without the observer
        m = metrics(run, method)
        assert m["status"] == "diverged"
        assert all(m[k] == math.inf for k in HEADLINE), {k: m[k] for k in HEADLINE}  # JSON Infinity reads as inf
        assert m["conditions"]["nominal"]["status"] == "diverged"
        assert 1 <= m["diverged_runs"] <= m["n_closed_loop_runs"]
        assert isinstance(m["diverged_step"], int) and 0 < m["diverged_step"] <= 40
        assert m["deployment_diverged"] is True
        assert m["divergence_bound"] > DIVERGENCE_FACTOR
        line = [x for x in res.stderr.splitlines() if f"evaluate {method}:" in x]
        assert len(line) == 1 and "DIVERGED" in line[0] and f"first at step {m['diverged_step']}" in line[0]
        # the rollout keeps the flight up to where it left the bound; after that the run was not flown
        rollout = pd.read_parquet(run / "evaluate" / method / "rollout.parquet")
        assert rollout[["x0", "x1"]].isna().any(axis=None)
    for method in ("tpc", "nominal"):
        m = metrics(run, method)
        assert m["status"] == "ok" and m["diverged_runs"] == 0 and m["diverged_step"] is None
        assert all(isinstance(m[k], float) and math.isfinite(m[k]) for k in HEADLINE), m
        assert m["rmse"] < 1.0
        assert "DIVERGED" not in next(x for x in res.stderr.splitlines() if f"evaluate {method}:" in x)

    shown = runner.invoke(app, ["show", str(run)])
    assert shown.exit_code == 0
    row = next(x for x in shown.stdout.splitlines() if "evaluate f-spc " in x)
    assert "rmse=inf" in row and "cl_cost=inf" in row


def test_the_same_plant_and_a_good_refined_model_are_not_diverged(tmp_path):
    """The other side: the same fabricated refine output with the right sign is an ordinary, finite result."""
    run = tmp_path / "run"
    args = ["--config", str(CONFIG), "--workdir", str(run), "-q"]
    for stage in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [stage, *args]).exit_code == 0
    wrong_refined_model(run, theta_sign=1.0)
    res = runner.invoke(app, ["evaluate", *args, "-m", "f-spc"])
    assert res.exit_code == 0, res.stderr
    m = metrics(run, "f-spc")
    assert m["status"] == "ok" and all(math.isfinite(m[k]) for k in HEADLINE)


def test_metrics_json_keeps_infinity_and_reads_it_back(tmp_path):
    path = tmp_path / "metrics.json"
    write_metrics(path, {"rmse": math.inf, "pred_mse": np.float64(0.5), "n": np.int64(3), "gone": math.nan, "ok": True})
    back = json.loads(path.read_text())
    assert back == {"rmse": math.inf, "pred_mse": 0.5, "n": 3, "gone": None, "ok": True}
    assert '"rmse": Infinity' in path.read_text()
