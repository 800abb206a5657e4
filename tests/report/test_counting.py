"""What counts and how it is counted (spc_cli/report/counting.py, aggregation.py): the report's findings, win
counts, gaps closed and verdicts take only results that count (and are not rounding-chaotic), with one tie
tolerance, a gap closed that is n/a over a tiny denominator, a ceiling that is called local where a model in
Θ beats it, a diverged evaluation printed as such; and the aggregation over seeds on hand-made tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from spc_cli import report as rp
from spc_cli.config import parse_config
from spc_cli.report import ReportContext, aggregate, format_median_iqr, gap_closed
from spc_cli.report.comparisons import compare
from spc_cli.report.sections.candidates import candidates_section
from spc_cli.report.sections.regulation import findings
from spc_cli.report.sections.summary import first_screen, versus
from spc_cli.report.sections.what_counts import ceiling_lines, what_counts_section
from tests.support.common import SMOKE

SEEDS = (0, 1, 2)
METHODS = ["f-spc", "cw-reg", "iter-ls", "ar-ls", "ceiling"]
CONTROLLERS = ["tpc", *METHODS, "oracle"]


def config(seeds_share: float = 1.0):
    """The smoke benchmark with a few methods, F-SPC's @lipschitz reading and no sweep."""
    raw = yaml.safe_load(SMOKE.read_text())
    raw["refine"]["methods"] = list(METHODS)
    raw["refine"]["cw_reg"] = {"lambda": 1.0}
    raw["refine"]["lipschitz_ablation"] = ["f-spc"]
    raw["evaluate"]["methods"] = list(CONTROLLERS)
    raw["report"] = {"seeds": list(SEEDS), "candidate_goal": {"seeds_share": seeds_share}}
    return parse_config(raw)


def frames(V: dict[str, list[float]], counts: dict[str, list[bool]] | None = None, **columns):
    """(per_seed, diag) by hand: V per controller and seed (V / V_TPC beside it); every refine run converged and
    counts unless ``counts`` says otherwise (then it stopped at its iteration limit); ``columns`` are extra diag
    columns {name: {method: per-seed values}}."""
    counts = counts or {}
    rows = []
    for method, values in V.items():
        for seed, v in zip(SEEDS, values, strict=True):
            rows.append((seed, method, "deployment_cost", v))
            rows.append((seed, method, "V_rel_tpc", v / V["tpc"][seed]))
    per_seed = pd.DataFrame(rows, columns=["seed", "method", "metric", "value"])
    diag_rows = []
    for method in [*METHODS, "f-spc@lipschitz"]:
        for k, seed in enumerate(SEEDS):
            ok = counts.get(method, [True] * len(SEEDS))[k]
            row = {
                "seed": seed,
                "method": method,
                "stop_reason": "converged" if ok else "iteration-limit",
                "result_counts": ok,
                "rounding_chaotic": False,
                "theta_emp_at_rounding_level": True,
                "theta_relative_change": 0.01,
            }
            for name, by_method in columns.items():
                if method in by_method:
                    row[name] = by_method[method][k]
            diag_rows.append(row)
    return per_seed, pd.DataFrame(diag_rows)


def verdict(lines: list[str]) -> str:
    """The candidates section's verdict line."""
    return next(line for line in lines if line.startswith("**Verdict**"))


def context(cfg, per_seed, diag) -> ReportContext:
    """The report's context of these frames (the gap closed rows added to per_seed), with the kind's facts."""
    return ReportContext.create(cfg, cfg.system_kind.report_facts(cfg.system), per_seed, diag)


def summary_section(ctx: ReportContext) -> list[str]:
    """The first screen's lines (the regulation layout's: no Table I)."""
    return first_screen(ctx, []).lines


def against_tpc(ctx: ReportContext, controller: str) -> str:
    """A controller against TPC in V, as the first screen words it."""
    return versus(ctx, compare(ctx.data, "deployment_cost", controller, "tpc"))


