"""The report's sections (spc_cli/report/sections/, spc_cli/report_facts.py): the paper's Table I claims as
each report and reports/index.md state them, what a report says differently by system (ReportFacts) and
each method's describing sentence, and the rounding probe's lines; the first screen (results.md) and the facts
behind it (headline.csv): the paired test is scipy's one-sided Wilcoxon signed-rank test, every number of the
committed reports' first screens and of a plugin's is a fact of its headline.csv and every fact recomputes from
per_seed.csv and diagnostics.csv, each first screen fits one screen, and a plugin's report says nothing that does
not apply to it."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy.stats import wilcoxon
from typer.testing import CliRunner

from spc_cli import report as rp
from spc_cli.cli import app
from spc_cli.config import load_config
from spc_cli.methods import METHODS, base_method
from spc_cli.report import ReportContext
from spc_cli.report.aggregation import quantile
from spc_cli.report.comparisons import wilcoxon_lower_p
from spc_cli.report.formatting import format_gap, format_number, format_value
from spc_cli.report.sections import TABLE_I_CLAIMS, table_one_claims
from spc_cli.report.sections.methods import methods_section
from spc_cli.report.tables import PAPER_TABLE_I, paper_column
from spc_cli.report_facts import LAYOUTS, ReportFacts
from spc_cli.stages.report import _write_index
from spc_cli.systems import SYSTEM_KINDS, build_task
from tests.support.common import PLUGINS, ROOT, SMOKE

# ---- Table I's claims, the facts a system kind supplies, each method's sentence, the probe's lines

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
    "gymnasium": ROOT / "configs" / "smoke-gym.yaml",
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
    assert "On seeds 0, 1, 2 the result moved by more than 1e-07" in line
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


# ---- The first screen (results.md) and the facts behind it (headline.csv)

REPORTS = Path(__file__).resolve().parents[2] / "reports"
COMMITTED = sorted(p.parent for p in REPORTS.glob("*/headline.csv"))
#: a number as the report prints it: a sign (− or -), digits, a decimal part, an exponent
NUMBER = re.compile(r"[−-]?\d+(?:\.\d+)?(?:e[+-]\d+)?")


# ---- The paired test and the quartiles.


def test_the_paired_test_is_scipys_one_sided_wilcoxon_on_the_log_ratios():
    # lower on every seed: the exact one-sided p is 2⁻ⁿ
    assert wilcoxon_lower_p(np.array([1.0, 2.0, 3.0]), np.array([2.0, 3.0, 4.0])) == pytest.approx(1 / 8)
    ten = np.arange(1.0, 11.0)
    assert wilcoxon_lower_p(ten * 0.9, ten) == pytest.approx(1 / 1024)
    # higher on every seed: p = 1; a mixed case is scipy's on the log ratios
    assert wilcoxon_lower_p(np.array([2.0, 3.0]), np.array([1.0, 2.0])) == pytest.approx(1.0)
    a, b = np.array([1.0, 5.0, 2.0, 7.0, 3.0]), np.array([2.0, 4.0, 3.0, 9.0, 2.5])
    expected = wilcoxon(np.log(a / b), alternative="less").pvalue
    assert wilcoxon_lower_p(a, b) == pytest.approx(expected, rel=1e-12)
    # ties (within the tie tolerance) leave the test; with nothing left there is nothing to test
    assert np.isnan(wilcoxon_lower_p(np.array([1.0, 2.0]), np.array([1.0, 2.0 * (1 + 1e-9)])))
    with_tie = wilcoxon_lower_p(np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 3.0, 4.0, 4.0]))
    assert with_tie == pytest.approx(1 / 8)
    # a diverged controller (+inf) is the worst value: never lower
    assert wilcoxon_lower_p(np.array([np.inf, np.inf]), np.array([1.0, 2.0])) == pytest.approx(1.0)


def test_the_quartiles_are_numpys_and_keep_a_diverged_value_infinite():
    values = [3.0, 1.0, 4.0, 1.5, 9.0]
    for q in (0.25, 0.5, 0.75):
        assert quantile(values, q) == pytest.approx(np.quantile(values, q))
    assert quantile([1.0, np.nan, 3.0], 0.5) == 2.0  # NaN: no value on that seed
    assert quantile([1.0, np.inf], 0.75) == np.inf and quantile([np.inf, np.inf], 0.5) == np.inf
    assert quantile([-np.inf, 0.5], 0.25) == -np.inf  # a diverged gap closed
    assert np.isnan(quantile([], 0.5))


# ---- Every number on a first screen is a fact of headline.csv, and every fact recomputes.


def _first_screen(text: str) -> list[str]:
    """results.md's lines before its link to the details."""
    lines = text.splitlines()
    end = next(k for k, line in enumerate(lines) if "[details.md](details.md)" in line)
    return lines[:end]


