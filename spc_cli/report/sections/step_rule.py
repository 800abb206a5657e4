"""Section *Optimized to convergence, and the paper's step rule*: every refine method at its optimizer's stopping
rule beside its @lipschitz reading. Pure: a report context in, lines out."""

from __future__ import annotations

import numpy as np

from ...methods import BASELINE, LIPSCHITZ_SUFFIX, METHODS, PAPER_SURROGATE, controller_name, split_method
from ..aggregation import GAP_MIN_SHARE
from ..context import ReportContext
from ..counting import TIE_TOLERANCE
from ..data import paired
from ..formatting import format_ratio, on_seeds, times, win_cell
from ..labels import method_label
from .common import VISIBLE_CHANGE, falling_at_budget, ratio_summary, stop_counts
from .rules import optimizer_text, stop_rules_text

__all__ = ["step_rule_section", "GAP_REFERENCE_TEXT", "early_improvement_lost"]

#: what the gap closed is measured to, by the system's reference (:attr:`ReportFacts.gap_reference`)
GAP_REFERENCE_TEXT = {
    "ceiling": "ceiling (argmin_Θ V). Per-seed numbers: `per_seed.csv`, `diagnostics.csv`.",
    "nominal": "physics prior with the same treatment (n/a where TPC is within "
    f"{GAP_MIN_SHARE:.1%} of the prior: a change would be many times that gap).",
}


def step_rule_section(ctx: ReportContext) -> list[str]:
    """Every refine method at its optimizer's stopping rule beside its @lipschitz reading, with the diagnosis."""
    name = ctx.symbol
    rows, notes, shown = _rows_and_notes(ctx)
    readings = any(LIPSCHITZ_SUFFIX in m for m in shown)
    gaps = bool(len(ctx.data.gaps))
    columns = [f"{name}/{name}(TPC)", "lower than TPC", *(["gap closed"] if gaps else [])]
    head = ["method", *[f"optimized: {c}" if k == 0 else c for k, c in enumerate(columns)], "stopped"]
    head += [f"@lipschitz: {c}" if k == 0 else c for k, c in enumerate(columns)] if readings else []
    lines = [
        "## Optimized to convergence" + (", and the paper's step rule" if readings else ""),
        "",
        _rules_paragraph(ctx, readings),
        "",
        "| " + " | ".join(head) + " |",
        "|---|" + "---|" * (len(head) - 1),
    ]
    for row in rows:  # method, optimized cells (3), stopped, reading cells (3)
        cells = [row[0], *row[1:3], *(row[3:4] if gaps else []), row[4]]
        cells += [*row[5:7], *(row[7:8] if gaps else [])] if readings else []
        lines.append("| " + " | ".join(cells) + " |")
    marks = ctx.data.marks(ctx.data.pivot(ctx.metric).columns)
    lines += ctx.data.mark_note({m: marks[m] for m in shown if m in marks}, shown)
    lines += ["", *[f"- {note}" for note in notes], ""]
    lines += [f"- {line}" for line in _convergence_findings(ctx)]
    return [*lines, ""]


def _rules_paragraph(ctx: ReportContext, readings: bool) -> str:
    """The runs of every method in words: the optimizer and its stops, and (``readings``) the paper's step rule."""
    cfg = ctx.cfg
    opt = cfg.refine.optimizer
    overrides = (
        f" (per-method overrides: {', '.join(f'`{m}`' for m in cfg.refine.optimizer_by_method)})"
        if cfg.refine.optimizer_by_method
        else ""
    )
    lipschitz_k = getattr(cfg.refine, "lipschitz_iterations", opt.max_iterations)
    coordinates = (
        "the box-scaled z of the optimized run" if opt.scaling == "box" else "θ's own units, as the optimized run"
    )
    reading = (
        f" **@lipschitz**: the same objective and coordinates ({coordinates}) with only the step rule changed: "
        f"η = 1/L̂_∇ (Theorem 5's premise), L̂_∇ the largest of {opt.lipschitz_samples} random secants of the "
        f"gradient in those coordinates, of length {opt.lipschitz_probe:g} × each coordinate's width, {lipschitz_k} "
        "steps (`refine.lipschitz_iterations`, Algorithm 1's K) with no window test, stopping early only at the "
        "convergence test."
        if readings
        else ""
    )
    gap = (
        "; gap closed is the median share of the gap to the " + GAP_REFERENCE_TEXT[ctx.facts.gap_reference]
        if len(ctx.data.gaps)
        else ". Per-seed numbers: `per_seed.csv`, `diagnostics.csv`."
    )
    return (
        f"Each method runs {'twice' if readings else 'once'}. **Optimized**: `refine.optimizer`, rule {opt.rule}: "
        f"{optimizer_text(opt)}{overrides}. It stops {stop_rules_text(opt)}{reading} {ctx.symbol} ratios are "
        "medians over all seeds of the per-seed ratio to TPC with the same disturbance treatment; the win counts "
        f"(lower by more than {TIE_TOLERANCE:g} relative)"
        + (" and the gap closed" if len(ctx.data.gaps) else "")
        + " take only the seeds whose result counts"
        + gap
    )