def with_gaps(cfg, per_seed, diag):
    return context(cfg, per_seed, diag).data.per_seed


BASE = {
    "tpc": [10.0, 10.0, 10.0],
    "f-spc": [5.0, 5.0, 5.0],  # the lowest V, but stopped at its iteration limit (below)
    "cw-reg": [9.0, 9.0, 11.0],
    "iter-ls": [9.5, 9.5, 9.5],
    "ar-ls": [8.0, 8.0, 8.0],
    "ceiling": [4.0, 4.0, 4.0],
    "oracle": [3.0, 3.0, 3.0],
    "f-spc@lipschitz": [9.9, 9.9, 9.9],
}


def test_a_result_that_does_not_count_is_no_best_refinement_no_win_and_marked_in_the_table():
    cfg = config()
    per_seed, diag = frames(BASE, {"f-spc": [False] * 3})
    summary = "\n".join(summary_section(context(cfg, per_seed, diag)))
    best = next(line for line in summary.splitlines() if "best refinement" in line)
    assert "**AR-LS**" in best and "F-SPC" not in best  # F-SPC's 0.5× does not count
    paper = next(line for line in summary.splitlines() if "paper's surrogate" in line)
    assert "no result that counts (stopped at its iteration limit)" in paper
    lines = findings(context(cfg, per_seed, diag.assign(
        spread_share_initial=0.2, theta_emp_distance=0.0, surrogate_final=1.0, surrogate_still_falling=False,
        boundary_fraction_final=0.0, theorem1_bound_holds=None, transfer_condition_holds=True,
        deployment_cost_fell=True, covered_by_theory=True)))  # fmt: skip
    assert any(line.startswith("**F-SPC**: no result counts on any of the 3 seeds") for line in lines)
    assert not any(line.startswith("**F-SPC**: V is") for line in lines)
    marks = context(cfg, per_seed, diag).data.marks(CONTROLLERS)
    assert marks == {"f-spc": rp.NOT_COUNTED_MARK}
    table = rp.metrics_table(
        rp.aggregate(with_gaps(cfg, per_seed, diag)), CONTROLLERS, ["deployment_cost"], marks=marks
    )
    assert "| F-SPC‡ | 5 |" in table and "| CW-Reg | 9 [9, 10] |" in table
    # counted, the same F-SPC is the best refinement
    per_seed, diag = frames(BASE)
    summary = "\n".join(summary_section(context(cfg, per_seed, diag)))
    assert "**F-SPC** (also the best refinement of θ)" in summary


def test_a_candidates_win_needs_a_result_that_counts():
    cfg = config(seeds_share=1.0)
    # AR-LS is below TPC and iter-LS on every seed, but its alternation did not converge on seed 2
    per_seed, diag = frames(BASE, {"ar-ls": [True, True, False]})
    lines = candidates_section(context(cfg, per_seed, diag))
    row = next(line for line in lines if line.startswith("| AR-LS"))
    assert row.startswith("| AR-LS‡ |") and "| 2/2 (of 3) | 2/2 (of 3) |" in row and row.endswith("| 2/3 |")
    assert "none of the candidates meets it" in verdict(lines)
    # a seed whose result does not count is no win, and no evidence of being never worse either
    misses = "never worse than TPC on 2/3 seeds, not all; lower than TPC on 2/3 seeds, not 3; lower than iter-LS on 2/3"
    assert f"- AR-LS misses it: {misses} seeds, not 3." in lines
    per_seed, diag = frames(BASE)
    lines = candidates_section(context(cfg, per_seed, diag))
    assert "met by AR-LS." in verdict(lines) and not any("AR-LS misses it" in line for line in lines)


