"""Reliability: an interrupted stage leaves nothing a later stage accepts; solver faults follow the policy."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.common import ROOT

QUAD = ROOT / "configs" / "quadrotor.yaml"


def small_quadrotor(tmp_path):
    """The full-length quadrotor with fewer flights: collect takes about a second."""
    raw = yaml.safe_load(QUAD.read_text())
    raw["data"]["n_trajectories"] = 12
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.mark.parametrize("delay_s", [0.5, 1.2, 2.0])
def test_killed_stage_leaves_nothing_a_later_stage_accepts(tmp_path, delay_s):
    config = small_quadrotor(tmp_path)
    workdir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "spc_cli.cli", "collect", "--config", str(config), "--workdir", str(workdir), "-q"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(delay_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    result = CliRunner().invoke(app, ["identify", "--config", str(config), "--workdir", str(workdir), "-q"])
    manifest = workdir / "collect" / "manifest.json"
    if manifest.exists():  # the stage finished before the kill: its artifact is whole and accepted
        assert result.exit_code == 0, result.stderr
    else:
        assert result.exit_code == 2
        assert "(`spc collect" in result.stderr or "rerun `spc collect" in result.stderr
        assert not (workdir / "identify").exists()


def test_write_interrupted_halfway_leaves_no_file(tmp_path, monkeypatch):
    import pandas as pd

    from spc_cli.artifacts import write_parquet

    def half_then_interrupt(self, path, **kw):
        with open(path, "wb") as fh:
            fh.write(b"PAR1 half a file")
        raise KeyboardInterrupt  # what Ctrl-C or a kill during the write looks like to the writer

    monkeypatch.setattr(pd.DataFrame, "to_parquet", half_then_interrupt)
    target = tmp_path / "collect" / "trajectories.parquet"
    with pytest.raises(KeyboardInterrupt):
        write_parquet(target, pd.DataFrame({"a": [1.0]}))
    assert not target.exists()
    assert list(target.parent.iterdir()) == []  # the temporary file is gone too


def smoke_run_until(stage_name, tmp_path):
    from tests.support.common import SMOKE

    for name in ("collect", "identify", "build-scenarios", "refine", "evaluate"):
        if name == stage_name:
            return
        result = CliRunner().invoke(app, [name, "--config", str(SMOKE), "--workdir", str(tmp_path / "run"), "-q"])
        assert result.exit_code == 0, result.stderr


def test_refine_stops_on_a_non_finite_loss_and_keeps_the_trace(tmp_path, monkeypatch):
    import numpy as np
    import pandas as pd

    from spc_cli import surrogates
    from spc_cli.methods import spc as spc_methods
    from tests.support.common import SMOKE

    smoke_run_until("refine", tmp_path)
    calls = {"n": 0}
    real = surrogates.spc_surrogate

    def poisoned(*args, **kw):
        calls["n"] += 1
        ev = real(*args, **kw)
        if calls["n"] > 6:  # after the L̂ estimate (4 calls) and two iterations
            return surrogates.SurrogateEvaluation(value=float("nan"), gradient=ev.gradient, self_cost=ev.self_cost)
        return ev

    monkeypatch.setattr(spc_methods, "spc_surrogate", poisoned)
    run = tmp_path / "run"
    before = sorted(p.name for p in (run).rglob("*"))
    # the @lipschitz reading: 4 evaluations for L̂_∇, then one per iteration
    method = "f-spc@lipschitz"
    result = CliRunner().invoke(app, ["refine", "--config", str(SMOKE), "--workdir", str(run), "-m", method])
    assert result.exit_code == 3
    assert f"refine {method}, seed 0: refine: non-finite loss or gradient at iteration 2" in result.stderr
    failed = run / "refine" / method / "trace.failed.parquet"
    assert len(pd.read_parquet(failed)) == 2 and np.isfinite(pd.read_parquet(failed).loss).all()
    assert not (run / "refine" / method / "model.npz").exists()
    assert sorted(p.name for p in run.rglob("*")) == sorted([*before, "refine", method, "trace.failed.parquet"])


@pytest.mark.parametrize("policy, code", [("abort", 3), ("hold-last-input", 0)])
def test_solver_failure_policy(tmp_path, monkeypatch, policy, code):
    import json

    from spc_cli import mpc
    from spc_cli.errors import SolverError
    from tests.support.common import SMOKE

    raw = yaml.safe_load(SMOKE.read_text())
    raw["evaluate"]["closed_loop"].update(on_solver_failure=policy, fast_path=False)
    raw["evaluate"]["methods"] = ["tpc"]
    config = tmp_path / "s.yaml"
    config.write_text(yaml.safe_dump(raw))
    for name in ("collect", "identify", "build-scenarios", "refine"):
        assert (
            CliRunner().invoke(app, [name, "--config", str(config), "--workdir", str(tmp_path / "run"), "-q"]).exit_code
            == 0
        )
    real = mpc.LinearMPC.solve_qp  # the Clarabel call
    calls = {"n": 0}

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] % 5 == 0:
            raise SolverError("MPC QP not solved: status NumericalError", status="NumericalError")
        return real(self, *a, **k)

    monkeypatch.setattr(mpc.LinearMPC, "solve_qp", flaky)
    result = CliRunner().invoke(app, ["evaluate", "--config", str(config), "--workdir", str(tmp_path / "run")])
    assert result.exit_code == code, result.stderr
    if code == 0:
        metrics = json.loads((tmp_path / "run" / "evaluate" / "tpc" / "metrics.json").read_text())
        assert metrics["solver_failures"] == metrics["solver_statuses"]["NumericalError"] > 0
        assert {"run", "step", "status", "condition"} <= set(metrics["solver_failure_records"][0])
        assert "handled by hold-last-input" in result.stderr
    else:
        assert "status NumericalError" in result.stderr and not (tmp_path / "run" / "evaluate").exists()


def test_artifact_with_wrong_dtype_is_refused(tmp_path):
    import numpy as np

    from spc_cli.artifacts import read_npz, write_npz
    from spc_cli.errors import ArtifactError

    path = tmp_path / "model.npz"
    write_npz(path, theta=np.array(["a", "b"]), names=np.array(["x", "y"]))
    with pytest.raises(ArtifactError, match="'theta' has dtype <U1, expected numbers"):
        read_npz(path, {"theta": (2,), "names": (2,)})


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["system"].update(kind="pendulum"), "system: got"),
        (lambda c: c["data"].update(n_trajectories="many"), "data.n_trajectories"),
        (lambda c: c["system"].update(A=[[1.0, float("inf")], [0.0, 1.0]]), "system.A.0.1"),
    ],
    ids=["unknown-system", "wrong-type", "non-finite-matrix"],
)
def test_more_bad_configs_exit_2_and_change_nothing(tmp_path, edit, message):
    import hashlib

    from tests.support.common import SMOKE

    run = tmp_path / "run"
    assert CliRunner().invoke(app, ["collect", "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in run.rglob("*") if p.is_file()}
    raw = yaml.safe_load(SMOKE.read_text())
    edit(raw)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(raw))
    for stage in ("collect", "identify"):
        result = CliRunner().invoke(app, [stage, "--config", str(bad), "--workdir", str(run), "--force"])
        assert result.exit_code == 2 and message in result.stderr and "Traceback" not in result.stderr
    after = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in run.rglob("*") if p.is_file()}
    assert after == before