def _tokens(*texts: str) -> set[str]:
    return set(NUMBER.findall(" ".join(texts)))


def _row_tokens(row: pd.Series) -> set[str]:
    """Every number a first screen may print of one headline.csv row, as it prints it."""
    n = len(row.seeds.split(";")) if row.seeds else 0
    texts = [format_number(row["median"]), format_value(row.q1), format_value(row.q3)]
    texts += [format_number(row.value_median), format_value(row.value_q1), format_value(row.value_q3)]
    texts += [str(int(row.lower)), str(n), str(int(row.n_seeds)), f"{row.p_value:.3g}", str(int(row.gap_n))]
    texts += [format_gap(row.gap_median), format_gap(row.gap_q1), format_gap(row.gap_q3)]
    return _tokens(*texts)


def _diagnostic_tokens(diag: pd.DataFrame) -> set[str]:
    """The paper's surrogate's counts a finding quotes from diagnostics.csv: θ_emp at rounding, unbounded runs."""
    first = diag.drop_duplicates("seed")
    texts = [f"{int(first.theta_emp_at_rounding_level.astype(bool).sum())}/{len(first)}"]
    for model in ("f-spc",):
        stops = diag.loc[diag.method == model, "stop_reason"].astype(str)
        texts.append(f"{int((stops == 'unbounded').sum())}/{len(stops)}")
    return _tokens(*texts)


def _check_numbers(folder: Path) -> None:
    headline = pd.read_csv(folder / "headline.csv", dtype={"seeds": str}).fillna({"seeds": ""})
    labels = {rp.method_label(c): c for c in headline.controller}
    screen = _first_screen((folder / "results.md").read_text())
    diag_tokens = _diagnostic_tokens(pd.read_csv(folder / "diagnostics.csv"))
    findings = [line for line in screen if line.startswith("- ")]
    assert 1 <= len(findings) <= 5, findings
    for line in findings:
        named = [labels[b] for b in re.findall(r"\*\*([^*]+)\*\*", line) if b in labels]
        assert named, line
        allowed = set().union(*(_row_tokens(r) for _, r in headline[headline.controller.isin(named)].iterrows()))
        said = _tokens(line.replace("η = 1/L̂_∇", ""))
        assert said <= allowed | diag_tokens, (line, sorted(said - allowed - diag_tokens))
    results = pd.read_csv(folder / "results.csv")
    header = ""
    for line in screen:
        if not line.startswith("|"):
            header = ""
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if not header:
            header = cells[0]  # "controller": the headline and the treatments' tables; "method": Table I
            continue
        if line.startswith("|---"):
            continue
        label = cells[0].rstrip("‡")
        if header == "controller":  # the row's facts
            frame = headline[headline.controller == labels[label]]
            allowed = set().union(*(_row_tokens(r) for _, r in frame.iterrows()))
            said = _tokens(*cells[1:])
            assert said <= allowed | {"1"}, (line, sorted(said - allowed))
        else:  # Table I beside the paper's: our medians (results.csv) and the paper's numbers
            controller = next(c for c in rp.TABLE_I_METHODS if rp.method_label(c) == label)

            def median(metric: str, c: str = controller) -> float:
                r = results[(results.method == c) & (results.metric == metric)]
                return float(r["median"].iloc[0])

            theirs = PAPER_TABLE_I["rmse"][paper_column(controller)][0]
            assert cells[1] == format_value(median("rmse")) and cells[2] == f"{theirs:g}", line
            assert cells[3] == f"{median('rmse') / median('rmse', 'tpc'):.3g}", line
            assert cells[5] == format_value(median("pred_mse")), line