def test_the_share_of_results_that_count():
    cfg = config()
    counts = {"f-spc": [False] * 3, "ar-ls": [True, True, False], "f-spc@lipschitz": [False] * 3}
    # CW-Reg converged on seed 1 but its rounding probe found it chaotic: its result counts there, its numbers not
    per_seed, diag = frames(BASE, counts, rounding_chaotic={"cw-reg": [False, True, False]})
    text = "\n".join(what_counts_section(context(cfg, per_seed, diag)))
    # 6 refine runs × 3 seeds; results that count: CW-Reg 3, iter-LS 3, AR-LS 2, ceiling 3 = 11 of 18, 11 of the
    # methods' 15; numbers that count: one fewer (CW-Reg's seed 1)
    assert "| 11/18 (61%) | 10/18 (56%) |" in text and "| 11/15 (73%) | 10/15 (67%) |" in text
    assert "| CW-Reg | 3/3 | 2/3 | converged 3/3 | its numbers rounding-chaotic (the result counts) 1/3 |" in text
    assert "| F-SPC @lipschitz | 0/3 | 0/3 | iteration-limit 3/3 | stopped at its iteration limit 3/3 |" in text
    assert "| TPC | 3/3 | 3/3 | closed form (least squares) | |" in text
    assert "printed `diverged`" not in text  # no controller diverged: no sentence about it


def test_one_tie_tolerance_for_every_lower_than():
    assert not rp.lower(10.0 * (1 - 1e-9), 10.0) and rp.lower(10.0 * (1 - 2e-6), 10.0)
    assert not rp.lower(np.inf, 10.0) and rp.lower(10.0, np.inf) and not rp.lower(np.inf, np.inf)
    assert not rp.lower(np.nan, 10.0) and not rp.lower(10.0, np.nan)
    cfg = config()
    tied = {**BASE, "cw-reg": [10.0 * (1 - 1e-9)] * 3}  # equal to TPC to 1e-9 relative: not lower
    per_seed, diag = frames(tied)
    assert rp.lower_count(*(per_seed[(per_seed.method == m) & (per_seed.metric == "deployment_cost")]
                            .set_index("seed").value for m in ("cw-reg", "tpc"))) == (0, 3)  # fmt: skip
    ctx = context(cfg, per_seed, diag)
    assert "lower on 0/3 seeds" in against_tpc(ctx, "cw-reg")
    assert "lower on 3/3 seeds" in against_tpc(ctx, "ar-ls")


def test_the_gap_closed_is_na_over_a_tiny_denominator_and_states_its_seed_count():
    # TPC within 1e-4 (relative) of the reference: below GAP_MIN_SHARE, no multiple of that gap is printed
    tiny = rp.gap_closed(pd.Series([10.0, 10.0]), pd.Series([12.0, 9.99]), pd.Series([10.0 - 1e-3, 9.98]))
    assert np.isnan(tiny.iloc[0]) and tiny.iloc[1] == pytest.approx(0.5)
    cfg = config()
    per_seed, diag = frames({**BASE, "ceiling": [10.0 - 1e-3, 10.0 - 1e-3, 6.0]})
    cells = context(cfg, per_seed, diag).data.cells
    # seed 2 alone has a gap (10 − 6): F-SPC closes (10 − 5)/4 there
    assert cells[("f-spc", "gap_closed")] == "125% (n = 1)"
    per_seed, diag = frames({**BASE, "ceiling": [10.0 - 1e-3] * 3})
    cells = context(cfg, per_seed, diag).data.cells
    assert cells[("f-spc", "gap_closed")] == "n/a (gap below 0.1% of TPC's 3/3)"
    per_seed, diag = frames(BASE, {"cw-reg": [True, True, False]})
    cells = context(cfg, per_seed, diag).data.cells
    assert cells[("cw-reg", "gap_closed")] == "17% (n = 2)"  # seed 2 (−17%) does not count
    assert cells[("ar-ls", "gap_closed")] == "33% (n = 3)"
    per_seed, diag = frames(BASE, {"ceiling": [True, True, False]})
    cells = context(cfg, per_seed, diag).data.cells
    assert cells[("cw-reg", "gap_closed")] == "17% (n = 2)"  # nor does a reference that does not count
    assert cells[("ar-ls", "gap_closed")] == "33% (n = 2)"


