"""The report's opening summary: at most 5 findings against TPC, over the results that count. Pure: a report
context in, lines out."""

from __future__ import annotations

import numpy as np

from ...methods import (
    BASELINE,
    LIPSCHITZ_SUFFIX,
    METHODS,
    base_method,
    controller_name,
    split_method,
    uses_lipschitz_rule,
)
from ..context import ReportContext
from ..counting import TIE_TOLERANCE
from ..data import paired
from ..formatting import count_flags, format_gap, format_value, on_seeds, size_of, times
from ..labels import method_label
from .common import ratio_summary

__all__ = ["AgainstTPC", "summary_section"]


class AgainstTPC:
    """The summary's comparisons of a controller with TPC at its treatment, in the headline metric, over the
    results that count."""

    def __init__(self, ctx: ReportContext):
        self.cfg, self.data = ctx.cfg, ctx.data
        self.name = ctx.symbol
        self.table = ctx.data.counted(ctx.metric)
        per_seed = ctx.data.per_seed
        gap_rows = per_seed[per_seed.metric == "gap_closed"].groupby("method")["value"]
        self.gaps, self.gap_seeds = gap_rows.median(), gap_rows.count()
        self.n = len(self.table)
        self.seeds = list(self.table.index)

    def baseline_of(self, method: str) -> str:
        return controller_name(BASELINE, self.cfg.disturbance_mode(method))

    def counted(self, method: str) -> int:
        """The seeds where the method and its TPC both have a result that counts."""
        return ratio_summary(self.table, method, self.baseline_of(method))[2]

    def ratio(self, method: str) -> float:
        """The median ratio to TPC over the seeds that count (+inf where none counts)."""
        ratio, _, k = ratio_summary(self.table, method, self.baseline_of(method))
        return ratio if k else np.inf

    @staticmethod
    def times(ratio: float) -> str:
        if not np.isfinite(ratio):
            return times(ratio)
        return f"{ratio:.3f}×" if 0.5 < ratio < 2 else f"{ratio:.3g}×"

    def gap_text(self, method: str) -> str:
        """``, closing 29% of the gap to the reference (n = 10)``, or nothing where no seed has a gap closed."""
        gap, gap_n = self.gaps.get(method, np.nan), int(self.gap_seeds.get(method, 0))
        if np.isfinite(gap) and abs(gap) < 0.005:
            return f", the gap to the reference unchanged (n = {gap_n})"
        if np.isfinite(gap):
            return (
                f", closing {format_gap(gap)} of the gap to the reference (n = {gap_n})"
                if gap >= 0
                else f", widening the gap to the reference instead (to {size_of(1 - gap)}, n = {gap_n})"
            )
        return f", diverged (n = {gap_n})" if np.isneginf(gap) else ""

    def versus(self, method: str, with_gap: bool = True) -> str:
        """``V 0.95× TPC's (median), lower on 7/10 seeds, closing 29% of the gap …`` (the results that count)."""
        table, name, n = self.table, self.name, self.n
        baseline = self.baseline_of(method)
        if baseline not in table or method not in table:
            return ""
        ratio, lower, k = ratio_summary(table, method, baseline)
        if not k:
            return f"no result that counts ({self.data.no_count_text(method)})"
        over = "" if k == n else f" over its {k} counted seed{'s' if k != 1 else ''}"
        if np.isposinf(ratio):
            diverged = int(np.isposinf(paired(table, method, baseline)[method]).sum())
            return f"{name} diverged (+∞) on {diverged}/{k} seeds{over}, lower on {on_seeds(lower, k, n)}"
        return (
            f"{name} {self.times(ratio)} {method_label(baseline)}'s (median{over}), lower on "
            f"{on_seeds(lower, k, n)}{self.gap_text(method) if with_gap else ''}"
        )


