"""configs/quadrotor-paper.yaml: TPC's row lies in the paper's range on every seed.

The values the paper leaves open (noise, split, tilt bound, Q) were chosen for TPC's numbers alone:
its one-step prediction MSE within ×3 of the paper's 1.5e-3, its RMSE within ×1.5 of 0.199 m. This
runs the stages for TPC only, on the config's 3 seeds, and checks both on each.
"""

from __future__ import annotations

import json

from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.common import ROOT

CONFIG = ROOT / "configs" / "quadrotor-paper.yaml"
PAPER_PRED_MSE, PAPER_RMSE = 1.5e-3, 0.199  # Table I, TPC's column
TPC_ONLY = [
    "--set",
    "refine.methods=[]",
    "--set",
    "refine.lipschitz_ablation=false",
    "--set",
    "refine.rounding_probe=false",
    "--set",
    "evaluate.methods=[tpc]",
]


def test_tpc_under_the_papers_conditions_is_within_the_papers_range_on_every_seed(tmp_path):
    runner = CliRunner()
    common = ["--config", str(CONFIG), "--seeds", "0,1,2", "--data-root", str(tmp_path), "-q", *TPC_ONLY]
    for stage in ("collect", "identify", "build-scenarios", "refine", "evaluate"):
        result = runner.invoke(app, [stage, *common])
        assert result.exit_code == 0, result.output
    for seed in (0, 1, 2):
        metrics = json.loads(
            (tmp_path / "quadrotor-paper" / f"seed-{seed}" / "evaluate" / "tpc" / "metrics.json").read_text()
        )
        assert PAPER_PRED_MSE / 3 <= metrics["pred_mse"] <= PAPER_PRED_MSE * 3, (seed, metrics["pred_mse"])
        assert PAPER_RMSE / 1.5 <= metrics["rmse"] <= PAPER_RMSE * 1.5, (seed, metrics["rmse"])