def test_the_ceiling_is_called_local_exactly_where_a_model_in_theta_beats_it():
    cfg = config()
    per_seed, diag = frames(BASE)
    assert ceiling_lines(context(cfg, per_seed, diag)) == []
    # the oracle (θ_true, not in the search) and iter-LS (least squares, not in Θ) below it say nothing
    per_seed, diag = frames({**BASE, "iter-ls": [3.5, 9.5, 9.5]})
    assert ceiling_lines(context(cfg, per_seed, diag)) == []
    # a tie is no win
    per_seed, diag = frames({**BASE, "cw-reg": [9.0, 4.0 * (1 - 1e-9), 11.0]})
    assert ceiling_lines(context(cfg, per_seed, diag)) == []
    per_seed, diag = frames({**BASE, "cw-reg": [9.0, 3.9, 11.0], "f-spc": [3.8, 5.0, 5.0]})
    (line,) = ceiling_lines(context(cfg, per_seed, diag))
    assert line.startswith("**The ceiling is local** on seeds 0, 1:")
    assert "seed 0: F-SPC V 3.8 against 4; the ceiling's run: converged" in line and "seed 1: CW-Reg V 3.9" in line
    assert "seed 2" not in line
    text = "\n".join(what_counts_section(context(cfg, per_seed, diag)))
    assert "**The ceiling is local**" in text


def test_an_oracle_below_a_ceiling_of_another_draw_is_said_with_its_reasons():
    # BASE: the oracle (3) below the ceiling (4) on every seed. On the ceiling's own draw nothing is said (θ_true
    # may lie outside Θ); optimized on a draw of its own, the report says so, seed by seed, and calls it not local
    raw = yaml.safe_load(SMOKE.read_text())
    assert raw["refine"]["ceiling"]["separate_draw"] is False
    cfg = config()
    per_seed, diag = frames({**BASE, "oracle": [3.0, 4.0, 3.5]})
    assert ceiling_lines(context(cfg, per_seed, diag)) == []
    apart = cfg.model_copy(
        update={
            "refine": cfg.refine.model_copy(
                update={"ceiling": cfg.refine.ceiling.model_copy(update={"separate_draw": True})}
            )
        }
    )
    (line,) = ceiling_lines(context(apart, per_seed, diag))
    assert line.startswith("On seeds 0, 2 ")
    assert "seed 0: 3 against 4; seed 2: 3.5 against 4" in line and "seed 1" not in line
    assert "a deployment draw of its own" in line and "θ_true need not lie in Θ" in line
    assert "local" not in line


def test_a_diverged_evaluation_prints_as_diverged_and_is_the_worst_value():
    assert rp.format_median_iqr(np.inf, 1.0, np.inf, 3) == "diverged" and rp.format_value(np.inf) == "diverged"
    assert rp.format_change(np.inf) == "diverged" and rp.format_gap(-np.inf) == "diverged"
    assert rp.format_ratio(np.inf) == "diverged" and rp.format_number(np.inf) == "n/a"
    cfg = config()
    per_seed, diag = frames({**BASE, "cw-reg": [np.inf, 9.0, 9.0], "iter-ls": [np.inf] * 3})
    ctx = context(cfg, per_seed, diag)
    results = ctx.data.results.set_index(["method", "metric"])
    assert np.isposinf(results.loc[("cw-reg", "deployment_cost"), "mean"])
    assert np.isnan(results.loc[("cw-reg", "deployment_cost"), "std"])
    assert results.loc[("cw-reg", "deployment_cost"), "median"] == 9.0
    cells = ctx.data.cells
    assert cells[("cw-reg", "deployment_cost")] == "diverged on 1/3 seeds (median 9)"
    assert cells[("iter-ls", "deployment_cost")] == "diverged"
    table = rp.metrics_table(ctx.data.results, CONTROLLERS, ["deployment_cost"], cells=cells)
    assert "inf" not in table and "| iter-LS | diverged |" in table
    # a diverged seed is a valid worst value: never lower than TPC
    assert "lower on 2/3 seeds" in against_tpc(ctx, "cw-reg")
    assert "printed `diverged`" in "\n".join(what_counts_section(ctx))


