"""The rounding probe's second numeric path (spc_cli/stages/rounding.py): a worker process under another BLAS kernel,
importing this package, whose failures are numerical errors with its message; and computing beside the run it probes
(``OtherRounding.submit``): the worker works while this process does, one call at a time, and starting the probe
early changes none of its numbers."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import spc_cli.methods.step_rule as step_rule
import spc_cli.stages.evaluate as evaluate
import spc_cli.stages.rounding as rounding
from spc_cli.cli import app
from spc_cli.errors import NumericalError
from spc_cli.stages.rounding import OtherRounding, Pending, blas_kernels, other_kernel
from tests.support.common import SMOKE

# ---- The rounding probe's second numeric path: a worker process under another BLAS kernel (stages/rounding.py).


needs_another_kernel = pytest.mark.skipif(other_kernel() is None, reason="this BLAS offers no other kernel")


@needs_another_kernel
def test_the_worker_runs_another_blas_kernel_and_says_which():
    other = OtherRounding()
    try:
        theirs = other.run(blas_kernels)
        assert theirs and theirs != blas_kernels()
        assert other.path == f"BLAS kernel {'/'.join(theirs)} instead of {'/'.join(blas_kernels())}"
    finally:
        other.close()


@needs_another_kernel
def test_a_product_rounds_differently_in_the_worker():
    # the reason for the worker: a 64x64 product's last bits depend on the kernel (measured on this machine's
    # default kernel against Prescott); the same product in the parent is bit-identical run to run
    other = OtherRounding()
    try:
        ours, theirs = _product(), other.run(_product)
        assert np.array_equal(ours, _product())
        assert not np.array_equal(ours, theirs)
        np.testing.assert_allclose(theirs, ours, rtol=1e-12)
    finally:
        other.close()


def _product() -> np.ndarray:
    a = np.random.default_rng(3).normal(size=(64, 64))
    return a @ a.T


def test_the_worker_imports_this_package_not_a_checkout_in_the_working_directory(tmp_path, monkeypatch):
    # a folder named like the package in the working directory (a fresh clone of another version, say) must not
    # shadow the package this process runs
    (tmp_path / "spc_cli").mkdir()
    (tmp_path / "spc_cli" / "__init__.py").write_text("raise ImportError('the wrong spc_cli')\n")
    monkeypatch.chdir(tmp_path)
    other = OtherRounding()
    try:
        assert other.run(os.getcwd) == str(tmp_path)
    finally:
        other.close()


def test_a_failure_in_the_worker_is_a_numerical_error_with_its_message():
    other = OtherRounding()
    try:
        with pytest.raises(NumericalError, match="ValueError: math domain error"):
            other.run(_fails)
        assert other.run(int, "7") == 7  # the worker goes on serving after a failed call
    finally:
        other.close()


def _fails():
    import math

    return math.log(-1.0)


# ---- The probe beside the run

#: how long the worker's call waits for the parent's sign before it gives up (only a broken submit reaches it)
PATIENCE_S = 60.0


def _wait_for(path: str) -> str:
    """In the worker: wait until ``path`` exists (the parent writes it after ``submit`` returned)."""
    deadline = time.monotonic() + PATIENCE_S
    while time.monotonic() < deadline:
        if Path(path).exists():
            return "seen"
        time.sleep(0.01)
    return "never seen"


def test_submit_returns_while_the_worker_computes_and_the_result_waits_for_it(tmp_path):
    sign = tmp_path / "sign"
    other = OtherRounding()
    try:
        pending = other.submit(_wait_for, str(sign))  # returns at once: the worker waits for the sign
        sign.write_text("go")  # written by this process after submit returned, while the worker waits
        assert pending.result() == "seen" and pending.result() == "seen"  # kept after the first wait
        assert other.run(int, "7") == 7  # the next call goes through once the first was taken
    finally:
        other.close()


def test_one_call_at_a_time_and_a_failure_reaches_its_result(tmp_path):
    other = OtherRounding()
    try:
        pending = other.submit(int, "8")
        with pytest.raises(RuntimeError, match="still computing the previous call"):
            other.submit(int, "9")
        assert pending.result() == 8
        failing = other.submit(int, "not a number")
        with pytest.raises(NumericalError, match="ValueError"):
            failing.result()
        with pytest.raises(NumericalError, match="ValueError"):  # kept: asked again, the same failure
            failing.result()
        assert other.run(int, "10") == 10  # the worker goes on serving
    finally:
        other.close()


def _stage(stage: str, data: Path, *methods: str) -> None:
    args = [stage, "--config", str(SMOKE), "--seed", "0", "--data-root", str(data), "--quiet"]
    result = CliRunner().invoke(app, args + [a for m in methods for a in ("--method", m)])
    assert result.exit_code == 0, result.stderr


@pytest.fixture(scope="module")
def upstream(tmp_path_factory) -> Path:
    """The smoke config's seed 0 up to its scenarios (each test copies it: the stages it runs are its own)."""
    data = tmp_path_factory.mktemp("upstream")
    for stage in ("collect", "identify", "build-scenarios"):
        _stage(stage, data)
    return data


