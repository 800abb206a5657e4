"""The report's first screen: how to read it, the headline table and at most five findings, every number of
them from one table of typed facts (:class:`~spc_cli.report.comparisons.Comparison`, written as headline.csv).
Pure: a report context in, lines and facts out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...methods import (
    BASELINE,
    LIPSCHITZ_SUFFIX,
    METHODS,
    PAPER_SURROGATE,
    base_method,
    controller_name,
    split_method,
)
from ...methods import uses_lipschitz_rule as is_reading
from ..comparisons import NOISE_LEVEL, Comparison, compare
from ..context import ReportContext
from ..formatting import count_flags, format_gap_summary, format_median_iqr, win_cell
from ..labels import METRIC_LABELS, REFERENCE_NOTE, method_label

__all__ = [
    "FirstScreen",
    "first_screen",
    "headline_controllers",
    "STATISTIC_NOTE",
    "PAPER_CONTROLLERS",
    "CLOSED_LOOP_METRIC",
    "INDEX_HEADER",
    "index_row",
    "versus",
]

#: the paper's surrogate as a report names it, the evaluated one first: with the preview (as the paper runs it),
#: else plain
PAPER_CONTROLLERS = (controller_name(PAPER_SURROGATE, "preview"), PAPER_SURROGATE)

#: the closed-loop metric the disturbance treatments are compared on where the headline (V) does not see them
CLOSED_LOOP_METRIC = "cl_cost"

#: the report's first lines: the one statistic of every claim
STATISTIC_NOTE = (
    "Every number below is the **median [interquartile range] over seeds**, with only the seeds where the "
    "results' numbers count; *lower on k/n* counts the seeds where a controller is lower than its baseline by "
    "more than 1e-06 of it; *p* is a one-sided Wilcoxon signed-rank test of *lower* on the paired per-seed log "
    f"ratios (a difference is beyond noise at p < {NOISE_LEVEL:g}; with n seeds the smallest p is 2⁻ⁿ)."
)


@dataclass(frozen=True)
class FirstScreen:
    """results.md's first screen and the facts behind it: ``lines`` (the headline table and the findings),
    ``comparisons`` (headline.csv's rows, every comparison the lines state) and ``against_tpc`` (the table of
    every headline controller against TPC: the first screen's where the layout has no Table I, else the
    details')."""

    lines: list[str]
    comparisons: list[Comparison]
    against_tpc: list[str]


def headline_controllers(ctx: ReportContext) -> list[str]:
    """The controllers of the headline: the evaluated methods and references, not an @lipschitz reading or a
    sweep point; where the headline is V, only the plain models (V does not depend on the disturbance
    treatment: eq. (3) plans every model with θ_TPC's W̄)."""
    cfg = ctx.cfg
    out = [m for m in cfg.evaluate.methods if not is_reading(m) and m not in cfg.sweep_points]
    if ctx.facts.layout == "regulation":
        out = [m for m in out if split_method(m)[1] == "none"]
    return out


def _baseline(ctx: ReportContext, controller: str) -> str:
    """TPC with the controller's disturbance treatment."""
    return controller_name(BASELINE, ctx.cfg.disturbance_mode(controller))


def _p_text(c: Comparison) -> str:
    """``p = 0.002, beyond noise`` / ``p = 0.25, not beyond noise`` / ``every seed ties``."""
    if not np.isfinite(c.p_value):
        return "every seed ties"
    return f"p = {c.p_value:.3g}, {'beyond' if c.beyond_noise else 'not beyond'} noise"


def _p_cell(p: float) -> str:
    """A p in a table: 3 significant digits, ``ties`` where every pair ties (nothing to test)."""
    return f"{p:.3g}" if np.isfinite(p) else "ties"


def _ratio_cell(c: Comparison) -> str:
    return format_median_iqr(c.median, c.q1, c.q3, c.n)


def _gap_cell(c: Comparison) -> str:
    return format_gap_summary(c.gap_median, c.gap_q1, c.gap_q3, c.gap_n) if c.gap_n else "n/a"


def versus(ctx: ReportContext, c: Comparison, with_gap: bool = True) -> str:
    """``V / V(TPC) 0.303 [0.28, 0.35], lower on 8/8 (of 10) (p = 0.0039, beyond noise), gap closed 88% …``."""
    if not c.n:
        return f"no result that counts ({ctx.data.no_count_text(c.controller)})"
    text = (
        f"{ctx.symbol} / {ctx.symbol}({method_label(c.baseline)}) {_ratio_cell(c)}, lower on "
        f"{win_cell(c.lower, c.n, c.n_seeds)} seeds ({_p_text(c)})"
    )
    return text + (f", gap closed {_gap_cell(c)}" if with_gap and c.gap_n else "")


def _headline_table(ctx: ReportContext, rows: list[Comparison]) -> list[str]:
    """The headline table: each controller's metric, its ratio to TPC, its wins, p and the gap closed."""
    symbol, marks = ctx.symbol, ctx.data.marks([c.controller for c in rows])
    gaps = any(c.gap_n for c in rows)
    head = f"| controller | {symbol}, median [IQR] | {symbol} / {symbol}(TPC) | lower than TPC | p (Wilcoxon) |"
    lines = [head + (" gap closed |" if gaps else ""), "|---|---|---|---|---|" + ("---|" if gaps else "")]
    for c in rows:
        own = c.controller == c.baseline
        cells = [
            method_label(c.controller) + marks.get(c.controller, ""),
            format_median_iqr(c.value_median, c.value_q1, c.value_q3, c.n) if c.n else "n/a",
            "1" if own else _ratio_cell(c) if c.n else "no result that counts",
            "" if own or not c.n else win_cell(c.lower, c.n, c.n_seeds),
            "" if own or not c.n else _p_cell(c.p_value),
        ]
        lines.append("| " + " | ".join(cells + ([_gap_cell(c) if not own else ""] if gaps else [])) + " |")
    return [*lines, *ctx.data.mark_note(marks, [c.controller for c in rows], "details, section What counts")]


def _treatment_table(ctx: ReportContext, rows: list[Comparison]) -> list[str]:
    """The disturbance treatments against their plain model, on the closed-loop cost."""
    if not rows:
        return []
    label = METRIC_LABELS.get(CLOSED_LOOP_METRIC, CLOSED_LOOP_METRIC)
    lines = [
        "",
        f"The disturbance treatments do not change {ctx.symbol}; on the {label}, against the same model without one:",
        "",
        f"| controller | {label} / the plain model's | lower | p (Wilcoxon) |",
        "|---|---|---|---|",
    ]
    for c in rows:
        lines.append(
            f"| {method_label(c.controller)} | {_ratio_cell(c) if c.n else 'no result that counts'} | "
            f"{win_cell(c.lower, c.n, c.n_seeds) if c.n else ''} | "
            f"{_p_cell(c.p_value) if c.n else ''} |"
        )
    return lines


def first_screen(ctx: ReportContext, table_one: list[str]) -> FirstScreen:
    """The headline table (``table_one`` where the layout has Table I, else the comparisons with TPC), the
    treatments on the closed-loop cost (where the headline does not see them) and at most 5 findings."""
    metric = ctx.metric
    controllers = headline_controllers(ctx)
    rows = [compare(ctx.data, metric, m, _baseline(ctx, m)) for m in controllers]
    treatments = []
    if ctx.facts.layout == "regulation":
        methods = ctx.cfg.evaluate.methods
        treated = [
            m for m in methods if split_method(m)[1] != "none" and not is_reading(m) and split_method(m)[0] in methods
        ]
        treatments = [compare(ctx.data, CLOSED_LOOP_METRIC, m, split_method(m)[0]) for m in treated]
    readings = [
        compare(ctx.data, metric, r, _baseline(ctx, r))
        for r in (_paper_reading(ctx),)
        if r is not None and r in ctx.cfg.evaluated_methods
    ]
    findings = _findings(ctx, {c.controller: c for c in rows + readings})
    references = [c for c in rows if METHODS[base_method(c.controller)].reference]
    against_tpc = _headline_table(ctx, rows)
    lines = [
        STATISTIC_NOTE,
        "",
        *(table_one or against_tpc),
        *_treatment_table(ctx, treatments),
        *(["", REFERENCE_NOTE] if references and not table_one else []),
        "",
        "**Findings**",
        "",
        *findings[:5],
        "",
    ]
    return FirstScreen(lines=lines, comparisons=rows + readings + treatments, against_tpc=against_tpc)


def _paper(ctx: ReportContext) -> str | None:
    """The paper's surrogate as evaluated: F-SPC with the preview where the config has it, else plain."""
    return next((m for m in PAPER_CONTROLLERS if m in ctx.cfg.evaluate.methods), None)


def _paper_reading(ctx: ReportContext) -> str | None:
    """The paper's surrogate under the paper's step rule (its @lipschitz reading), where the paper's is evaluated."""
    paper = _paper(ctx)
    if paper is None:
        return None
    model, treatment = split_method(paper)
    return controller_name(model + LIPSCHITZ_SUFFIX, treatment)


def _findings(ctx: ReportContext, rows: dict[str, Comparison]) -> list[str]:
    """At most 5 findings, each naming its controllers in bold and taking its numbers from ``rows`` (and the
    paper's surrogate's counts from diagnostics.csv)."""
    out = []
    shown = [m for m in headline_controllers(ctx) if m in rows]
    identified = [m for m in shown if not METHODS[base_method(m)].reference and rows[m].n]
    refined = [m for m in identified if METHODS[base_method(m)].refined]
    lowest = min(identified, key=lambda m: rows[m].value_median) if identified else None
    if lowest is not None:
        c = rows[lowest]
        out.append(
            f"- Lowest {ctx.symbol} of the identified controllers: **{method_label(lowest)}**"
            + (" (also the best refinement of θ)" if lowest == _best_refinement(rows, refined) else "")
            + ", "
            f"{format_median_iqr(c.value_median, c.value_q1, c.value_q3, c.n)}"
            + (
                f"; {versus(ctx, c)}."
                if lowest != c.baseline
                else ": no refinement of θ lowers it below least squares."
            )
        )
    paper = _paper(ctx)
    best = _best_refinement(rows, refined)
    if best is not None and best not in (lowest, paper):
        out.append(f"- The best refinement of θ: **{method_label(best)}**, {versus(ctx, rows[best])}.")
    elif best is None and any(METHODS[base_method(m)].refined for m in shown):
        why = "; ".join(ctx.data.not_counted_reasons([m for m in shown if METHODS[base_method(m)].refined]))
        out.append(f"- No refinement of θ has a result that counts on any seed ({why}).")
    if paper is not None and paper in rows:
        out += _paper_lines(ctx, rows, paper, also_best=paper == best)
    reference = ctx.facts.summary_reference
    if reference in rows:
        out.append(f"- The reference **{method_label(reference)}**: {versus(ctx, rows[reference], with_gap=False)}.")
    return out


def _best_refinement(rows: dict[str, Comparison], refined: list[str]) -> str | None:
    """The refinement of θ with the lowest median ratio to TPC at its treatment (None without one that counts)."""
    return min(refined, key=lambda m: rows[m].median) if refined else None


def _paper_lines(ctx: ReportContext, rows: dict[str, Comparison], paper: str, also_best: bool) -> list[str]:
    """The paper's surrogate, optimized and (where it ran) under the paper's step rule η = 1/L̂_∇."""
    diag = ctx.data.diag
    at_rounding = diag.drop_duplicates("seed")["theta_emp_at_rounding_level"]
    stops = diag.loc[diag.method == split_method(paper)[0], "stop_reason"].astype(str)
    unbounded = int((stops == "unbounded").sum())
    out = [
        f"- The paper's surrogate, **{method_label(paper)}**"
        + (" (the best refinement of θ here)" if also_best else "")
        + f", optimized to its stopping rule: {versus(ctx, rows[paper])}; θ_emp equals θ_TPC to rounding on "
        f"{count_flags(at_rounding)} seeds"
        + (
            f"; its surrogate is unbounded below on {unbounded}/{len(stops)} seeds (no minimum in Θ: where it stops "
            "is where a path crossed the unbounded threshold)."
            if unbounded
            else "."
        )
    ]
    reading = _paper_reading(ctx)
    if reading in rows:
        out.append(
            f"- Under the paper's step rule η = 1/L̂_∇, **{method_label(reading)}**: {versus(ctx, rows[reading])}."
        )
    return out


#: reports/index.md's table of every experiment's headline numbers (:func:`index_row`)
INDEX_HEADER = [
    "| experiment | metric | the best refinement of θ | the paper's F-SPC | the reference |",
    "|---|---|---|---|---|",
]


def _index_cell(row) -> str:
    """``**PC-DiffCtrl** 0.303 [0.268, 0.333], lower on 8/8 (of 10), p = 0.0039`` from a headline.csv row."""
    n = len(row["seeds"].split(";")) if row["seeds"] else 0
    if not n:
        return f"**{method_label(row['controller'])}**: no result that counts"
    p = _p_cell(row["p_value"])
    return (
        f"**{method_label(row['controller'])}** {format_median_iqr(row['median'], row['q1'], row['q3'], n)}, "
        f"lower on {win_cell(int(row['lower']), n, int(row['n_seeds']))}, p = {p}"
    )


def index_row(experiment: str, headline) -> str:
    """One experiment's row of reports/index.md from its headline.csv (a frame, ``seeds`` read as text): in its
    headline metric, the ratio to TPC at the same treatment of its best refinement of θ, of the paper's F-SPC
    and of its references."""
    metric = str(headline.metric.iloc[0])
    rows = headline[(headline.metric == metric) & (headline.controller != headline.baseline)]
    rows = rows[[base_method(m) in METHODS and not is_reading(m) for m in rows.controller]].fillna({"seeds": ""})
    info = [METHODS[base_method(m)] for m in rows.controller]
    refined = rows[np.array([i.refined and not i.reference for i in info], dtype=bool) & (rows.seeds != "").to_numpy()]
    best = _index_cell(refined.loc[refined["median"].idxmin()]) if len(refined) else "none counts"
    paper = rows[rows.controller.isin(PAPER_CONTROLLERS)]
    references = rows[[i.reference for i in info]]
    cells = [
        best,
        _index_cell(paper.iloc[0]) if len(paper) else "not run",
        "; ".join(_index_cell(r) for _, r in references.iterrows()) if len(references) else "none",
    ]
    symbol = str(headline.symbol.iloc[0])
    return f"| [{experiment}]({experiment}/results.md) | {symbol} / {symbol}(TPC) | " + " | ".join(cells) + " |"
