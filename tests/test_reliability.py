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

from .conftest import ROOT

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
        assert "run `spc collect" in result.stderr or "rerun `spc collect" in result.stderr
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
