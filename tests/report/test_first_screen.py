"""The report's first screen (results.md) and the facts behind it (headline.csv): the paired test is scipy's
one-sided Wilcoxon signed-rank test, every number of the committed reports' first screens and of a plugin's is
a fact of its headline.csv and every fact recomputes from per_seed.csv and diagnostics.csv, each first screen fits
one screen, and a plugin's report says nothing that does not apply to it."""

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
from spc_cli.report.aggregation import quantile
from spc_cli.report.comparisons import wilcoxon_lower_p
from spc_cli.report.formatting import format_gap, format_number, format_value
from spc_cli.report.tables import PAPER_TABLE_I, paper_column
from tests.support.common import PLUGINS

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
