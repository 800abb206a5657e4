"""What the stages compute from their inputs (spc_cli/stages/): the task built with its terminal weight, that
no stage sees one without it, evaluate's diverged results and metrics.json, and the rounding probe's worker
under another BLAS kernel (stages/rounding.py)."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import spc_cli.stages.common as common
from spc_cli import api
from spc_cli.artifacts import write_npz
from spc_cli.cli import app
from spc_cli.config import load_config
from spc_cli.errors import ArtifactError, NumericalError
from spc_cli.lq import dare_terminal_weight
from spc_cli.methods import METHODS, base_method
from spc_cli.mpc import DIVERGENCE_FACTOR
from spc_cli.stages.common import RunContext, load_theta
from spc_cli.stages.evaluate import write_metrics
from spc_cli.systems import build_task
from tests.support.common import PLUGINS, SMOKE, SMOKE_QUAD

# ---- The task is built with its terminal weight: ``cost.P: dare`` is the DARE of θ_TPC, fixed when the task is built,
# and no stage sees a task without it (there is no call to make first, and a built task cannot be changed).


def _near(task) -> np.ndarray:
    """A θ near the system's own (its truth, or its prior): an identified-like θ_TPC."""
    own = task.theta_true if task.theta_true is not None else task.theta_nominal
    return own * (1 + 0.02 * np.cos(np.arange(own.size)))


@pytest.mark.parametrize("path", [SMOKE, SMOKE_QUAD])
def test_the_task_is_built_with_the_dare_of_theta_tpc_and_cannot_be_changed(path):
    cfg = load_config(path)
    assert cfg.cost.P == "dare"
    own = build_task(cfg)
    theta = _near(own)
    task = build_task(cfg, theta_tpc=theta)
    Q, R = task.cost.Q, task.cost.R
    np.testing.assert_array_equal(task.cost.P, dare_terminal_weight(*task.model.matrices(theta), Q, R))
    np.testing.assert_array_equal(Q, own.cost.Q)
    assert not np.array_equal(task.cost.P, own.cost.P)  # the system's own DARE is another weight
    with pytest.raises(dataclasses.FrozenInstanceError):
        task.cost = own.cost  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        task.model = own.model  # type: ignore[misc]


def test_an_explicit_terminal_weight_needs_no_theta_tpc():
    cfg = load_config(SMOKE, ("cost.P=2.0",))
    task = build_task(cfg, theta_tpc=_near(build_task(cfg)))
    np.testing.assert_array_equal(task.cost.P, 2.0 * np.eye(task.cost.Q.shape[0]))


def test_a_dare_without_a_stabilizing_solution_is_the_same_one_line_error():
    cfg = load_config(SMOKE)
    n, m = cfg.dims[:2]
    unstabilizable = np.concatenate([(2.0 * np.eye(n)).ravel(), np.zeros(n * m)])  # A = 2 I, B = 0
    with pytest.raises(NumericalError) as caught:
        build_task(cfg, theta_tpc=unstabilizable)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith("cost.P: dare: the DARE of θ_TPC has no stabilizing solution (")
    assert message.endswith("); give cost.P explicitly")


def test_before_identify_a_run_has_its_data_task_and_no_task(tmp_path):
    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, tmp_path, quiet=True)
    with pytest.raises(ArtifactError, match=r"identify/model\.npz: missing"):
        ctx.task  # noqa: B018 - the property is the check
    assert ctx.data_task.collect(np.random.default_rng(0), 2)[0].shape[0] == 2
    assert not hasattr(ctx, "bind_terminal_weight")  # nothing to call first


@pytest.mark.end_to_end
def test_no_stage_after_identify_sees_a_task_without_the_terminal_weight(tmp_path, monkeypatch):
    built: list[tuple[str, np.ndarray | None]] = []
    stage = ["?"]

    def recording(config, theta_tpc=None):
        built.append((stage[0], theta_tpc))
        return build_task(config, theta_tpc)

    monkeypatch.setattr(common, "build_task", recording)
    methods = {"refine": ["f-spc"], "evaluate": ["tpc", "f-spc"]}
    for name in ("collect", "identify", "build-scenarios", "refine", "evaluate"):
        stage[0] = name
        api.run_stage(name, SMOKE, workdir=tmp_path, methods=methods.get(name))
    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, tmp_path, quiet=True)
    theta_tpc = load_theta(ctx, ctx.model_path, "identify")
    later = [(name, theta) for name, theta in built if name not in ("collect", "identify")]
    assert {name for name, _ in later} == {"build-scenarios", "refine", "evaluate"}  # each built its task
    for name, theta in later:
        assert theta is not None, f"{name} built a task without θ_TPC"
        np.testing.assert_array_equal(theta, theta_tpc)
    assert all(theta is None for name, theta in built if name in ("collect", "identify"))