def test_a_reproduced_unbounded_finding_counts_while_its_chaotic_crossing_stays_out_of_the_numbers():
    cfg = config()
    # F-SPC ran unbounded on every seed; on seeds 1 and 2 its θ at the crossing is rounding-chaotic. On seed 1 the
    # probe's rerun found no minimum either (the finding reproduces); on seed 2 it found one
    per_seed, diag = frames(
        BASE,
        rounding_chaotic={"f-spc": [False, True, True], "cw-reg": [True, False, False]},
        no_minimum_reproduced={"f-spc": [True, True, False], "cw-reg": [False] * 3},
        stop_reason={"f-spc": ["unbounded"] * 3},
    )
    rows = {(int(r["seed"]), r["method"]): r for r in diag.to_dict("records")}
    assert [rp.counts(rows[(s, "f-spc")]) for s in SEEDS] == [True, True, False]
    assert [rp.numbers_count(rows[(s, "f-spc")]) for s in SEEDS] == [True, False, False]
    # a converged result that is chaotic counts as a result (it ended by a test that counts), not by its numbers
    assert rp.counts(rows[(0, "cw-reg")]) and not rp.numbers_count(rows[(0, "cw-reg")])
    # so does an unbounded one in rounds (an on-policy method's), whose flights then diverged
    on_policy = {**rows[(1, "f-spc")], "stop_reason": "1 rounds: unbounded ×1; update 1 failed: flights diverged"}
    assert rp.counts(on_policy) and not rp.counts({**on_policy, "no_minimum_reproduced": False})
    text = "\n".join(what_counts_section(context(cfg, per_seed, diag)))
    row = next(line for line in text.splitlines() if line.startswith("| F-SPC |"))
    assert row.startswith("| F-SPC | 2/3 | 1/3 | unbounded 3/3 |")
    assert "its numbers rounding-chaotic (the result counts) 1/3" in row
    assert "rounding-chaotic, and the rerun found a minimum 1/3" in row
    # the numbers: F-SPC's V enters the comparisons on seed 0 only
    assert rp.counted_mask(diag, ["f-spc"], SEEDS)["f-spc"].tolist() == [True, False, False]
    assert context(cfg, per_seed, diag).data.marks(CONTROLLERS) == {
        "f-spc": rp.NOT_COUNTED_MARK,
        "cw-reg": rp.NOT_COUNTED_MARK,
    }


def test_a_candidate_worse_than_tpc_beyond_noise_on_one_seed_misses_the_goal():
    cfg = config(seeds_share=0.6)
    # AR-LS lower than TPC and iter-LS on 2 of 3 seeds (the goal's share), but 5 % above TPC on seed 2
    per_seed, diag = frames({**BASE, "ar-ls": [8.0, 8.0, 10.5]})
    lines = candidates_section(context(cfg, per_seed, diag))
    row = next(line for line in lines if line.startswith("| AR-LS"))
    assert "| never worse than TPC (≤ 1.01×) |" in "\n".join(lines)
    assert "| 2/3 | 2/3 | 2/3 |" in row  # never worse, lower than TPC, lower than iter-LS
    assert "none of the candidates meets it" in verdict(lines) and "never worse than TPC (at most 1.01×" in verdict(
        lines
    )
    assert "- AR-LS misses it: never worse than TPC on 2/3 seeds, not all." in lines
    # seed by seed: its ratio to TPC, marked where its numbers do not count
    assert "| 2 | 1.05 |" in lines
    # within the noise allowance on seed 2 (0.5 % above TPC): never worse on every seed, and the goal is met
    per_seed, diag = frames({**BASE, "ar-ls": [8.0, 8.0, 10.05]})
    lines = candidates_section(context(cfg, per_seed, diag))
    assert "met by AR-LS." in verdict(lines)
    per_seed, diag = frames({**BASE, "ar-ls": [8.0, 8.0, 10.05]}, {"ar-ls": [True, False, True]})
    lines = candidates_section(context(cfg, per_seed, diag))
    assert f"| 1 | 0.8{rp.NOT_COUNTED_MARK} |" in lines and "none of the candidates meets it" in verdict(lines)


