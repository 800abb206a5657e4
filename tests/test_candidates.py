"""Beyond the paper (issue 16): the candidates' gradients, the constraint at the solution, the held-out rule,
identification on plant data, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from spc_cli.artifacts import sha256_file
from spc_cli.cli import app
from tests.support.common import SMOKE

runner = CliRunner()


#: the smoke benchmark with rollout-diffctrl alone: a budget of 5 × 2 flights, 2 judge flights: 2 rounds
ROLLOUT_SETS = [
    "--set", "refine.methods=[rollout-diffctrl]", "--set", "refine.lipschitz_ablation=false",
    "--set", "refine.optimizer_by_method={}", "--set", "refine.cw_reg.sweep=[]",
    "--set", "evaluate.methods=[tpc,rollout-diffctrl]", "--set", "refine.onpolicy.updates=5",
    "--set", "refine.rollout_diffctrl.judge_flights=2",
]  # fmt: skip


def test_a_flight_budget_smaller_than_one_round_is_one_line_naming_the_field_and_writes_nothing(tmp_path):
    # the judge of θ_TPC and of one round (3 flights each) and its 2 training flights: 8 > the budget of 5 × 1
    sets = [
        *ROLLOUT_SETS,
        "--set",
        "refine.rollout_diffctrl.judge_flights=3",
        "--set",
        "refine.onpolicy.flights_per_update=1",
    ]
    res = runner.invoke(app, ["run", "--config", str(SMOKE), "--data-root", str(tmp_path / "d"), *sets])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "refine.rollout_diffctrl.judge_flights" in res.stderr and "budget of 5" in res.stderr
    assert not (tmp_path / "d").exists()


def test_rollout_diffctrl_never_reads_the_test_flights(tmp_path):
    """The held-out flights are the method's own: corrupting the test split of the collected flights (which only
    evaluate reads) leaves its refined θ and its trace exactly as they were."""
    sets = ROLLOUT_SETS
    results = []
    for corrupt in (False, True):
        run = tmp_path / f"run-{corrupt}"
        for stage in ("collect", "identify", "build-scenarios"):
            res = runner.invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(run), "-q", *sets])
            assert res.exit_code == 0, res.stderr
        if corrupt:
            path = run / "collect" / "trajectories.parquet"
            frame = pd.read_parquet(path)
            test_rows = frame["split"] == "test"
            assert test_rows.any()
            value_columns = [c for c in frame.columns if c[0] in "xu" and c[1:].isdigit()]
            frame.loc[test_rows, value_columns] = 1e6
            frame.to_parquet(path)
            # the collect manifest records the file's hash: restate it, so only the test rows differ
            manifest_path = path.parent / "manifest.json"
            manifest = json.loads(manifest_path.read_text())
            manifest["outputs"]["trajectories.parquet"] = sha256_file(path)
            manifest_path.write_text(json.dumps(manifest))
        res = runner.invoke(app, ["refine", "--config", str(SMOKE), "--workdir", str(run), "-q", "--force", *sets])
        assert res.exit_code == 0, res.stderr
        kept = np.load(run / "refine" / "rollout-diffctrl" / "model.npz")["theta"]
        diag = json.loads((run / "refine" / "rollout-diffctrl" / "manifest.json").read_text())["diagnostics"]
        assert diag["held_out_rounds"] >= 1  # rounds were optimized and judged, not only θ_TPC
        # every judged round's θ enters these: its judge cost and its test against the incumbent
        results.append((kept, diag["held_out_best_round_ratio"], diag["held_out_min_p_value"]))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    assert results[0][1:] == results[1][1:]


# ---- bad input -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("item", "field"),
    [
        ("refine.pc_diffctrl.epsilon=-0.1", "refine.pc_diffctrl.epsilon"),
        ("refine.rollout_diffctrl.trust_radius=0", "refine.rollout_diffctrl.trust_radius"),
        ("refine.rollout_diffctrl.judge_flights=1", "refine.rollout_diffctrl.judge_flights"),
        ("refine.rollout_diffctrl.test_level=0", "refine.rollout_diffctrl.test_level"),
        ("refine.rollout_diffctrl.test_level=1", "refine.rollout_diffctrl.test_level"),
    ],
)
def test_bad_candidate_settings_are_one_line_naming_the_field_and_write_nothing(tmp_path, item, field):
    res = runner.invoke(app, ["run", "--config", str(SMOKE), "--data-root", str(tmp_path / "d"), "--set", item])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert field in res.stderr
    assert not (tmp_path / "d").exists()