def _copy(upstream: Path, data: Path) -> Path:
    shutil.copytree(upstream, data)
    return data


def _run(upstream: Path, root: Path, monkeypatch, early: bool) -> tuple[Path, dict[str, list]]:
    """Refine f-spc (one start) and the ceiling (several), then evaluate both, with the probe started before each
    run (as the stages do: which calls started early is recorded) or after it (the early start switched off)."""
    started: dict[str, list] = {"refine": [], "evaluate": []}
    if early:  # spy on the early starts, as they are
        start_rerun, start_probe = step_rule.started_rerun, evaluate._start_probe

        def spy_rerun(inputs, problem):
            handle = start_rerun(inputs, problem)
            started["refine"].append((inputs.method.model, handle))
            return handle

        def spy_probe(ctx, method, source, other):
            handle = start_probe(ctx, method, source, other)
            started["evaluate"].append((method, handle))
            return handle

        monkeypatch.setattr(step_rule, "started_rerun", spy_rerun)
        monkeypatch.setattr(evaluate, "_start_probe", spy_probe)
    else:  # the probe after the run, as before it computed beside it
        monkeypatch.setattr(step_rule, "started_rerun", lambda inputs, problem: None)
        monkeypatch.setattr(evaluate, "_start_probe", lambda *args: None)
    data = _copy(upstream, root / ("early" if early else "late"))
    for stage in ("refine", "evaluate"):
        _stage(stage, data, "f-spc", "ceiling")  # one start, and several (rerun from the kept one)
    monkeypatch.undo()
    return data / "smoke" / "seed-0", started


def test_the_probe_started_beside_the_run_gives_the_same_numbers_as_after_it(upstream, tmp_path, monkeypatch):
    (early, started) = _run(upstream, tmp_path, monkeypatch, True)
    (late, none) = _run(upstream, tmp_path, monkeypatch, False)
    # refine started f-spc's rerun before its run and not the ceiling's (from the start it keeps, after it);
    # evaluate started both controllers' second evaluations before their first
    assert [(m, isinstance(h, Pending)) for m, h in started["refine"]] == [("f-spc", True), ("ceiling", False)]
    assert [(m, isinstance(h.pending, Pending)) for m, h in started["evaluate"]] == [("f-spc", True), ("ceiling", True)]
    assert none == {"refine": [], "evaluate": []}
    for method in ("f-spc", "ceiling"):
        ours, theirs = (
            json.loads((d / "refine" / method / "manifest.json").read_text())["diagnostics"] for d in (early, late)
        )
        probed = {k: v for k, v in ours.items() if k.startswith("rounding_probe_")}
        assert probed and probed == {k: theirs[k] for k in probed}, method
        a, b = (np.load(d / "refine" / method / "model.npz") for d in (early, late))
        assert np.array_equal(a["theta_probe"], b["theta_probe"]) and np.array_equal(a["theta"], b["theta"])
        ours, theirs = (json.loads((d / "evaluate" / method / "metrics.json").read_text()) for d in (early, late))
        probed = {k: v for k, v in ours.items() if k.startswith("rounding_probe_")}
        assert probed and probed == {k: theirs[k] for k in probed}, method


def test_a_worker_that_cannot_start_marks_each_controllers_probe_failed_and_the_stage_finishes(
    upstream, tmp_path, monkeypatch
):
    data = _copy(upstream, tmp_path / "data")
    monkeypatch.setattr(rounding, "_import_path", lambda: ["/nonexistent"])  # the worker cannot import its loop
    _stage("evaluate", data, "tpc")
    metrics = json.loads((data / "smoke" / "seed-0" / "evaluate" / "tpc" / "metrics.json").read_text())
    assert metrics["rounding_probe_metric"].startswith("the probe's evaluation failed: ")
    assert metrics["rounding_probe_change"] == float("inf")