def test_how_runs_ended_counts_each_tail_once_whatever_its_numbers_hold():
    # PC-DiffCtrl's tail carries its KKT test's numbers, semicolons included: one tail per seed, not its pieces
    reasons = [
        f"1 rounds: converged ×1; constraint met at the KKT test: feasible, complementary and stationary (g = {g}, "
        f"λ = 0, μ = 10; projected ∇(f + λg) {s} × f's at the start ≤ 0.001)"
        for g, s in (("1e-06", "9.1e-07"), ("2e-06", "2.1e-08"))
    ]
    assert rp.stop_summary(reasons) == (
        "2 rounds over 2 seeds: converged ×2; constraint met at the KKT test: feasible, complementary and stationary 2/2"
    )


# ---- The report's aggregation keeps the config's method order, and a zero gap closes nothing (NaN, not ±inf).


def test_results_rows_keep_the_order_in_which_methods_and_metrics_first_appear():
    methods = ["tpc", "oracle", "f-spc", "cw-reg"]  # the config's order, not the alphabet's
    per_seed = pd.DataFrame(
        [(seed, method, metric, float(seed + k)) for seed in (0, 1) for k, method in enumerate(methods)
         for metric in ("V", "rmse")],
        columns=["seed", "method", "metric", "value"],
    )  # fmt: skip
    rows = aggregate(per_seed)
    assert list(rows["method"]) == [m for m in methods for _ in (0, 1)]
    assert list(rows["metric"]) == ["V", "rmse"] * len(methods)


def test_a_seed_without_a_gap_closes_nothing():
    # baseline = reference: no gap, whatever the method did (NaN, never a division by zero's ±inf)
    share = gap_closed(pd.Series([4.0, 4.0, 4.0]), pd.Series([3.0, 4.0, 5.0]), pd.Series([4.0, 4.0, 4.0]))
    assert share.isna().all()


# ---- The aggregation over seeds and the gap closed on a hand-made table.


def test_aggregation_over_seeds_on_a_hand_made_table():
    per_seed = pd.DataFrame(
        {
            "seed": [0, 1, 2, 0, 1, 2, 0],
            "method": ["a", "a", "a", "b", "b", "b", "c"],
            "metric": ["V"] * 7,
            "value": [1.0, 2.0, 4.0, 3.0, np.nan, 5.0, 7.0],
        }
    )
    rows = aggregate(per_seed).set_index("method")
    assert rows.loc["a", "mean"] == pytest.approx(7 / 3)
    assert rows.loc["a", "std"] == pytest.approx(np.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2))
    assert rows.loc["a", "median"] == 2.0 and rows.loc["a", "n_seeds"] == 3
    # a seed without a value is not counted: mean and sample std over the seeds that have one
    assert rows.loc["b", "n_seeds"] == 2 and rows.loc["b", "mean"] == 4.0
    assert rows.loc["b", "std"] == pytest.approx(np.sqrt(2.0))
    assert rows.loc["c", "std"] == 0.0 and format_median_iqr(7.0, 7.0, 7.0, 1) == "7"
    # the quartiles the tables print, numpy's linear interpolation over the seeds with a value
    assert (rows.loc["a", "q1"], rows.loc["a", "q3"]) == pytest.approx((1.5, 3.0))
    assert (rows.loc["b", "q1"], rows.loc["b", "q3"]) == pytest.approx((3.5, 4.5))
    # the gap closed: 1 at the reference, 0 at the baseline, negative when worse, undefined without a gap
    share = gap_closed(pd.Series([10.0, 10.0, 10.0, 3.0]), pd.Series([4.0, 10.0, 13.0, 6.0]), pd.Series([4.0] * 4))
    np.testing.assert_allclose(share.to_numpy()[:3], [1.0, 0.0, -0.5])
    assert np.isnan(share.iloc[3])


