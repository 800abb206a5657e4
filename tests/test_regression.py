"""The committed reports/ must be what the code produces (stored reference, stated tolerance)."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from spc_cli.cli import app

from .conftest import ROOT

# Same code, same seeds, same machine class: results agree to rounding. The tolerance
# allows for BLAS differences across machines, far below any effect a report discusses.
RTOL = 1e-7


def run_and_compare(experiment: str, seeds: str, tmp_path) -> None:
    out = tmp_path / "report"
    result = CliRunner().invoke(
        app,
        [
            "run",
            "--config",
            str(ROOT / "configs" / f"{experiment}.yaml"),
            "--seeds",
            seeds,
            "--data-root",
            str(tmp_path / "data"),
            "--out",
            str(out),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.stderr
    stored = pd.read_csv(ROOT / "reports" / experiment / "per_seed.csv")
    fresh = pd.read_csv(out / "per_seed.csv")
    wanted = [int(s) for s in seeds.split(",")]
    stored = stored[stored.seed.isin(wanted)].reset_index(drop=True)
    pd.testing.assert_frame_equal(fresh, stored, rtol=RTOL, check_exact=False)


@pytest.mark.parametrize("experiment", ["linear-biased", "linear-lag"])
def test_seed0_reproduces_committed_report(experiment, tmp_path):
    run_and_compare(experiment, "0", tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["linear-biased", "linear-lag"])
def test_all_seeds_reproduce_committed_report(experiment, tmp_path):
    run_and_compare(experiment, "0,1,2", tmp_path)