def _recompute(folder: Path) -> None:
    """headline.csv from per_seed.csv and diagnostics.csv, by the counting rule and plain numpy and scipy."""
    headline = pd.read_csv(folder / "headline.csv", dtype={"seeds": str}).fillna({"seeds": ""})
    per_seed, diag = pd.read_csv(folder / "per_seed.csv"), pd.read_csv(folder / "diagnostics.csv")
    for _, row in headline.iterrows():
        table = per_seed[per_seed.metric == row.metric].pivot(index="seed", columns="method", values="value")
        pair = list(dict.fromkeys([row.controller, row.baseline]))
        mask = rp.counted_mask(diag, pair, table.index)
        both = table[pair].where(mask.to_numpy()).dropna()
        assert row.seeds == ";".join(map(str, both.index)), row.controller
        if not len(both):
            continue
        c, b = both[row.controller].to_numpy(), both[row.baseline].to_numpy()
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = c / b
        finite = np.isfinite(ratio).all()
        if finite:
            np.testing.assert_allclose(
                [row["median"], row.q1, row.q3],
                np.quantile(ratio, [0.5, 0.25, 0.75]),
                rtol=1e-9,
                err_msg=row.controller,
            )
            np.testing.assert_allclose(row.value_median, np.median(c), rtol=1e-9)
        assert row.lower == int(np.sum(c < b - 1e-6 * np.abs(b))), row.controller
        if row.controller != row.baseline:
            differences = np.log(ratio)[~(np.abs(c - b) <= 1e-6 * np.abs(b))]
            expected = wilcoxon(differences, alternative="less").pvalue if differences.size else np.nan
            np.testing.assert_allclose(row.p_value, expected, rtol=1e-9, equal_nan=True, err_msg=row.controller)
        gaps = per_seed[(per_seed.metric == "gap_closed") & (per_seed.method == row.controller)].value.dropna()
        if row.controller != row.baseline and len(gaps):
            assert row.gap_n == len(gaps) and row.gap_median == pytest.approx(np.median(gaps), rel=1e-9)


@pytest.mark.parametrize("folder", COMMITTED, ids=[f.name for f in COMMITTED])
def test_every_number_on_a_committed_first_screen_is_a_fact_that_recomputes_from_the_csvs(folder):
    _check_numbers(folder)
    _recompute(folder)
    assert len((folder / "results.md").read_text().splitlines()) <= 60  # one screen


def test_the_committed_reports_are_all_checked():
    assert {f.name for f in COMMITTED} == {p.parent.name for p in REPORTS.glob("*/results.md")}


# ---- A plugin's report with three methods, no disturbance treatment and no truth.

#: sentences that apply to another experiment, never to a plugin with no treatment, no truth and no
#: @lipschitz reading (each was in such a report once)
NOT_HERE = (
    "make reproduce",
    "no disturbance treatment",
    "the disturbance enters every state",
    "+preview",
    "+DOB",
    "use the truth",
    "oracle",
    "ceiling",
    "†",
    "V / V(oracle)",
    "gap closed",
    "@lipschitz",
    "so it would go further",
    "not run",
)


