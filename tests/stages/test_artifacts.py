"""What the stages write and accept (spc_cli/artifacts.py, stages/common.py): the artifact contract of the
smoke pipeline, reruns that skip up-to-date stages and --force that recomputes identically, a missing,
stale, tampered or NaN-holding input refused, a solver failure that writes no evaluation, a killed stage or
interrupted write that leaves nothing a later stage accepts, and an interrupted refine that resumes."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.artifacts import code_hash, first_made, write_manifest
from spc_cli.cli import app
from spc_cli.config import load_config
from spc_cli.stages.common import RunContext, load_scenarios, load_theta
from spc_cli.surrogates import spread_share
from tests.support.cli import assert_user_error, invoke, stage, tree_hashes
from tests.support.common import ROOT, SMOKE

# ---- The smoke pipeline's artifacts, and the inputs a stage refuses.


@pytest.mark.end_to_end
def test_smoke_pipeline_writes_the_artifact_contract(smoke_run):
    run = smoke_run / "data" / "smoke" / "seed-0"
    traj = pd.read_parquet(run / "collect" / "trajectories.parquet")
    assert {"traj", "split", "t", "x0", "x1", "u0"} <= set(traj.columns)
    assert set(traj.split) == {"train", "test"}
    assert traj.groupby("traj").u0.apply(lambda u: u.isna().sum()).eq(1).all()
    model = np.load(run / "identify" / "model.npz")
    assert model["theta"].shape == (6,) and model["names"].shape == (6,)
    scen = np.load(run / "scenarios" / "scenarios.npz")
    assert scen["W"].shape == (8, 12, 2)
    assert json.loads((run / "scenarios" / "manifest.json").read_text())["theta_emp_at_rounding_level"]
    for method in ("f-spc", "u-spc", "plan-only", "f-spc@lipschitz", "u-spc@lipschitz", "plan-only@lipschitz"):
        trace = pd.read_parquet(run / "refine" / method / "trace.parquet")
        for col in (
            "iter",
            "loss",
            "grad_norm",
            "gradient_mapping_norm",
            "step",
            "accepted_step",
            "evaluations",
            "displacement_box",
            "on_boundary_fraction",
            "theta_emp_updated",
            "deployment_cost",
            "bias",
            "gm_bound",
        ):
            assert col in trace.columns
        stop = json.loads((run / "refine" / method / "manifest.json").read_text())["diagnostics"]["stop_reason"]
        if method.endswith("@lipschitz"):  # the paper's rule: max_iterations steps, no early stop
            assert len(trace) == 11 and stop == "iteration-limit"
        else:  # at most max_iterations accepted steps; the armijo steps never raise the objective
            assert len(trace) <= 11 and stop in ("converged", "stalled", "no-decrease", "iteration-limit")
            assert method == "u-spc" or np.all(np.diff(trace["loss"]) <= 0)
        assert np.all(np.diff(trace["evaluations"]) >= 1)
    updates = pd.read_parquet(run / "refine" / "u-spc@lipschitz" / "trace.parquet").query("theta_emp_updated").iter
    assert list(updates) == [5, 10]
    # Theorem 5 is about a fixed objective: U-SPC and the on-policy methods change theirs during the run
    for method, covered in (("f-spc", True), ("plan-only", True), ("u-spc", False), ("r-spc", False)):
        diag = json.loads((run / "refine" / method / "manifest.json").read_text())["diagnostics"]
        assert diag["covered_by_theory"] is covered, method
    for method in ("u-spc-onpolicy", "u-spc-onpolicy@lipschitz", "r-spc@lipschitz"):
        assert not json.loads((run / "refine" / method / "manifest.json").read_text())["diagnostics"][
            "covered_by_theory"
        ]
    for method in ("tpc", "f-spc", "u-spc", "plan-only", "oracle"):
        metrics = json.loads((run / "evaluate" / method / "metrics.json").read_text())
        for key in ("rmse", "cl_cost", "control_effort", "pred_mse", "deployment_cost", "solver_statuses"):
            assert key in metrics
        assert sum(metrics["solver_statuses"].values()) == 2 * 12
        assert set(metrics["solver_statuses"]) <= {"Solved", "Unconstrained"}
        assert {"t", "x0", "u0", "r0"} <= set(pd.read_parquet(run / "evaluate" / method / "rollout.parquet").columns)
    report = smoke_run / "reports" / "smoke"
    results = pd.read_csv(report / "results.csv")
    assert list(results.columns) == ["method", "metric", "mean", "std", "n_seeds", "median", "q1", "q3"]
    assert (results[results.metric != "gap_closed"].n_seeds == 2).all()
    assert (report / "details.md").read_text().count("![") == 5
    for fig in (
        "surrogate_and_bound",
        "deployment_path",
        "surrogate_path",
        "bias_decomposition",
        "deployment_vs_flights",
    ):
        assert (report / "figures" / f"{fig}.png").stat().st_size > 1000


@pytest.mark.end_to_end
def test_the_spread_shares_in_the_diagnostics_are_those_of_the_written_models(smoke_run):
    """The report stage computes the spread's share of F at θ_TPC and at each refined θ from the artifacts (the
    refine manifests record none): spread_share of the task's model on the training scenarios, for every method
    with a step rule; a closed form (iter-LS) has neither."""
    cfg = load_config(SMOKE)
    ctx = RunContext.create(cfg, SMOKE, 1, smoke_run / "data" / "smoke" / "seed-1", quiet=True)
    scenarios, theta_tpc, _ = load_scenarios(ctx)
    diag = pd.read_csv(smoke_run / "reports" / "smoke" / "diagnostics.csv").query("seed == 1").set_index("method")
    at_tpc = spread_share(ctx.task.model, theta_tpc, scenarios, ctx.task.cost)
    assert 0.0 < at_tpc < 1.0
    for method in cfg.refine.all_methods:
        manifest = json.loads((ctx.trace_path(method).parent / "manifest.json").read_text())
        assert not [k for k in manifest["diagnostics"] if k.startswith("spread_share")], method
        if method == "iter-ls":
            assert np.isnan(diag.at[method, "spread_share_initial"]) and np.isnan(diag.at[method, "spread_share_final"])
            continue
        theta = load_theta(ctx, ctx.refined_model_path(method), "refine")
        final = spread_share(ctx.task.model, theta, scenarios, ctx.task.cost)
        np.testing.assert_allclose(diag.loc[method, ["spread_share_initial", "spread_share_final"]], [at_tpc, final])


@pytest.mark.end_to_end
def test_rerun_skips_up_to_date_stages_and_changes_nothing(smoke_run, tmp_path):
    before = tree_hashes(smoke_run / "data")
    result = invoke(
        "run",
        "--config",
        SMOKE,
        "--seeds",
        "0,1",
        "--data-root",
        smoke_run / "data",
        "--out",
        tmp_path / "report",
        "--no-figures",
    )
    assert result.exit_code == 0
    assert "up to date" in result.stderr
    assert tree_hashes(smoke_run / "data") == before


def test_missing_upstream_artifact(tmp_path):
    result = stage("identify", tmp_path / "run")
    assert_user_error(result, "missing; the earliest stage not run for this seed is collect (`spc collect")
    assert not (tmp_path / "run" / "identify").exists()


def test_stale_artifact_from_another_config(tmp_path):
    assert stage("collect", tmp_path / "run").exit_code == 0
    cfg = yaml.safe_load(SMOKE.read_text())
    cfg["data"]["policy"] = {"excitation_std": 0.5}
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(cfg))
    before = tree_hashes(tmp_path / "run")
    assert_user_error(
        stage("identify", tmp_path / "run", other),
        "was made with other settings (data.policy.excitation_std: 0.3 -> 0.5); the earliest stage they change is "
        "collect",
    )
    assert tree_hashes(tmp_path / "run") == before


def test_tampered_artifact_is_refused(tmp_path):
    assert stage("collect", tmp_path / "run").exit_code == 0
    path = tmp_path / "run" / "collect" / "trajectories.parquet"
    frame = pd.read_parquet(path)
    frame.loc[3, "x0"] = np.nan
    frame.to_parquet(path, index=False)
    assert_user_error(stage("identify", tmp_path / "run"), "changed since its manifest")


def test_nan_in_data_is_refused(tmp_path):
    from spc_cli.config import load_config
    from spc_cli.stages.common import RunContext

    assert stage("collect", tmp_path / "run").exit_code == 0
    path = tmp_path / "run" / "collect" / "trajectories.parquet"
    frame = pd.read_parquet(path)
    frame.loc[3, "x1"] = np.inf
    frame.to_parquet(path, index=False)
    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, tmp_path / "run")
    ctx.write_manifest(path.parent, "collect", [], [path], 0.0)  # a "valid" manifest
    assert_user_error(stage("identify", tmp_path / "run"), "NaN or Inf")
    assert not (tmp_path / "run" / "identify").exists()


@pytest.mark.parametrize(
    ("status", "cause"),
    [
        ("MaxIterations", None),  # a QP the solver gave up on: no cause guessed
        # infeasible at the first step; the smoke plant is stable under its data policy, so the model's plan and
        # the bounds are named, not the plant
        ("PrimalInfeasible", "likely cause: the model's plan from the first state cannot meet the input bounds"),
    ],
)
@pytest.mark.end_to_end
def test_solver_failure_exits_3_and_writes_no_evaluation(tmp_path, monkeypatch, status, cause):
    for name in ("collect", "identify", "build-scenarios", "refine"):
        assert stage(name, tmp_path / "run").exit_code == 0
    from spc_cli import mpc
    from spc_cli.errors import SolverError

    def failing(self, *a, **k):
        raise SolverError(f"MPC QP not solved: status {status}", status=status)

    monkeypatch.setattr(mpc.LinearMPC, "solve_qp", failing)
    result = stage("evaluate", tmp_path / "run")
    assert_user_error(result, f"status {status} at time step 0", code=3)
    assert "evaluate tpc, seed 0, condition nominal: run " in result.stderr
    assert (cause in result.stderr) if cause else "likely cause" not in result.stderr
    assert not (tmp_path / "run" / "evaluate").exists()
    debug = stage("evaluate", tmp_path / "run", SMOKE, "--debug")
    assert debug.exit_code == 3 and "Traceback" in debug.stderr


def test_force_recomputes_identically(tmp_path):
    assert stage("collect", tmp_path / "run").exit_code == 0
    first = (tmp_path / "run" / "collect" / "trajectories.parquet").read_bytes()
    assert stage("collect", tmp_path / "run", SMOKE, "--force").exit_code == 0
    assert (tmp_path / "run" / "collect" / "trajectories.parquet").read_bytes() == first


# ---- A missing input names the earliest missing stage; an interrupted refine keeps its finished methods and resumes.


runner = CliRunner()


def test_a_missing_input_names_the_earliest_missing_stage_and_the_one_command(tmp_path):
    root = tmp_path / "d"
    run = root / "smoke" / "seed-0"
    assert runner.invoke(app, ["collect", "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    res = runner.invoke(app, ["evaluate", "--config", str(SMOKE), "--workdir", str(run)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1
    assert "the earliest stage not run for this seed is identify" in res.stderr
    assert f"`spc run --config {SMOKE} --seeds 0 --data-root {root}` runs them all" in res.stderr
    report = runner.invoke(app, ["report", "--config", str(SMOKE), "--seeds", "0", "--data-root", str(root)])
    assert report.exit_code == 2 and "earliest stage not run for this seed is identify" in report.stderr


def _interrupt_refine(tmp_path, signum):
    """Start `spc refine` in a process, send ``signum`` once its first method is written; (result, run dir)."""
    import signal
    import subprocess
    import sys
    import time

    run = tmp_path / "run"
    config = tmp_path / "slow.yaml"
    raw = yaml.safe_load(SMOKE.read_text())
    raw["refine"]["optimizer"].update(
        max_iterations=400, tol=1e-300, min_relative_decrease=0.0
    )  # long enough to be interrupted
    raw["refine"]["methods"] = ["plan-only", "f-spc", "u-spc"]
    raw["evaluate"]["methods"] = ["tpc"]
    config.write_text(yaml.safe_dump(raw))
    for name in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [name, "--config", str(config), "--workdir", str(run), "-q"]).exit_code == 0
    proc = subprocess.Popen(
        [sys.executable, "-m", "spc_cli", "refine", "--config", str(config), "--workdir", str(run)],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    first = run / "refine" / "plan-only" / "manifest.json"
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err, run, config, signal


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_an_interrupted_refine_keeps_finished_methods_and_resumes(tmp_path, name):
    import signal

    signum = getattr(signal, name)
    code, out, err, run, config, _ = _interrupt_refine(tmp_path, signum)
    assert code == 128 + signum, (code, err)
    assert err.strip().splitlines()[-1].startswith("spc: interrupted"), err
    assert sum(line.startswith("spc:") for line in err.splitlines()) == 1 and "Traceback" not in err
    assert (run / "refine" / "plan-only" / "manifest.json").is_file()  # the finished method is kept
    assert not (run / "refine" / "u-spc" / "manifest.json").exists()  # the unfinished ones are not written
    again = runner.invoke(app, ["refine", "--config", str(config), "--workdir", str(run), "-m", "plan-only"])
    assert again.exit_code == 0 and "refine plan-only: up to date" in again.stderr


# ---- Reliability: an interrupted stage leaves nothing a later stage accepts; solver faults follow the policy.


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
    for name in ("collect", "identify"):
        result = CliRunner().invoke(app, [name, "--config", str(bad), "--workdir", str(run), "--force"])
        assert result.exit_code == 2 and message in result.stderr and "Traceback" not in result.stderr
    after = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in run.rglob("*") if p.is_file()}
    assert after == before


def test_the_likely_cause_of_an_infeasible_first_qp_reads_how_the_training_flights_grew():
    from types import SimpleNamespace

    from spc_cli.stages.evaluate import _infeasible_at_start

    grew = np.ones((3, 11, 2)) * np.linspace(1.0, 50.0, 11)[None, :, None]  # 50 x from start to end
    assert "unstable under the data policy (the training flights grew 50 x" in _infeasible_at_start(
        SimpleNamespace(X_tr=grew)
    )
    steady = np.ones((3, 11, 2))
    assert "the model's plan from the first state cannot meet" in _infeasible_at_start(SimpleNamespace(X_tr=steady))


# ---- Which run made a stage's outputs (artifacts.first_made): the check up_to_date and reuse rest on.


def _made_run(run, payload: bytes, input_bytes: bytes):
    """A run folder with one input (collect/x.bin) and one stage output (refine/m/out.bin) with its manifest."""
    (run / "collect").mkdir(parents=True)
    (run / "refine" / "m").mkdir(parents=True)
    source, out = run / "collect" / "x.bin", run / "refine" / "m" / "out.bin"
    source.write_bytes(input_bytes)
    out.write_bytes(payload)
    write_manifest(out.parent, "refine", "h", 0, [source], [out], 0.0, {"overrides": []})
    return source, out


def test_first_made_finds_the_run_whose_record_inputs_and_outputs_match_and_adopts_its_copy(tmp_path):
    here, other = tmp_path / "exp" / "a" / "seed-0", tmp_path / "exp" / "b" / "seed-0"
    source, out = _made_run(other, b"theirs", b"input")
    (here / "collect").mkdir(parents=True)
    mine = here / "collect" / "x.bin"
    record = {"config_hash": "h", "seed": 0, "code_hash": code_hash()}
    outputs = [here / "refine" / "m" / "out.bin"]

    mine.write_bytes(b"other input")  # an input of other content: not the same stage output
    assert first_made([here, other], here, outputs, record, [mine], ["refine.tau=3"]) is None
    assert first_made([here, other], here, outputs, {**record, "config_hash": "g"}, [source], []) is None
    mine.write_bytes(b"input")
    assert first_made([here, other], here, outputs, record, [mine], ["refine.tau=3"]) == other
    adopted = json.loads((here / "refine" / "m" / "manifest.json").read_text())
    assert outputs[0].read_bytes() == b"theirs"
    assert adopted["inputs"] == {
        str(here / "collect" / "x.bin"): json.loads((other / "refine" / "m" / "manifest.json").read_text())["inputs"][
            str(source)
        ]
    }
    assert adopted["overrides"] == ["refine.tau=3"] and adopted["reused_from"] == str(out.parent)
    assert first_made([here, other], here, outputs, record, [mine], []) == here  # now made here

    out.write_bytes(b"tampered")  # an output changed since its manifest: not what was made
    outputs[0].write_bytes(b"tampered too")
    assert first_made([here, other], here, outputs, record, [mine], []) is None
