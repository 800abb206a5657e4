"""The CLI end to end on the smoke config, and bad input through the CLI."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.common import SMOKE

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def tree_hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def stage(name, workdir, config=SMOKE, *extra):
    return invoke(name, "--config", config, "--seed", 0, "--workdir", workdir, "--quiet", *extra)


def test_help_names_every_stage():
    result = invoke("--help")
    for name in ("collect", "identify", "build-scenarios", "refine", "evaluate", "report", "run"):
        assert name in result.stdout
    assert "Writes: identify/model.npz" in invoke("identify", "--help").stdout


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
    assert list(results.columns) == ["method", "metric", "mean", "std", "n_seeds", "median"]
    assert (results[results.metric != "gap_closed"].n_seeds == 2).all()
    assert (report / "results.md").read_text().count("![") == 5
    for fig in (
        "surrogate_and_bound",
        "deployment_path",
        "surrogate_path",
        "bias_decomposition",
        "deployment_vs_flights",
    ):
        assert (report / "figures" / f"{fig}.png").stat().st_size > 1000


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


def test_quiet_prints_nothing(tmp_path):
    result = stage("collect", tmp_path / "run")
    assert result.exit_code == 0 and result.stdout == "" and result.stderr == ""


def assert_user_error(result, pattern, code=2):
    assert result.exit_code == code, (result.exit_code, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spc: error: "), result.stderr
    assert "Traceback" not in result.stderr
    assert pattern in lines[0], lines[0]


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda c: c["refine"].update(stepsize=1.0), "refine.stepsize: unknown key"),
        (lambda c: c["system"].update(B=[[0.0], [0.1], [0.0]]), "system.B"),
        (lambda c: c["cost"].update(R=0.0), "cost.R"),
    ],
    ids=["unknown-key", "wrong-shape", "R-not-pd"],
)
def test_bad_config_exits_2_and_writes_nothing(tmp_path, edit, pattern):
    cfg = yaml.safe_load(SMOKE.read_text())
    edit(cfg)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    result = stage("collect", tmp_path / "run", path)
    assert_user_error(result, pattern)
    assert str(path) in result.stderr
    assert not (tmp_path / "run").exists()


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
    assert_user_error(stage("identify", tmp_path / "run", other), "different config")
    assert tree_hashes(tmp_path / "run") == before


def test_tampered_artifact_is_refused(tmp_path):
    assert stage("collect", tmp_path / "run").exit_code == 0
    path = tmp_path / "run" / "collect" / "trajectories.parquet"
    frame = pd.read_parquet(path)
    frame.loc[3, "x0"] = np.nan
    frame.to_parquet(path, index=False)
    assert_user_error(stage("identify", tmp_path / "run"), "changed since its manifest")


def test_nan_in_data_is_refused(tmp_path):
    from spc_cli.artifacts import write_manifest
    from spc_cli.config import config_hash, load_config

    assert stage("collect", tmp_path / "run").exit_code == 0
    path = tmp_path / "run" / "collect" / "trajectories.parquet"
    frame = pd.read_parquet(path)
    frame.loc[3, "x1"] = np.inf
    frame.to_parquet(path, index=False)
    write_manifest(path.parent, "collect", config_hash(load_config(SMOKE)), 0, [], [path], 0.0)  # a "valid" manifest
    assert_user_error(stage("identify", tmp_path / "run"), "NaN or Inf")
    assert not (tmp_path / "run" / "identify").exists()


def test_solver_failure_exits_3_and_writes_no_evaluation(tmp_path, monkeypatch):
    for name in ("collect", "identify", "build-scenarios", "refine"):
        assert stage(name, tmp_path / "run").exit_code == 0
    from spc_cli import mpc
    from spc_cli.errors import SolverError

    def failing(self, *a, **k):
        raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")

    monkeypatch.setattr(mpc.LinearMPC, "solve_qp", failing)
    result = stage("evaluate", tmp_path / "run")
    assert_user_error(result, "status MaxIterations at time step 0", code=3)
    assert "evaluate tpc, seed 0, condition nominal: run " in result.stderr
    assert not (tmp_path / "run" / "evaluate").exists()
    debug = stage("evaluate", tmp_path / "run", SMOKE, "--debug")
    assert debug.exit_code == 3 and "Traceback" in debug.stderr


def test_force_recomputes_identically(tmp_path):
    assert stage("collect", tmp_path / "run").exit_code == 0
    first = (tmp_path / "run" / "collect" / "trajectories.parquet").read_bytes()
    assert stage("collect", tmp_path / "run", SMOKE, "--force").exit_code == 0
    assert (tmp_path / "run" / "collect" / "trajectories.parquet").read_bytes() == first


@pytest.mark.end_to_end
def test_stage_with_seeds_runs_each_seed_like_the_chain(smoke_run, tmp_path, monkeypatch):
    # `spc <stage> --seeds` (one process for several seeds, as the linear Makefile rules use it)
    # writes each seed's default run directory exactly as the per-seed chain does
    monkeypatch.chdir(tmp_path)
    for name, seeds in (("collect", "0,1"), ("identify", "0-1")):
        result = invoke(name, "--config", SMOKE.resolve(), "--seeds", seeds, "--quiet")
        assert result.exit_code == 0, result.stderr
    experiment = yaml.safe_load(SMOKE.read_text())["experiment"]
    for seed in (0, 1):
        ours, chain = tmp_path / "data" / experiment / f"seed-{seed}", smoke_run / "data" / experiment / f"seed-{seed}"
        pd.testing.assert_frame_equal(
            pd.read_parquet(ours / "collect" / "trajectories.parquet"),
            pd.read_parquet(chain / "collect" / "trajectories.parquet"),
        )
        np.testing.assert_array_equal(
            np.load(ours / "identify" / "model.npz")["theta"], np.load(chain / "identify" / "model.npz")["theta"]
        )


@pytest.mark.parametrize(
    "args, pattern",
    [
        (["--seeds", "0,1", "--workdir", "somewhere"], "--workdir names one run directory, but 2 seeds"),
        (["--seeds", "0,1", "--seed", "2"], "--seed and --seeds: give one"),
        (["--seeds", "zero"], "--seeds: got 'zero'"),
    ],
)
def test_stage_seeds_errors_name_the_option(tmp_path, monkeypatch, args, pattern):
    monkeypatch.chdir(tmp_path)
    result = invoke("collect", "--config", SMOKE.resolve(), *args)
    assert_user_error(result, pattern)
    assert not (tmp_path / "data").exists() and not (tmp_path / "somewhere").exists()


@pytest.mark.end_to_end
def test_show_groups_an_experiment_folder_by_run_numbers_batches_and_speaks_json(smoke_run):
    folder = smoke_run / "data" / "smoke"
    text = invoke("show", folder)
    assert text.exit_code == 0, text.stderr
    lines = text.stdout.splitlines()
    headings = [line for line in lines if not line.startswith(" ")]
    assert [h.split(":")[0] for h in headings] == [str(folder / "seed-0"), str(folder / "seed-1")]
    # each run's block holds its own stages once: one collect line per heading
    blocks = "\n".join(lines).split(str(folder / "seed-1") + ":")
    assert all(block.count("  collect ") == 1 for block in blocks)
    # on-policy flights as numbered batches right under their method (smoke: 2 updates)
    at = lines.index(next(line for line in lines if line.startswith("  refine r-spc ")))
    assert lines[at + 1].split()[:3] == ["on-policy", "flights", "1/2"]
    assert lines[at + 2].split()[:3] == ["on-policy", "flights", "2/2"]
    records = json.loads(invoke("show", folder, "--json").stdout)
    assert [r["seed"] for r in records] == [0, 1]
    stages = records[0]["stages"]
    assert [s["stage"] for s in stages[:3]] == ["collect", "identify", "build-scenarios"]
    assert {s["status"] for s in stages} == {"ok"}
    batches = [s["batch"] for s in stages if s["method"] == "r-spc" and s["batch"] is not None]
    assert batches == [1, 2]


def _findings(text: str) -> list[str]:
    block = text.split("**In short**", 1)[1].split("\n\n", 2)[1]
    return [line for line in block.splitlines() if line.startswith("- ")]


@pytest.mark.end_to_end
def test_reports_read_at_a_glance(smoke_run, tmp_path):
    import re

    from spc_cli import report as rp

    text = (smoke_run / "reports" / "smoke" / "results.md").read_text()
    findings = _findings(text)
    assert 1 <= len(findings) <= 5 and text.index("**In short**") < text.index("## Methods")
    assert not re.search(r"\d{6,}\.\d", text)  # no unformatted floats
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("|---"):
            header_cells = [c.strip() for c in line.strip("|").split("|")]
            # plain words, not snake_case (parameter names are set as `code`)
            assert not any(re.fullmatch(r"[a-z]+(_[a-z0-9]+)+", c) for c in header_cells), line
    assert "−" in rp.format_change(0.5) and rp.format_change(1.25) == "+25.0%" and rp.format_change(50.0) == "×50"
    assert rp.format_mean_std(3.0, 0.0, 1) == "3" and "±" in rp.format_mean_std(3.0, 0.1, 3)
    assert rp.format_number(13175055.4) == "1.318e+07"
    one = invoke(
        "report",
        "--config",
        SMOKE,
        "--seed",
        "0",
        "--data-root",
        smoke_run / "data",
        "--out",
        tmp_path / "one",
        "--no-figures",
        "-q",
    )
    assert one.exit_code == 0, one.stderr
    single = (tmp_path / "one" / "results.md").read_text()
    table = single[single.index("| method |") : single.index("\n\n", single.index("| method |"))]
    assert "±" not in table  # one seed: a value, not "± 0"