# ---- A controller that destabilizes the true plant is a result, "diverged", not an error that ends the run.
#
# The plugin plant (tests/support/plugins/cubic.py) has a softening cubic spring: once pushed past |pos| = sqrt(k/k₃)
# it escapes and its Euler step overflows. A refined model whose input gain has the wrong sign drives it there;
# θ_TPC and the prior hold it at the origin.


runner = CliRunner()
CONFIG = PLUGINS / "cubic.yaml"
HEADLINE = ("deployment_cost", "rmse", "cl_cost")


def wrong_refined_model(run, theta_sign: float = -1.0) -> np.ndarray:
    """Replace refine/f-spc/model.npz by θ_TPC with its input gain of the wrong sign (a refined θ gone wrong),
    with the manifest a refine run would write (keeping the diagnostics and trace of a refine run that was made,
    for the report); return that θ."""
    cfg = load_config(CONFIG)
    ctx = RunContext.create(cfg, CONFIG, 0, run)
    identified = dict(np.load(ctx.model_path))
    theta = identified["theta"].copy()
    theta[2] *= theta_sign
    path = ctx.refined_model_path("f-spc")
    made = path.parent / "manifest.json"
    recorded = json.loads(made.read_text()) if made.is_file() else {}
    extra = {k: recorded[k] for k in ("box", "diagnostics", "optimizer", "terminal_weight") if k in recorded}
    outputs = [path] + ([path.parent / "trace.parquet"] if recorded else [])
    write_npz(path, theta=theta, names=identified["names"])
    ctx.write_manifest(
        path.parent, "refine", [ctx.model_path, ctx.scenarios_path], outputs, 0.0, {"method": "f-spc", **extra}
    )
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


@pytest.mark.end_to_end
def test_a_diverged_controller_is_a_diverged_row_of_the_report_with_exit_0_and_no_warning(tmp_path):
    """The report of a run whose refined model destabilizes the plant: its rows print ``diverged`` (never a number
    such as 1.975e+240), the report exits 0, and nothing but its one line reaches stderr (no leaked RuntimeWarning)."""
    root = tmp_path / "data"
    run = root / "cubic-plugin" / "seed-0"
    args = ["--config", str(CONFIG), "--data-root", str(root)]
    for stage in ("collect", "identify", "build-scenarios", "refine"):
        res = runner.invoke(app, [stage, *args, "-q"])
        assert res.exit_code == 0, (stage, res.stderr)
    wrong_refined_model(run)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        evaluated = runner.invoke(app, ["evaluate", *args, "-q"])
        reported = runner.invoke(app, ["report", *args])
    assert evaluated.exit_code == 0 and reported.exit_code == 0, (evaluated.stderr, reported.stderr)
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
    said = [line for line in reported.stderr.splitlines() if line.strip()]
    assert len(said) == 1 and "report: wrote" in said[0], said  # its one line, no warning
    assert "Warning" not in evaluated.stderr, evaluated.stderr
    text = (root / "cubic-plugin" / "report" / "details.md").read_text()
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("| method | V (deployment cost) |"))
    table = lines[header : header + next(k for k, line in enumerate(lines[header:]) if not line.startswith("|"))]
    rows = {line.split("|")[1].strip(): line for line in table}
    cells = {label: [c.strip() for c in rows[label].split("|")[2:-1]] for label in ("F-SPC", "F-SPC+DOB")}
    assert cells["F-SPC"][0] == "diverged", rows["F-SPC"]  # the headline column: V
    assert cells["F-SPC+DOB"][0] == "as F-SPC", rows["F-SPC+DOB"]  # V does not depend on the treatment
    assert cells["F-SPC+DOB"][2] == "diverged", rows["F-SPC+DOB"]  # its own closed loop diverged too
    assert "e+2" not in text and "inf |" not in text  # no overflowed number and no raw inf in any table
    assert "diverged" not in rows["TPC"]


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


@pytest.mark.end_to_end
@pytest.mark.parametrize("config", [SMOKE, SMOKE_QUAD], ids=["regulation", "tracking"])
def test_a_run_of_closed_forms_only_reports_without_path_figures_and_links_only_what_it_drew(tmp_path, config):
    """Least squares alone has no step-rule path: the report draws no path figure and links none (it once failed
    in matplotlib with an empty grid), and every image results.md links is a file the report wrote."""
    sets = ["--set", "refine.methods=[iter-ls]", "--set", "evaluate.methods=[tpc,iter-ls]"]
    out = tmp_path / "report"
    res = CliRunner().invoke(
        app,
        [
            "run",
            "--config",
            str(config),
            "--seed",
            "0",
            "--workdir",
            str(tmp_path / "run"),
            "--out",
            str(out),
            "-q",
            *sets,
        ],
    )
    assert res.exit_code == 0, res.stderr
    text = (out / "details.md").read_text()
    linked = [line.split("](", 1)[1][:-1] for line in text.splitlines() if line.startswith("![")]
    assert all((out / path).is_file() for path in linked), linked
    assert "figures/surrogate_path.png" not in text and not (out / "figures" / "surrogate_path.png").exists()