def test_a_number_the_evaluation_probe_moved_keeps_its_model_and_a_given_model_out_of_the_numbers():
    """The evaluate stage's probe folded into the diagnostics: a refine run whose controller (its +preview one
    too) moved a number beyond 1e-7 (a tenth of the 1e-6 standard) is rounding-chaotic in its evaluation (its
    result still counts), one below it is not; a given model that moved is out of the numbers on that seed only;
    the report says which, and why."""
    cfg = config()
    per_seed, diag = frames(BASE)
    probes = pd.DataFrame(
        [
            (0, "cw-reg", 3e-8, "rmse"),
            (1, "cw-reg", 2e-8, "rmse"),
            (1, "cw-reg+preview", 4e-5, "cl_cost"),  # the model's other controller moved
            (2, "f-spc", 5e-8, "deployment_cost"),
            (0, "f-spc", 2e-7, "deployment_cost"),  # within the 1e-6 standard, beyond its 1e-7 probe threshold
            (0, "tpc", 2e-6, "rmse"),  # a given model moved on seed 0
            (1, "tpc", 1e-15, "rmse"),
            (2, "tpc", 1e-15, "rmse"),
        ],
        columns=["seed", "controller", "change", "metric"],
    )
    folded = rp.with_evaluation_probe(diag, probes)
    rows = {(int(r["seed"]), r["method"]): r for r in folded.to_dict("records")}
    assert [rp.numbers_count(rows[(s, "cw-reg")]) for s in SEEDS] == [True, False, True]
    assert all(rp.counts(rows[(s, "cw-reg")]) for s in SEEDS)  # the result counts; its numbers do not
    assert rows[(1, "cw-reg")]["evaluation_probe_metric"] == "cw-reg+preview: cl_cost"
    assert rows[(1, "cw-reg")]["evaluation_probe_change"] == 4e-5
    assert rp.numbers_count(rows[(2, "f-spc")]) and not rp.numbers_count(rows[(0, "f-spc")])
    mask = rp.counted_mask(folded, ["tpc", "oracle", "cw-reg"], SEEDS)
    assert mask["tpc"].tolist() == [False, True, True] and mask["oracle"].all()
    assert rp.counted(folded, "tpc", 0) is False and rp.counted(folded, "tpc", 1) is True
    assert (
        rp.not_counted_reason(rows[(1, "cw-reg")])
        == "its numbers rounding-chaotic in its evaluation (the result counts)"
    )
    # one phrase per reason (the report joins reasons with "; " and splits them on it)
    assert "rounding-chaotic in its evaluation" in rp.not_counted_reason(
        {**rows[(1, "cw-reg")], "result_counts": False}
    ).split("; ")
    text = "\n".join(what_counts_section(context(cfg, per_seed, folded)))
    assert "| TPC | 3/3 | 2/3 |" in text and "its evaluation rounding-chaotic 1/3" in text
    assert "evaluated again there at the rerun's θ" in text and "by at most 1e-07" in text
    # without the probe's record nothing changes, and the rule does not mention it
    assert rp.with_evaluation_probe(diag, probes.iloc[:0]).equals(diag)
    assert "evaluated again" not in "\n".join(what_counts_section(context(cfg, per_seed, diag)))
