"""For the people who use it: the README does what it says (its plugin walkthrough and Python example run as
written, outside the repo; a smoke run in a clean clone leaves git status empty), `spc show`, sweeps on
Dask, quiet output and progress on stderr."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.common import PLUGINS, ROOT, SMOKE

# ---- The README does what it says: its plugin walkthrough and its Python example run as written, outside the repo.


README = (ROOT / "README.md").read_text()
SPC = Path(sys.executable).with_name("spc")


def section(title: str) -> str:
    start = README.index(f"## {title}")
    end = README.find("\n## ", start + 1)
    return README[start : end if end > 0 else None]


def blocks(text: str) -> list[tuple[str, str, str]]:
    """(language, code, the text before it) of every fenced block of ``text``."""
    found, position = [], 0
    for match in re.finditer(r"```(\w+)\n(.*?)```", text, re.S):
        found.append((match.group(1), textwrap.dedent(match.group(2)), text[position : match.start()]))
        position = match.end()
    return found


def run_shell_line(line: str, cwd: Path) -> subprocess.CompletedProcess:
    """One README command; ``spc`` is the installed script of this environment (the README's venv)."""
    words = line.split()
    assert words[0] == "spc", line
    return subprocess.run([str(SPC), *words[1:]], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_the_plugin_walkthrough_runs_as_written_outside_the_repo(tmp_path):
    assert ROOT not in tmp_path.parents
    written = []
    for language, code, before in blocks(section("Bring your own system")):
        if language in ("python", "yaml"):
            # the file the step names: the last `folder/file.ext` in backticks before the block
            name = re.findall(r"`([\w./-]+\.(?:py|yaml))`", before)[-1]
            (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / name).write_text(code)
            written.append(name)
        elif language == "sh":
            assert written == ["my-system/plant.py", "my-system/my-system.yaml"]
            for line in code.strip().splitlines():
                result = run_shell_line(line.split("#")[0].strip(), tmp_path)
                assert result.returncode == 0, (line, result.stderr)
                assert "Traceback" not in result.stderr
    folder = tmp_path / "data" / "my-system" / "report"
    report = (folder / "results.md").read_text() + (folder / "details.md").read_text()
    assert "nominal (physics prior)" in report and "F-SPC" in report
    assert "seed-1: seed 1" in result.stdout  # `spc show` of the experiment folder: both seeds, one heading each
    # editing the plugin makes the next run recompute instead of reusing the old trajectories
    plant = tmp_path / "my-system" / "plant.py"
    plant.write_text(plant.read_text().replace("0.01 * noise", "0.02 * noise"))
    again = run_shell_line("spc collect --config my-system/my-system.yaml --seed 0", tmp_path)
    assert again.returncode == 0 and "up to date" not in again.stderr


def test_the_python_example_runs_as_written(tmp_path):
    (tmp_path / "configs").mkdir()
    shutil.copy(SMOKE, tmp_path / "configs" / "smoke.yaml")
    [(language, code, _)] = blocks(section("From Python"))
    assert language == "python"
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert "data/smoke/report/results.md" in result.stdout
    assert "deployment_cost" in result.stdout and "gradient_mapping_norm" in result.stdout
    assert (tmp_path / "data" / "smoke" / "seed-1" / "evaluate" / "tpc" / "metrics.json").is_file()


def test_a_smoke_run_in_a_clean_clone_leaves_git_status_empty(tmp_path):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True, timeout=120)
    result = subprocess.run(
        [str(SPC), "run", "--config", "configs/smoke.yaml", "--seeds", "0", "-q"], cwd=clone, capture_output=True
    )
    assert result.returncode == 0, result.stderr
    assert (clone / "data" / "smoke" / "report" / "results.md").is_file()
    status = subprocess.run(["git", "status", "--porcelain"], cwd=clone, capture_output=True, text=True, check=True)
    assert status.stdout == ""


# ---- For the people who use it: their own system through the CLI, `spc show`, sweeps on Dask, quiet output.


PLUGIN = PLUGINS / "msd.yaml"
runner = CliRunner()


def test_show_lists_every_stage_and_its_numbers(tmp_path):
    run = tmp_path / "run"
    for stage in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    result = runner.invoke(app, ["show", str(run)])
    assert result.exit_code == 0
    lines = result.stdout.splitlines()
    assert lines[0].startswith(f"{run}: seed 0")
    assert [ln.split()[0] for ln in lines[1:]] == ["collect", "identify", "build-scenarios"]
    assert "pred_mse_test=" in result.stdout and "theta_emp_at_rounding_level=True" in result.stdout
    (run / "identify" / "model.npz").write_bytes(b"tampered")
    changed = runner.invoke(app, ["show", str(run)]).stdout
    assert "identify" in changed and "CHANGED" in changed and "rerun this stage" in changed
    (run / "scenarios" / "scenarios.npz").unlink()
    assert "build-scenarios" in (gone := runner.invoke(app, ["show", str(run)]).stdout) and "MISSING" in gone
    empty = runner.invoke(app, ["show", str(tmp_path / "nothing")])
    assert empty.exit_code == 2 and "not a run directory" in empty.stderr


def test_progress_goes_to_stderr_and_quiet_prints_only_errors(tmp_path):
    run = tmp_path / "run"
    for stage in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    methods = ["u-spc", "f-spc", "plan-only"]  # not the config's order: the log follows the order asked for
    ask = [arg for m in methods for arg in ("-m", m)]
    loud = runner.invoke(app, ["refine", "--config", str(SMOKE), "--workdir", str(run), *ask])
    assert loud.exit_code == 0 and loud.stdout == ""
    # off a terminal: one line per method, in a stable order, and no progress lines
    lines = loud.stderr.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == [f"[smoke seed 0] refine {m}" for m in methods], lines
    assert not any(re.search(r"\d+/\d+", line) for line in lines), lines  # no "k/total" progress lines
    again = runner.invoke(app, ["refine", "--config", str(SMOKE), "--workdir", str(run), *ask])
    assert again.stderr.strip().splitlines() == [f"[smoke seed 0] refine {m}: up to date" for m in methods]
    quiet = runner.invoke(app, ["refine", "--config", str(SMOKE), "--workdir", str(run), "-m", "cw-reg", "-q"])
    assert quiet.exit_code == 0 and quiet.stdout == "" and quiet.stderr == ""
    failing = runner.invoke(app, ["evaluate", "--config", str(SMOKE), "--workdir", str(run), "-q"])
    assert failing.exit_code == 2 and failing.stdout == ""
    assert failing.stderr.count("\n") == 1 and failing.stderr.startswith("spc: error: ")


def test_sweep_on_a_local_cluster_equals_sequential_runs(tmp_path):
    from spc_cli.stages.sweep import run_task, sweep_tasks

    raw = yaml.safe_load(PLUGIN.read_text())
    raw["evaluate"]["methods"] = ["tpc", "f-spc", "u-spc"]
    raw["refine"]["methods"] = ["f-spc", "u-spc"]
    config = tmp_path / "sweep.yaml"
    config.write_text(yaml.safe_dump(raw))
    result = runner.invoke(
        app,
        [
            "sweep",
            "--config",
            str(config),
            "--seeds",
            "0",
            "--set",
            "refine.tau=2,4",
            "--set",
            "system.params.fail_at_step=null,5",
            "--data-root",
            str(tmp_path / "d"),
            "--workers",
            "2",
        ],
    )
    assert result.exit_code == 3  # one combination's plant breaks down: reported, the rest finish
    sweep = tmp_path / "d" / "msd-plugin" / "sweep"
    summary = pd.read_csv(sweep / "summary.csv")  # long form: a row per task, controller and metric
    assert list(summary.columns[:4]) == ["label", "refine.tau", "system.params.fail_at_step", "seed"]
    tasks = summary.drop_duplicates(["label", "seed"])
    assert len(tasks) == 4
    failed = tasks[tasks.status == "failed"]
    assert set(failed.label.str.contains("fail_at_step=5")) == {True} and len(failed) == 2
    assert failed.error.str.contains("plant broke down at step 5").all()
    ok = summary[summary.status == "ok"]
    assert set(ok.metric) == {"deployment_cost", "rmse", "cl_cost"} and ok.groupby("label").size().nunique() == 1
    results = (sweep / "results.md").read_text()
    assert "Failed: 2 tasks" in results and results.count("\n| 2 | null | ") == 3  # a row in each metric's table
    shown = runner.invoke(app, ["show", str(sweep)]).stdout.splitlines()  # one line per task that wrote anything
    assert len(shown) == len({p.parents[1] for p in sweep.rglob("seed-0/*/manifest.json")}) >= 2
    assert all(" seed 0: " in line and " outputs, " in line for line in shown), shown
    assert "seed 0: FAILED" in result.stderr
    # the ok tasks equal the same chains run sequentially in this process
    for task in sweep_tasks(raw, str(config), [0], {"refine.tau": [2, 4]}):
        seq = run_task(task, str(config), str(tmp_path / "seq"))
        assert seq["status"] == "ok"
        label = f"{task['label']},system.params.fail_at_step=null"
        for method in ("tpc", "f-spc", "u-spc"):
            swept = json.loads((sweep / label / "seed-0" / "evaluate" / method / "metrics.json").read_text())
            sequential = json.loads((Path(seq["workdir"]) / "evaluate" / method / "metrics.json").read_text())
            for key in ("deployment_cost", "rmse", "cl_cost", "control_effort", "pred_mse"):
                assert swept[key] == sequential[key], (method, key)
