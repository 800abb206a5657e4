"""The paper's Table I claims, as each report and reports/index.md state them: only seeds where both results count."""

from __future__ import annotations

import pandas as pd

from spc_cli.report.sections import TABLE_I_CLAIMS, table_one_claims
from spc_cli.stages.report import _write_index

RMSE = {  # seed -> the paper's ordering on seeds 0 and 1, F-SPC above TPC on seed 2
    0: {"tpc": 0.2, "cw-reg": 0.3, "diffctrl": 0.09, "f-spc+preview": 0.07, "u-spc+preview": 0.06},
    1: {"tpc": 0.2, "cw-reg": 0.3, "diffctrl": 0.09, "f-spc+preview": 0.07, "u-spc+preview": 0.06},
    2: {"tpc": 0.2, "cw-reg": 0.3, "diffctrl": 0.09, "f-spc+preview": 0.25, "u-spc+preview": 0.06},
}


def frames(diffctrl_counts: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    rows = []
    for seed, values in RMSE.items():
        for method, value in values.items():
            rows.append({"seed": seed, "method": method, "metric": "rmse", "value": value})
            # TPC predicts best on every seed
            rows.append(
                {"seed": seed, "method": method, "metric": "pred_mse", "value": 1e-3 if method == "tpc" else 2e-3}
            )
    diag = pd.DataFrame(
        [
            {
                "seed": seed,
                "method": method,
                "result_counts": diffctrl_counts or method != "diffctrl" or seed == 0,
                "rounding_chaotic": False,
            }
            for seed in RMSE
            for method in ("cw-reg", "diffctrl", "f-spc", "u-spc")
        ]
    )
    return pd.DataFrame(rows), diag


def verdicts(per_seed, diag) -> dict[str, tuple[str, int, int]]:
    table = table_one_claims(per_seed, diag)
    return {r.claim: (r.verdict, r.holds, r.seeds) for r in table.itertuples()}


def test_a_claim_holds_fails_or_is_mixed_by_the_seeds_where_both_results_count():
    got = verdicts(*frames())
    assert got["U-SPC's RMSE is below TPC's"] == ("holds", 3, 3)
    assert got["F-SPC's RMSE is below TPC's"] == ("mixed", 2, 3)
    assert got["U-SPC's RMSE is below F-SPC's"] == ("holds", 3, 3)
    assert got["DiffCtrl's RMSE is above F-SPC's"] == ("mixed", 2, 3)
    assert got["CW-Reg's RMSE is above TPC's"] == ("holds", 3, 3)
    assert got["TPC's prediction MSE is below DiffCtrl's"] == ("holds", 3, 3)
    assert len(got) == len(TABLE_I_CLAIMS)


def test_a_result_that_does_not_count_leaves_its_seeds_out_of_every_claim_on_it():
    got = verdicts(*frames(diffctrl_counts=False))  # DiffCtrl counts on seed 0 only
    assert got["DiffCtrl's RMSE is below TPC's"] == ("holds", 1, 1)
    assert got["DiffCtrl's RMSE is above F-SPC's"] == ("holds", 1, 1)
    assert got["F-SPC's RMSE is below TPC's"] == ("mixed", 2, 3)  # claims without DiffCtrl keep every seed


def test_a_tie_is_not_below():
    per_seed, diag = frames()
    per_seed.loc[(per_seed.method == "u-spc+preview") & (per_seed.metric == "rmse"), "value"] = 0.2 * (1 - 1e-9)
    assert verdicts(per_seed, diag)["U-SPC's RMSE is below TPC's"] == ("fails", 0, 3)


def test_the_index_says_in_which_experiments_each_claim_holds(tmp_path):
    for name, counts in (("ours", True), ("papers", False)):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "results.md").write_text("# results\n")
        per_seed, diag = frames(diffctrl_counts=counts)
        per_seed.to_csv(folder / "per_seed.csv", index=False)
        diag.to_csv(folder / "diagnostics.csv", index=False)
    _write_index(tmp_path)
    lines = (tmp_path / "index.md").read_text().splitlines()
    assert "| claim | ours | papers | holds in |" in lines
    assert "| U-SPC's RMSE is below TPC's | holds (3/3) | holds (3/3) | ours, papers |" in lines
    assert "| F-SPC's RMSE is below TPC's | mixed (2/3) | mixed (2/3) | none |" in lines
    assert "| DiffCtrl's RMSE is below TPC's | holds (3/3) | holds (1/1) | ours, papers |" in lines
    # and how many of each experiment's runs count: 4 methods × 3 seeds; in papers DiffCtrl counts on seed 0 only
    assert "| ours | 12/12 (100%) | 12/12 (100%) |" in lines and "| papers | 10/12 (83%) | 10/12 (83%) |" in lines


def test_the_index_tells_results_that_count_from_numbers_that_count(tmp_path):
    folder = tmp_path / "ours"
    folder.mkdir()
    (folder / "results.md").write_text("# results\n")
    per_seed, diag = frames()
    # CW-Reg converged on seed 1 but is rounding-chaotic there; F-SPC@lipschitz (a reading) stays out of the shares
    diag.loc[(diag.method == "cw-reg") & (diag.seed == 1), "rounding_chaotic"] = True
    diag = pd.concat([diag, diag[diag.method == "f-spc"].assign(method="f-spc@lipschitz", result_counts=False)])
    per_seed.to_csv(folder / "per_seed.csv", index=False)
    diag.to_csv(folder / "diagnostics.csv", index=False)
    _write_index(tmp_path)
    assert "| ours | 12/12 (100%) | 11/12 (92%) |" in (tmp_path / "index.md").read_text().splitlines()


def test_a_report_with_no_refine_method_is_refused_before_any_stage_writes(tmp_path):
    """The stages run a TPC-only study; a report of one (it compares refinements with TPC) is one line, exit 2."""
    from typer.testing import CliRunner

    from spc_cli.cli import app
    from tests.support.common import ROOT

    config = ROOT / "configs" / "smoke.yaml"
    sets = ["--set", "refine.methods=[]", "--set", "evaluate.methods=[tpc,oracle]"]
    for command in ("run", "report"):
        args = [command, "--config", str(config), "--seeds", "0", "--data-root", str(tmp_path / "data"), *sets]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2, result.output
        assert result.output.strip() == (
            f"spc: error: {config} (with --set refine.methods=[] --set evaluate.methods=[tpc,oracle]): "
            "refine.methods: got []; expected at least one method for a report (it compares refined models with "
            "TPC); collect, identify, build-scenarios, refine and evaluate run without one"
        )
        assert not (tmp_path / "data").exists()