@pytest.fixture(scope="module")
def plugin_report(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("plugin")
    raw = yaml.safe_load((PLUGINS / "msd.yaml").read_text())
    raw["refine"]["methods"] = ["f-spc", "u-spc", "diffctrl"]
    raw["evaluate"]["methods"] = ["tpc", "f-spc", "u-spc", "diffctrl"]
    config = root / "three.yaml"
    config.write_text(yaml.safe_dump(raw))
    args = ["run", "--config", str(config), "--data-root", str(root / "d"), "--out", str(root / "rep")]
    result = CliRunner().invoke(app, [*args, "--no-figures", "-q"])
    assert result.exit_code == 0, result.stderr
    return root / "rep"


@pytest.mark.end_to_end
def test_a_plugins_report_says_nothing_that_does_not_apply_and_opens_with_one_short_screen(plugin_report):
    results, details = (plugin_report / "results.md").read_text(), (plugin_report / "details.md").read_text()
    for sentence in NOT_HERE:
        assert sentence not in results and sentence not in details, sentence
    screen = "\n".join(_first_screen(results))
    assert len(screen.split()) <= 400 and len(results.splitlines()) <= 60
    _check_numbers(plugin_report)
    _recompute(plugin_report)
    # its one stop that is not converged is named as what it is, and no converged run is "still falling"
    assert "iteration-limit 1/1" in details and "converged 1/1" in details


@pytest.mark.end_to_end
def test_a_treatment_is_compared_on_the_closed_loop_and_its_v_is_its_models(tmp_path):
    """V does not depend on the disturbance treatment: the headline shows it once per model, and the treatment
    on the closed-loop cost against the same model without one."""
    raw = yaml.safe_load((PLUGINS / "msd.yaml").read_text())
    raw["refine"]["methods"] = ["f-spc"]
    raw["evaluate"]["methods"] = ["tpc", "f-spc", "tpc+dob"]
    config = tmp_path / "dob.yaml"
    config.write_text(yaml.safe_dump(raw))
    args = ["run", "--config", str(config), "--data-root", str(tmp_path / "d"), "--out", str(tmp_path / "rep")]
    assert CliRunner().invoke(app, [*args, "--no-figures", "-q"]).exit_code == 0
    results = (tmp_path / "rep" / "results.md").read_text()
    headline = results.split("| controller | V", 1)[1].split("\n\n", 1)[0]
    assert "TPC+DOB" not in headline  # V once per model
    treatment = next(line for line in results.splitlines() if line.startswith("| TPC+DOB |"))
    facts = pd.read_csv(tmp_path / "rep" / "headline.csv", dtype={"seeds": str})
    row = facts[facts.controller == "tpc+dob"].iloc[0]
    assert (row.baseline, row.metric) == ("tpc", "cl_cost") and format_number(row["median"]) in treatment
    details = (tmp_path / "rep" / "details.md").read_text()
    dob = next(line for line in details.splitlines() if line.startswith("| TPC+DOB |"))
    assert "| as TPC |" in dob  # its V, V/V(TPC) and prediction error are TPC's


def test_the_early_stopping_sentence_needs_a_path_that_improved_early_and_lost_it():
    from spc_cli.report.sections.step_rule import early_improvement_lost

    fell_then_rose = pd.DataFrame({"deployment_cost": [10.0, 8.0, 9.0, 12.0]})
    rose_at_once = pd.DataFrame({"deployment_cost": [10.0, 11.0, 40.0]})  # linear-lag's F-SPC: V up from the start
    kept_it = pd.DataFrame({"deployment_cost": [10.0, 8.0, 7.0]})
    assert early_improvement_lost([fell_then_rose, rose_at_once, kept_it], "deployment_cost") == 1
    no_metric = pd.DataFrame({"deployment_cost": [np.nan, np.nan]})  # a tracking path records no V
    assert (
        early_improvement_lost([no_metric], "deployment_cost") == 0 and early_improvement_lost([kept_it], "rmse") == 0
    )


def test_the_evaluation_probe_line_names_the_marked_runs_and_why_each_moved():
    from spc_cli.report.sections import rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [0, 1, 0, 1],
            "method": ["r-spc", "r-spc", "cw-reg", "cw-reg"],
            "eta_times_path_lipschitz": [np.nan] * 4,
            "rounding_probe_parameter_change": [1e-12, 3e-5, 1e-12, 1e-12],
            "rounding_probe_deployment_change": [1e-12, 1e-8, 1e-12, 1e-12],
            "rounding_chaotic": [True, True, False, False],
            "evaluation_probe_change": [2.9e-5, 4e-6, 5e-8, 1e-12],
            "evaluation_probe_metric": ["r-spc: rmse", "r-spc: cl_cost", "cw-reg: rmse", "cw-reg: rmse"],
            "given_probe_change": [3e-15] * 4,
            "given_rounding_chaotic": [""] * 4,
        }
    )
    line = next(x for x in rounding_probe_lines(diag) if x.startswith("**Evaluation probe**"))
    assert "the largest change was 2.9e-05 (r-spc: rmse, seed 0); over the given models 3.0e-15" in line
    assert "2 runs moved a number beyond 1e-07 and are marked rounding-chaotic (R-SPC on seeds 0, 1)" in line
    assert "On 1 of them the rerun reproduced θ to 1e-07: there a closed loop amplified" in line
    assert "on 1 the rerun's θ itself moved by more than 1e-07." in line
    quiet = diag.assign(evaluation_probe_change=1e-9, rounding_chaotic=False)
    line = next(x for x in rounding_probe_lines(quiet) if x.startswith("**Evaluation probe**"))
    assert line.endswith("none beyond 1e-07, so every number reproduces beyond rounding.") and "amplified" not in line