class _InProcess:
    """A stand-in for the probe's worker that calls the function here (same kernel, same rounding)."""

    path = "in process"

    def run(self, fn, *args):
        return fn(*args)


def test_every_controller_of_a_run_is_evaluated_again_at_its_refine_reruns_theta(smoke_run):
    """Each metrics.json has the evaluation probe's record; a method with a step rule was evaluated at its
    model.npz's ``theta_probe`` (written by the refine stage's rerun), a given model at its own θ."""
    from spc_cli.stages.evaluate import PROBED_METRICS

    cfg = load_config(SMOKE)
    ctx = RunContext.create(cfg, SMOKE, 0, smoke_run / "data" / "smoke" / "seed-0")
    for method in cfg.evaluated_methods:
        metrics = json.loads(ctx.metrics_path(method).read_text())
        assert set(PROBED_METRICS) <= set(metrics["rounding_probe_changes"]), method
        assert metrics["rounding_probe_change"] == max(metrics["rounding_probe_changes"].values())
        model = method.partition("+")[0]
        if not METHODS[base_method(model)].step_rule:
            assert metrics["rounding_probe_at"] == "its own θ", method
        else:
            arrays = np.load(ctx.refined_model_path(model))
            assert "theta_probe" in arrays.files and metrics["rounding_probe_at"] == "its refine run's rerun θ"
            # the rerun started from a start perturbed by 1e-12: θ's last digits differ, its leading ones do not
            assert np.allclose(arrays["theta_probe"], arrays["theta"], rtol=1e-4, atol=1e-9)


def test_the_evaluation_probe_compares_every_number_at_the_rerun_theta_and_names_the_one_that_moved(
    smoke_run, monkeypatch
):
    """In process (one rounding), a rerun θ equal to θ moves no number at all, and a rerun θ 1e-3 away moves the
    numbers, the largest named: the probe evaluates the rerun's θ, not the run's, and compares all of them."""
    import spc_cli.stages.evaluate as evaluate

    cfg = load_config(SMOKE)
    ctx = RunContext.create(cfg, SMOKE, 0, smoke_run / "data" / "smoke" / "seed-0")
    method = "f-spc"
    metrics = json.loads(ctx.metrics_path(method).read_text())
    arrays = dict(np.load(ctx.refined_model_path(method)))
    for theta_probe, moved in ((arrays["theta"], False), (arrays["theta"] * (1 + 1e-3), True)):
        read = {**arrays, "theta_probe": theta_probe}
        monkeypatch.setattr(evaluate, "load_model", lambda *_, read=read: read)
        record = evaluate._rounding_probe(ctx, method, evaluate.method_model(ctx, method), metrics, _InProcess())
        assert record["rounding_probe_at"] == "its refine run's rerun θ"
        changes = record["rounding_probe_changes"]
        if moved:
            assert record["rounding_probe_change"] > 1e-6
            assert changes[record["rounding_probe_metric"]] == record["rounding_probe_change"]
            assert all(c > 0 for c in changes.values())
        else:
            assert record["rounding_probe_change"] == 0.0 and set(changes.values()) == {0.0}


def test_a_failed_second_evaluation_marks_every_number_of_the_controller_and_says_why(smoke_run):
    import spc_cli.stages.evaluate as evaluate

    class Failing:
        path = "in process"

        def run(self, fn, *args):
            raise NumericalError("the rounding probe's worker process failed: SolverError: infeasible")

    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, smoke_run / "data" / "smoke" / "seed-0")
    metrics = json.loads(ctx.metrics_path("tpc").read_text())
    record = evaluate._rounding_probe(ctx, "tpc", evaluate.method_model(ctx, "tpc"), metrics, Failing())
    assert math.isinf(record["rounding_probe_change"])
    assert set(record["rounding_probe_changes"].values()) == {math.inf}
    assert (
        record["rounding_probe_metric"].startswith("the probe's evaluation failed: ")
        and "infeasible" in (record["rounding_probe_metric"])
    )


def test_a_changed_number_is_relative_and_a_divergence_on_one_side_only_is_infinite():
    from spc_cli.stages.evaluate import relative_changes

    got = relative_changes(
        {"a": 2.0, "b": math.inf, "c": math.inf, "d": 1.0, "e": -4.0},
        {"a": 2.0 + 2e-6, "b": math.inf, "c": 3.0, "e": -4.0},
    )
    assert got["a"] == pytest.approx(1e-6, rel=1e-9)
    assert got["b"] == 0.0  # the same divergence on both sides
    assert math.isinf(got["c"]) and math.isinf(got["d"])  # diverged on one side only; missing on the other
    assert got["e"] == 0.0
