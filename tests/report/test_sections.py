"""The report's sections (spc_cli/report/sections/, spc_cli/report_facts.py): the paper's Table I claims as
each report and reports/index.md state them, what a report says differently by system (ReportFacts) and
each method's describing sentence, and the rounding probe's lines."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spc_cli.config import load_config
from spc_cli.methods import METHODS, base_method
from spc_cli.report import ReportContext
from spc_cli.report.sections import TABLE_I_CLAIMS, table_one_claims
from spc_cli.report.sections.methods import methods_section
from spc_cli.report_facts import LAYOUTS, ReportFacts
from spc_cli.stages.report import _write_index
from spc_cli.systems import SYSTEM_KINDS, build_task
from tests.support.common import PLUGINS, ROOT, SMOKE

# ---- The paper's Table I claims, as each report and reports/index.md state them: only seeds where both results
# count.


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


# ---- What a report says differently by system comes from the system kind (ReportFacts), and agrees with the task
# it describes; every method has its describing sentence in one place (sections/methods.py).


CONFIGS = {
    "linear": SMOKE,
    "quadrotor": ROOT / "configs" / "smoke-quadrotor.yaml",
    "python": PLUGINS / "msd.yaml",
}


def test_every_kind_supplies_its_report_facts():
    assert set(CONFIGS) == set(SYSTEM_KINDS)
    for name, path in CONFIGS.items():
        cfg = load_config(path)
        kind = cfg.system_kind
        facts = kind.report_facts(cfg.system)
        assert kind.name == name and facts.layout in LAYOUTS
        # the headline is V exactly where V is defined, and its reference the ceiling there, else the prior
        assert (facts.headline_metric == "deployment_cost") == kind.deployment_metric, name
        assert facts.gap_reference == ("ceiling" if kind.deployment_metric else "nominal"), name
        assert base_method(facts.summary_reference) in METHODS and set(facts.candidate_rivals) <= set(METHODS)
        assert bool(facts.prior) == cfg.has_prior, name  # the prior in words where there is one
        assert (facts.layout == "tracking") == kind.tracks_reference, name


def test_the_tracking_facts_are_the_tasks():
    cfg = load_config(CONFIGS["quadrotor"])
    facts, task = cfg.system_kind.report_facts(cfg.system), build_task(cfg)
    tracking = facts.tracking
    assert tracking is not None
    assert tracking.state_names == task.state_names and tracking.wind_rows == task.disturbance_rows
    assert tracking.parameter_names == task.model.names
    np.testing.assert_array_equal(np.array(tracking.theta_nominal), task.theta_nominal)
    assert [task.state_names[k] for k in tracking.attitude_rows] == ["roll", "pitch"]
    lags_and_gains = [task.model.names[k] for k in (*tracking.lag_parameters, *tracking.gain_parameters)]
    assert lags_and_gains == ["roll_lag", "pitch_lag", "roll_gain", "pitch_gain"]
    assert tracking.dt_s == cfg.system.dt_s and f"all {len(task.state_names)} rows of W̄" in facts.preview_note
    assert "the prior:" in facts.prior and bool(tracking.prior_mismatch) != cfg.system.prior_is_the_plant


def test_a_layout_has_exactly_its_own_facts():
    with pytest.raises(ValueError, match="layout"):
        ReportFacts(layout="sideways")
    with pytest.raises(ValueError, match="tracking layout needs its TrackingFacts"):
        ReportFacts(layout="tracking")


def test_the_methods_section_reads_the_system_from_its_facts():
    # the same frames under other facts: the preview's rows, the prior and the model's note are the facts'
    plain = load_config(CONFIGS["python"])
    with_prior = [*plain.evaluate.methods, "nominal", "tpc+preview"]  # the plugin's prior and a preview, evaluated
    cfg = plain.model_copy(update={"evaluate": plain.evaluate.model_copy(update={"methods": with_prior})})
    per_seed = pd.DataFrame([(0, "tpc", "deployment_cost", 1.0)], columns=["seed", "method", "metric", "value"])
    diag = pd.DataFrame({"seed": [0], "method": [cfg.refine.methods[0]]})
    own = "\n".join(
        methods_section(ReportContext.create(cfg, cfg.system_kind.report_facts(cfg.system), per_seed, diag))
    )
    assert "W̄ in every row of the model (a preview" in own  # a plugin's noise may enter only some states
    assert "the physics prior θ_nominal, the plugin's `nominal_theta`." in own
    other = ReportFacts(preview_rows="the rows of a test", prior="a prior of a test.", model_note="A note of a test.")
    text = "\n".join(methods_section(ReportContext.create(cfg, other, per_seed, diag)))
    assert "W̄ in the rows of a test (a preview" in text and "θ_nominal, a prior of a test." in text
    assert text.endswith("A note of a test.\n")
    # with no +preview evaluated, no sentence on the preview
    none = "\n".join(methods_section(ReportContext.create(plain, other, per_seed, diag)))
    assert "+preview" not in none and "W̄ in the rows of a test" not in none


# ---- The rounding probe's lines: a reproducible result, a flat valley, two minima, and a reproduced finding of no
# minimum.


def test_report_states_whether_a_probed_method_is_reproducible():
    import pandas as pd

    from spc_cli.report.sections import rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [4, 5, 4],
            "method": ["r-spc", "r-spc", "f-spc"],
            "eta_times_path_lipschitz": [1e9, 50.0, 0.1],
            "rounding_probe_parameter_change": [2e-2, 1e-11, np.nan],
            "rounding_probe_deployment_change": [5e-2, 1e-10, np.nan],
        }
    )
    (line,) = rounding_probe_lines(diag)  # f-spc stayed below the limit: no probe, no line
    assert "on 2/2 seeds" in line and "On 1 of them (seed 4) a result moved by more than 0.1%" in line
    diag.loc[0, ["rounding_probe_parameter_change", "rounding_probe_deployment_change"]] = [1e-8, 1e-8]
    (line,) = rounding_probe_lines(diag)
    assert "No result moved by more than 0.1%" in line


def test_the_report_tells_a_flat_valley_from_two_minima_and_from_a_reproduced_finding_of_no_minimum():
    import pandas as pd

    from spc_cli.report.sections import rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [0, 1, 2, 3],
            "method": ["diffctrl"] * 4,
            "eta_times_path_lipschitz": [np.nan] * 4,
            "rounding_probe_parameter_change": [5e-2, 1e-1, 2e-3, 1e-12],
            "rounding_probe_deployment_change": [4e-4, 3e-3, 2e-2, 1e-12],
            "rounding_probe_objective_change": [1e-11, 2e-9, 3e-4, 0.0],
            "rounding_chaotic": [True, True, True, False],
            "no_minimum_reproduced": [False, False, True, False],
        }
    )
    (line,) = rounding_probe_lines(diag)
    assert "On seeds 0, 1, 2 the result moved by more than 1e-06" in line
    # seeds 0 and 1 moved at an equal objective (≤ 1e-6): a flat valley, with the largest of their changes
    assert (
        "On seeds 0, 1 the objective at the two results agrees to 2.0e-09 (relative) while θ moved by up to 1.0e-01"
        in line
    )
    assert "On seed 2 the rerun found no minimum in Θ either" in line and "differ by up to" not in line
    diag.loc[2, "no_minimum_reproduced"] = False
    (line,) = rounding_probe_lines(diag)
    assert "On seed 2 the two results' objectives differ by up to 3.0e-04" in line and "no minimum" not in line


def test_results_md_links_only_the_figures_drawn_and_drops_a_figure_section_left_empty():
    from spc_cli.report.sections.build import _linking_drawn_figures

    lines = ["## A", "![a](figures/a.png)", "", "text ![not a link](x)", "## Figures", "", "![b](figures/b.png)", ""]
    lines += ["![c](figures/c.png)", "", "## After", "![other](elsewhere/d.png)"]
    assert _linking_drawn_figures(lines, {"a.png": None, "b.png": None}) == [
        "## A", "![a](figures/a.png)", "", "text ![not a link](x)", "## Figures", "", "![b](figures/b.png)", "",
        "## After", "![other](elsewhere/d.png)",
    ]  # fmt: skip
    # a figure drawn outside the figure section does not keep an empty one
    assert _linking_drawn_figures(lines, {"a.png": None}) == [
        "## A", "![a](figures/a.png)", "", "text ![not a link](x)", "## After", "![other](elsewhere/d.png)",
    ]  # fmt: skip


def test_a_sweeps_results_are_the_median_and_interquartile_range_over_seeds_per_override_value():
    from spc_cli.report.sweep import long_form, sweep_results

    rows = [
        {"label": f"refine.tau={tau}", "seed": seed, "status": "ok", "error": "", "values": {"refine.tau": str(tau)},
         "metrics": [("tpc", "deployment_cost", float(v)), ("f-spc", "deployment_cost", 10.0 * v)]}
        for tau, values in ((3, (1, 2, 3, 4)), (5, (1, 1, 1, np.inf)))
        for seed, v in enumerate(values)
    ]  # fmt: skip
    rows.append(
        {"label": "refine.tau=7", "seed": 0, "status": "failed", "error": "boom", "values": {"refine.tau": "7"}}
    )
    summary = long_form(rows, ["refine.tau"])
    assert list(summary.columns) == ["label", "refine.tau", "seed", "status", "method", "metric", "value", "error"]
    assert len(summary) == 2 * 4 * 2 + 1 and summary[summary.status == "failed"].error.tolist() == ["boom"]
    text = sweep_results(summary, ["refine.tau"], "x")
    assert "| 3 | 2.5 [1.75, 3.25] (4) | 25 [17.5, 32.5] (4) |" in text
    assert "| 5 | 1 [1, diverged] (4) |" in text  # a diverged seed is the worst value, in the spread
    assert "Failed: 1 tasks (refine.tau=7 seed 0)" in text and "| 7 |" not in text
