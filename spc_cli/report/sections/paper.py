"""The paper's Table I beside ours, and its claims on the seeds where both results count (also read by
reports/index.md, across experiments). Pure: frames or a report context in, lines out."""

from __future__ import annotations

import pandas as pd

from ..context import ReportContext
from ..counting import lower
from ..data import counted_pivot, paired
from ..formatting import format_value, on_seeds
from ..labels import method_label
from ..tables import PAPER_TABLE_I, TABLE_I_METHODS, paper_column
from .common import median_of

__all__ = ["TABLE_I_CLAIMS", "table_one_claims", "table_one_beside_the_paper", "table_one_claims_section"]

#: the paper's Table I claims, each (claim, a, relation, b, metric): ``a`` below (or above) ``b`` on that metric
TABLE_I_CLAIMS = (
    ("F-SPC's RMSE is below TPC's", "f-spc+preview", "below", "tpc", "rmse"),
    ("U-SPC's RMSE is below TPC's", "u-spc+preview", "below", "tpc", "rmse"),
    ("U-SPC's RMSE is below F-SPC's", "u-spc+preview", "below", "f-spc+preview", "rmse"),
    ("DiffCtrl's RMSE is below TPC's", "diffctrl", "below", "tpc", "rmse"),
    ("DiffCtrl's RMSE is above F-SPC's", "diffctrl", "above", "f-spc+preview", "rmse"),
    ("CW-Reg's RMSE is above TPC's", "cw-reg", "above", "tpc", "rmse"),
    ("TPC's prediction MSE is below CW-Reg's", "tpc", "below", "cw-reg", "pred_mse"),
    ("TPC's prediction MSE is below DiffCtrl's", "tpc", "below", "diffctrl", "pred_mse"),
    ("TPC's prediction MSE is below F-SPC's", "tpc", "below", "f-spc+preview", "pred_mse"),
)


def table_one_claims(per_seed: pd.DataFrame, diag: pd.DataFrame) -> pd.DataFrame:
    """Each Table I claim on this experiment's seeds where both results count: columns claim, holds (seeds where
    it holds), seeds (where both count), verdict (``holds`` on every one, ``fails`` on every one, ``mixed``, or
    ``no counted result``). Also read by reports/index.md, across experiments."""
    rows = []
    for claim, a, relation, b, metric in TABLE_I_CLAIMS:
        both = paired(counted_pivot(per_seed, diag, metric), a, b)
        low, high = (both[a], both[b]) if relation == "below" else (both[b], both[a])
        holds, n = int(lower(low, high).sum()) if len(both) else 0, len(both)
        verdict = "no counted result" if n == 0 else "holds" if holds == n else "fails" if holds == 0 else "mixed"
        rows.append({"claim": claim, "holds": holds, "seeds": n, "verdict": verdict})
    return pd.DataFrame(rows)


def _claims_lines(per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """The Table I claims, one line each: whether it holds here, on how many counted seeds."""
    seeds = per_seed.seed.nunique()
    words = {"holds": "holds", "fails": "does not hold", "mixed": "holds on some seeds only"}
    out = []
    for r in table_one_claims(per_seed, diag).itertuples():
        if r.verdict == "no counted result":
            out.append(f"- {r.claim}: no result that counts on any seed (section What counts).")
            continue
        out.append(f"- {r.claim}: **{words[str(r.verdict)]}** here ({on_seeds(r.holds, r.seeds, seeds)}).")
    return out


def _beside_the_paper(results: pd.DataFrame) -> list[str]:
    """Table I's RMSE and prediction MSE, ours beside the paper's, and each against its own TPC."""
    paper = PAPER_TABLE_I
    lines = [
        "| method | RMSE (m), ours | RMSE (m), the paper | RMSE / TPC's, ours | RMSE / TPC's, the paper "
        "| Pred MSE, ours | Pred MSE, the paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in TABLE_I_METHODS:
        column = paper_column(m)
        ours, theirs = median_of(results, m, "rmse"), paper["rmse"][column][0]
        lines.append(
            f"| {method_label(m)} | {format_value(ours)} | {theirs:g} | {ours / median_of(results, 'tpc', 'rmse'):.3g} | "
            f"{theirs / paper['rmse']['tpc'][0]:.3g} | {format_value(median_of(results, m, 'pred_mse'))} | "
            f"{paper['pred_mse'][column][0]:g} |"
        )
    return lines


def table_one_beside_the_paper(ctx: ReportContext) -> list[str]:
    """The headline of a tracking report with Table I's methods: our Table I beside the paper's (none without
    them)."""
    if not all(m in ctx.cfg.evaluate.methods for m in TABLE_I_METHODS):
        return []
    return [
        "**Table I beside the paper's.** Ours: medians over seeds, every seed (the marks and the counted seeds: "
        "details, section Table I: ours). The paper's F-SPC and U-SPC columns are ours with the wind preview, as "
        "the paper describes them. Absolute scales differ where the tasks differ; the ratios to each table's own "
        "TPC compare.",
        "",
        *_beside_the_paper(ctx.data.results),
    ]


def table_one_claims_section(ctx: ReportContext) -> list[str]:
    """The paper's claims from Table I, on the seeds where both results count (none without Table I's methods)."""
    if not all(m in ctx.cfg.evaluate.methods for m in TABLE_I_METHODS):
        return []
    data = ctx.data
    return [
        "## The paper's claims from Table I",
        "",
        "Each claim on the seeds where both results' numbers count (Table I beside the paper's: the first screen "
        "of [the results](results.md)):",
        "",
        *_claims_lines(data.per_seed, data.diag),
        "",
    ]
