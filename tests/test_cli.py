"""The CLI end to end on the smoke config, and bad input through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from tests.support.cli import assert_user_error, invoke, stage
from tests.support.common import SMOKE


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