def summary_section(ctx: ReportContext) -> list[str]:
    """At most 5 lines of findings, each computed from the per-seed numbers the tables below aggregate, with only
    the results that count."""
    against = AgainstTPC(ctx)
    table, name, n = against.table, against.name, against.n
    controllers = [
        m
        for m in ctx.cfg.evaluate.methods
        if not METHODS[base_method(m)].reference and not uses_lipschitz_rule(m) and m in table
    ]
    with_result = [m for m in controllers if table[m].notna().any()]
    refined = [m for m in controllers if METHODS[base_method(m)].refined]
    lines = [
        f"**In short** ({n} seed{'s' if n != 1 else ''}; medians over seeds, from the tables below, with only the "
        "results that count):",
        "",
    ]
    if with_result:
        lowest = min(with_result, key=lambda m: table[m].median())
        ratio, _, k = ratio_summary(table, lowest, BASELINE) if BASELINE in table else (np.nan, 0, 0)
        k_lowest = int(table[lowest].notna().sum())
        lines.append(
            f"- Lowest {name} of the identified controllers: **{method_label(lowest)}**, median "
            f"{format_value(table[lowest].median())}"
            + ("" if k_lowest == n else f" over its {k_lowest} counted seeds")
            + (
                f", {against.times(ratio)} TPC's."
                if lowest != BASELINE
                else ": no refinement of θ and no disturbance treatment lowers it below least squares."
            )
        )
    if refined:
        ranked = [m for m in refined if against.counted(m)]  # a result that counts
        if ranked:
            best = min(ranked, key=against.ratio)
            lines.append(
                f"- The best refinement of θ, against TPC with the same disturbance treatment: "
                f"**{method_label(best)}**, {against.versus(best)}."
            )
        else:
            why = "; ".join(ctx.data.not_counted_reasons(refined))
            lines.append(
                f"- No refinement of θ has a result that counts on any seed ({why}): there is no best refinement "
                "(section What counts)."
            )
    lines += _paper_lines(ctx, against)
    reference = ctx.facts.summary_reference
    if reference in table:
        lines.append(f"- The reference **{method_label(reference)}**: {against.versus(reference, with_gap=False)}.")
    return [*lines[:2], *lines[2:7], ""]  # the heading, a blank line and at most 5 findings


def _paper_lines(ctx: ReportContext, against: AgainstTPC) -> list[str]:
    """The summary's lines on the paper's surrogate, optimized and under the paper's step rule."""
    cfg, table, diag = ctx.cfg, against.table, ctx.data.diag
    paper = next((m for m in ("f-spc+preview", "f-spc") if m in table), None)
    if paper is None:
        return []
    at_rounding = diag.drop_duplicates("seed")["theta_emp_at_rounding_level"]
    stops = diag.loc[diag.method == split_method(paper)[0], "stop_reason"].astype(str)
    unbounded = int((stops == "unbounded").sum())
    below = (
        f" Its surrogate is unbounded below on {unbounded}/{len(stops)} seeds (it fell below −"
        f"{cfg.refine.optimizer_for(split_method(paper)[0]).unbounded_factor:g} × its start value: no minimum in Θ), so the "
        f"θ it stops at, and its {ctx.symbol} there, are where a path "
        "happened to cross that threshold."
        if unbounded
        else ""
    )
    lines = [
        f"- The paper's surrogate, **{method_label(paper)}**, optimized to its stopping rule: "
        f"{against.versus(paper)}; θ_emp equals θ_TPC to rounding on {count_flags(at_rounding)} seeds.{below}"
    ]
    lipschitz = controller_name(split_method(paper)[0] + LIPSCHITZ_SUFFIX, cfg.disturbance_mode(paper))
    if lipschitz in table:
        moved = diag.loc[diag.method == split_method(lipschitz)[0], "theta_relative_change"].median()
        r_paper, r_lip, tol = against.ratio(paper), against.ratio(lipschitz), TIE_TOLERANCE
        disagree = bool(against.counted(paper) and against.counted(lipschitz)) and (
            (r_paper < 1 - tol and r_lip > 1 + tol) or (r_paper > 1 + tol and r_lip < 1 - tol)
        )
        lines.append(
            f"- Under the paper's step rule η = 1/L̂_∇ the same surrogate gives {against.versus(lipschitz)}, with "
            f"θ moved by a median {moved:.2g} (relative)"
            + (
                ": the two readings of one objective disagree, so the difference is the step rule's, not the method's."
                if disagree
                else "."
            )
        )
    return lines