def _rows_and_notes(ctx: ReportContext) -> tuple[list[list[str]], list[str], list[str]]:
    """(the table's rows as cells: method, optimized ratio, wins, gap, stopped, the reading's ratio, wins, gap;
    each method's diagnosis note; the controllers shown) of the step-rule table."""
    data = ctx.data
    piv, counted = data.pivot(ctx.metric), data.counted(ctx.metric)
    marks = data.marks(piv.columns)
    rows, notes, noted, shown = [], [], set(), []
    for controller in ctx.cfg.evaluate.methods:
        model, treatment = split_method(controller)
        if not (model in METHODS and METHODS[model].has_lipschitz_reading):
            continue
        reading = controller_name(model + LIPSCHITZ_SUFFIX, treatment)
        baseline = controller_name(BASELINE, treatment) if controller_name(BASELINE, treatment) in piv else BASELINE
        if controller not in piv or baseline not in piv:
            continue
        cells = []
        for m in (controller, reading):
            if m not in piv:
                cells += ["not run", "", ""]
                continue
            shown.append(m)
            ratio, _, _ = ratio_summary(piv, m, baseline)
            _, lower, n = ratio_summary(counted, m, baseline)
            total = len(paired(piv, m, baseline))
            cells += [format_ratio(ratio) + marks.get(m, ""), win_cell(lower, n, total), data.gap_text(m)]
        dm, dl = data.diag_of(model), data.diag_of(model + LIPSCHITZ_SUFFIX)
        rows.append([method_label(controller), *cells[:3], stop_counts(dm), *cells[3:]])
        if len(dm) and model not in noted:
            noted.add(model)
            notes.append(_diagnosis_note(model, dm, dl))
    return rows, notes, shown


def _diagnosis_note(model: str, dm, dl) -> str:
    """A method's first seed's diagnosis, its iterations and stop, and its @lipschitz reading's diagnosis."""
    first = dm.iloc[0]
    text = (
        f"**{method_label(model)}** ({first.get('rule', '?')}, seed {int(first.seed)}): "
        f"{first.get('diagnosis', 'n/a')}; {int(first.get('iterations', 0))} iterations, "
        f"{int(first.get('evaluations', 0))} objective evaluations"
    )
    detail = first.get("stop_detail")
    if isinstance(detail, str) and detail:
        text += f"; stopped by: {detail}"
    if len(dl):
        last = dl.iloc[0]
        text += f". @lipschitz: {last.get('diagnosis', 'n/a')}"
    if not bool(first.get("covered_by_theory", True)):
        text += " (its objective changes during the run: outside Theorem 5)"
    return text + "."


def early_improvement_lost(traces: list, metric: str) -> int:
    """The seeds whose refine path (a trace per seed) had a value of ``metric`` below its start by more than
    VISIBLE_CHANGE and ended above that low point by more than VISIBLE_CHANGE: an early improvement the run lost.
    0 where the paths do not record the metric (a tracking task's paths have no RMSE)."""
    lost = 0
    for trace in traces:
        if metric not in trace:
            continue
        values = trace[metric].dropna().to_numpy(dtype=float)
        if values.size < 2 or not np.isfinite(values[0]):
            continue
        low = float(np.nanmin(values))
        lost += bool(low < values[0] * (1 - VISIBLE_CHANGE) and values[-1] > low * (1 + VISIBLE_CHANGE))
    return lost


def _convergence_findings(ctx: ReportContext) -> list[str]:
    """What the paper's surrogate does when it is actually optimized, from the results that count."""
    data, name = ctx.data, ctx.symbol
    out = []
    total = len(data.seeds)
    piv = data.counted(ctx.metric)
    for controller in ctx.cfg.evaluate.methods:
        model, treatment = split_method(controller)
        if model != PAPER_SURROGATE:
            continue
        baseline = controller_name(BASELINE, treatment) if controller_name(BASELINE, treatment) in piv else BASELINE
        reading = controller_name(model + LIPSCHITZ_SUFFIX, treatment)
        if controller not in piv or reading not in piv:
            continue
        ratio, lower, n = ratio_summary(piv, controller, baseline)
        ratio_l, lower_l, n_l = ratio_summary(piv, reading, baseline)
        dm = data.diag_of(model)
        how = f"optimized by the step rule of refine.optimizer (stopped: {stop_counts(dm)})"
        if not n:
            verdict = f"the paper's surrogate, {how}, has no result that counts ({data.no_count_text(controller)})"
        elif ratio > 1.5:
            verdict = (
                f"the paper's surrogate, {how}, drives {name} far above TPC's: a median {times(ratio)} TPC's, not "
                f"lower on {on_seeds(n - lower, n, total)}"
            )
        elif ratio > 1 + TIE_TOLERANCE:
            verdict = f"the paper's surrogate, {how}, raises {name} to a median {times(ratio)} TPC's"
        else:
            verb = "lowers" if ratio < 1 - TIE_TOLERANCE else "leaves"
            verdict = (
                f"the paper's surrogate, {how}, {verb} {name} {'to' if verb == 'lowers' else 'at'} a median "
                f"{times(ratio)} TPC's (lower on {on_seeds(lower, n, total)})"
            )
        falling = falling_at_budget(dm)
        if falling:
            verdict += (
                f"; it was still falling when it stopped at its budget on {falling}/{len(dm)} seeds, so it would go "
                "further"
            )
        if n_l:
            reading_text = (
                f"Under η = 1/L̂_∇ the same surrogate ends at {times(ratio_l)} TPC's (lower on "
                f"{on_seeds(lower_l, n_l, total)})"
            )
            early = early_improvement_lost(data.traces.get(model, []), ctx.metric)
            if n and abs(ratio / ratio_l - 1) > VISIBLE_CHANGE and early:
                reading_text += (
                    f"; on {early}/{len(data.traces[model])} seeds the optimized run's own path had a lower "
                    f"{name} early on and lost it, so where the two differ the @lipschitz row shows where the step "
                    "rule stopped the method, not what its objective rewards"
                )
        else:
            reading_text = (
                f"Under η = 1/L̂_∇ the same surrogate has no result that counts ({data.no_count_text(reading)})"
            )
        out.append(f"**{method_label(controller)}**: {verdict}. {reading_text}.")
    return out
