"""The CLI (spc_cli/cli.py, __main__.py): its help, quiet output, bad input through the CLI (one line, exit 2,
nothing written), --seeds and --set on every command, `spc show` of an experiment folder, the reports read
at a glance, and its conventions: a mistyped method, seed lists, where a quick run writes, interrupts."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.cli import assert_user_error, invoke, stage
from tests.support.common import ROOT, SMOKE


def test_help_names_every_stage():
    result = invoke("--help")
    for name in ("collect", "identify", "build-scenarios", "refine", "evaluate", "report", "run"):
        assert name in result.stdout
    assert "Writes: identify/model.npz" in invoke("identify", "--help").stdout


def test_quiet_prints_nothing(tmp_path):
    result = stage("collect", tmp_path / "run")
    assert result.exit_code == 0 and result.stdout == "" and result.stderr == ""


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
    block = text.split("**Findings**", 1)[1].split("\n\n", 2)[1]
    return [line for line in block.splitlines() if line.startswith("- ")]


@pytest.mark.end_to_end
def test_reports_read_at_a_glance(smoke_run, tmp_path):
    import re

    from spc_cli import report as rp

    text = (smoke_run / "reports" / "smoke" / "results.md").read_text()
    findings = _findings(text)
    assert 1 <= len(findings) <= 5 and text.index("**Findings**") < text.index("[details.md](details.md)")
    assert len(text.splitlines()) <= 60 and "## Methods" not in text  # one screen; the rest in details.md
    text += (smoke_run / "reports" / "smoke" / "details.md").read_text()
    assert not re.search(r"\d{6,}\.\d", text)  # no unformatted floats
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("|---"):
            header_cells = [c.strip() for c in line.strip("|").split("|")]
            # plain words, not snake_case (parameter names are set as `code`)
            assert not any(re.fullmatch(r"[a-z]+(_[a-z0-9]+)+", c) for c in header_cells), line
    assert "−" in rp.format_change(0.5) and rp.format_change(1.25) == "+25.0%" and rp.format_change(50.0) == "×50"
    assert rp.format_median_iqr(3.0, 3.0, 3.0, 1) == "3" and rp.format_median_iqr(3.0, 2.5, 3.5, 3) == "3 [2.5, 3.5]"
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
    single = (tmp_path / "one" / "details.md").read_text()
    table = single[single.index("| method |") : single.index("\n\n", single.index("| method |"))]
    assert "[" not in table  # one seed: a value, not an interquartile range of one


# ---- Nothing is wrong silently: a mistyped method, seed lists, overrides, the run options every command takes, an
# interrupt at start-up.


runner = CliRunner()


def prepare(tmp_path):
    run = tmp_path / "run"
    for name in ("collect", "identify", "build-scenarios"):
        assert runner.invoke(app, [name, "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    return run


def test_a_mistyped_method_is_refused_and_nothing_is_written(tmp_path):
    run = prepare(tmp_path)
    for command, name in (("refine", "fspc"), ("evaluate", "f_spc"), ("refine", "f-spc@lipshitz")):
        res = runner.invoke(app, [command, "--config", str(SMOKE), "--workdir", str(run), "-m", name])
        assert res.exit_code == 2, (command, name, res.stderr)
        assert res.stderr.count("\n") == 1 and f"--method: got {name!r}" in res.stderr and "f-spc" in res.stderr
    assert not (run / "refine").exists() and not (run / "evaluate").exists()


def test_empty_or_gappy_seed_lists_are_refused(tmp_path):
    for seeds in ("", "0,,1", "3-1", "a"):
        res = runner.invoke(app, ["collect", "--config", str(SMOKE), "--seeds", seeds])
        assert res.exit_code == 2 and res.stderr.startswith("spc: error: --seeds: got"), (seeds, res.stderr)


def test_a_quick_run_writes_under_data_only_and_no_index(tmp_path, monkeypatch):
    # run as a new user would, from a checkout-like folder: nothing may land in reports/ (make reproduce's
    # committed output) and no index.md is rebuilt unless asked
    shutil.copy(SMOKE, tmp_path / "smoke.yaml")
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "index.md").write_text("committed\n")
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["run", "--config", "smoke.yaml", "--seeds", "0", "--no-figures", "-q"])
    assert res.exit_code == 0, res.stderr
    assert (tmp_path / "data" / "smoke" / "report" / "results.md").exists()
    assert sorted(p.name for p in (tmp_path / "reports").iterdir()) == ["index.md"]
    assert (tmp_path / "reports" / "index.md").read_text() == "committed\n"
    assert not (tmp_path / "data" / "smoke" / "index.md").exists()
    asked = runner.invoke(
        app, ["report", "--config", "smoke.yaml", "--seeds", "0", "--out", "x/smoke", "--index", "--no-figures", "-q"]
    )
    assert asked.exit_code == 0 and "- [smoke](smoke/results.md)" in (tmp_path / "x" / "index.md").read_text()


def test_cli_conventions_version_short_help_module_and_one_line_usage_errors():
    import subprocess
    import sys

    from spc_cli import __version__

    def spc(*args):
        return subprocess.run([sys.executable, "-m", "spc_cli", *args], capture_output=True, text=True, cwd=ROOT)

    assert spc("--version").stdout.strip() == f"spc {__version__}"
    assert "Usage" in spc("-h").stdout and "--method" in spc("refine", "-h").stdout
    for args in (("refine", "--bogus"), ("collect", "--config", str(SMOKE), "--seed", "-1"), ("nosuch",)):
        res = spc(*args)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and res.stderr.startswith("spc: error: "), args
        assert "Traceback" not in res.stderr


def test_overrides_take_list_values_and_refuse_broken_yaml():
    import pytest as _pytest

    from spc_cli.errors import ConfigError
    from spc_cli.stages.sweep import parse_overrides

    assert parse_overrides(["cost.Q=[10,1]"]) == {"cost.Q": [[10, 1]]}
    assert parse_overrides(["cost.Q=[10,1],[1,1]", "refine.tau=5,10"]) == {
        "cost.Q": [[10, 1], [1, 1]],
        "refine.tau": [5, 10],
    }
    with _pytest.raises(ConfigError, match=r"--set: .*not a YAML value"):
        parse_overrides(["cost.Q=[10,1"])
    res = runner.invoke(app, ["sweep", "--config", str(SMOKE), "--set", "cost.Q=[10,1", "--seeds", "0"])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr


def test_set_overrides_a_field_on_every_command_and_the_manifest_records_it(tmp_path):
    import json

    base = tmp_path / "base"
    changed = tmp_path / "changed"
    for name in ("collect", "identify"):
        assert runner.invoke(app, [name, "--config", str(SMOKE), "--workdir", str(base), "-q"]).exit_code == 0
        res = runner.invoke(
            app, [name, "--config", str(SMOKE), "--workdir", str(changed), "--set", "data.horizon=8", "-q"]
        )
        assert res.exit_code == 0, res.stderr
    manifest = json.loads((changed / "identify" / "manifest.json").read_text())
    assert manifest["overrides"] == ["data.horizon=8"]
    assert json.loads((base / "identify" / "manifest.json").read_text())["overrides"] == []
    assert manifest["config_hash"] != json.loads((base / "identify" / "manifest.json").read_text())["config_hash"]
    import pandas as pd

    assert pd.read_parquet(changed / "collect" / "trajectories.parquet")["t"].max() == 8  # the override took
    # the changed run is a run of its own: without the override its outputs are stale, not silently reused
    stale = runner.invoke(app, ["build-scenarios", "--config", str(SMOKE), "--workdir", str(changed)])
    assert stale.exit_code == 2 and stale.stderr.count("\n") == 1
    assert "other settings (data.horizon: 8 -> 12); the earliest stage they change is collect" in stale.stderr
    # run and report take it too, and the report's regenerate command carries it
    root = tmp_path / "d"
    args = [
        "--config",
        str(SMOKE),
        "--seed",
        "0",
        "--data-root",
        str(root),
        "--set",
        "refine.tau=3",
        "--no-figures",
        "-q",
    ]
    assert runner.invoke(app, ["run", *args]).exit_code == 0
    assert runner.invoke(app, ["report", *args]).exit_code == 0
    own = root / "smoke" / "refine.tau=3"  # a run with a --set item a stage reads has its own folder
    assert "--set 'refine.tau=3'" in (own / "report" / "results.md").read_text()
    assert json.loads((own / "seed-0" / "refine" / "f-spc" / "manifest.json").read_text())["overrides"] == [
        "refine.tau=3"
    ]
    assert not (root / "smoke" / "seed-0").exists()


@pytest.mark.parametrize(
    ("item", "pattern"),
    [
        ("nosuch.key=1", "nosuch"),
        ("refine.tau=5,10", "one value per --set here"),
        ("refine.tau", "expected field.path=value"),
        ("refine.tau=[1", "not a YAML value"),
        ("refine.tau=-3", "refine.tau"),
    ],
)
def test_a_bad_set_is_one_line_and_writes_nothing(tmp_path, item, pattern):
    for command in ("collect", "run", "report"):
        res = runner.invoke(app, [command, "--config", str(SMOKE), "--data-root", str(tmp_path / "d"), "--set", item])
        assert res.exit_code == 2 and res.stderr.count("\n") == 1, (command, res.stderr)
        assert res.stderr.startswith("spc: error: ") and pattern in res.stderr, (command, res.stderr)
    assert not (tmp_path / "d").exists()


def test_every_command_takes_the_same_run_options(tmp_path):
    from spc_cli.cli import app as cli

    commands = {c.name or c.callback.__name__: c for c in cli.registered_commands}
    for name in ("collect", "identify", "build-scenarios", "refine", "evaluate", "report", "run"):
        text = runner.invoke(app, [name, "--help"]).stdout
        for option in ("--seed", "--seeds", "--workdir", "--data-root", "--set"):
            assert option in text, (name, option)
    assert "--force" in runner.invoke(app, ["sweep", "--help"]).stdout and "sweep" in commands
    # --data-root moves a stage's default run directory; --seed picks one seed of run/report
    root = tmp_path / "elsewhere"
    assert (
        runner.invoke(app, ["collect", "--config", str(SMOKE), "--seed", "4", "--data-root", str(root), "-q"]).exit_code
        == 0
    )
    assert (root / "smoke" / "seed-4" / "collect" / "trajectories.parquet").is_file()
    # --help lists every refine method and every disturbance treatment, from the one list that defines them
    from spc_cli.methods import DISTURBANCE_TREATMENTS, REFINE_METHODS

    refine_help = " ".join(runner.invoke(app, ["refine", "--help"]).stdout.split())
    evaluate_help = " ".join(runner.invoke(app, ["evaluate", "--help"]).stdout.split())
    assert all(m in refine_help for m in REFINE_METHODS) and "@lipschitz" in refine_help
    assert all(f"+{t}" in evaluate_help for t in DISTURBANCE_TREATMENTS)
    # typer's shell completion is there
    assert "--show-completion" in runner.invoke(app, ["--help"]).stdout


@pytest.mark.parametrize("delay_s", [0.05, 0.6])
def test_an_interrupt_at_start_up_or_while_compiling_is_one_line(tmp_path, delay_s):
    # counted from the moment the handlers are installed (the readiness line), so the signal never races the
    # interpreter's own start-up: at 0.05 s the package is still importing (scipy, numba); at 0.6 s it is loading
    # or compiling kernels
    import os
    import signal
    import subprocess
    import sys
    import time

    from spc_cli.__main__ import READY_LINE, READY_VARIABLE

    proc = subprocess.Popen(
        [sys.executable, "-m", "spc_cli", "run", "--config", str(SMOKE), "--data-root", str(tmp_path / "d")],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, READY_VARIABLE: "1"},
    )
    assert proc.stderr is not None
    assert proc.stderr.readline().strip() == READY_LINE
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, err)
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert [line for line in err.splitlines() if line.startswith("spc:")] == [err.strip().splitlines()[-1]]
    assert err.strip().splitlines()[-1].startswith("spc: interrupted")


def test_help_explains_each_method_suffix_and_treatment_from_the_registry_and_shows_flags_as_flags():
    from spc_cli.methods import METHODS, REFINE_METHODS, TREATMENT_SUMMARIES

    def flat(*args):
        return " ".join(runner.invoke(app, [*args, "--help"]).stdout.split())

    refine_help, evaluate_help = flat("refine"), flat("evaluate")
    for m in REFINE_METHODS:  # each method by name with its one line, in plain words
        assert METHODS[m].summary and f"{m} {METHODS[m].summary}" in refine_help, m
    assert "<method>@lipschitz the method under the paper's constant step η = 1/L̂_∇" in refine_help
    assert "<method>@<value> one point of a method's sweep (CW-Reg, PC-DiffCtrl" in refine_help
    for m in ("tpc", "nominal", "oracle"):
        assert f"{m} {METHODS[m].summary}" in evaluate_help, m
    for t, text in TREATMENT_SUMMARIES.items():
        assert f"+{t} {text}" in evaluate_help, t
    top = runner.invoke(app, ["--help"]).stdout
    commands = {c.name or c.callback.__name__ for c in app.registered_commands}
    for name in commands:  # a flag is a flag, not a value of type <bool>; no help line is cut short
        text = runner.invoke(app, [name, "--help"]).stdout
        assert "<bool>" not in text and "…" not in text and "list[str]" not in text, name
        assert "--force" not in text or "--force " in text
    listed = top.split("Commands:")[1]  # each command's line: its help's first paragraph, whole
    assert "<bool>" not in top and "..." not in listed and "…" not in listed
    assert "θ_TPC by least squares: the paper's equation (4)." in " ".join(top.split())
