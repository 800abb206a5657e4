"""Section *Beyond the paper: control-aware identifications*: each candidate against TPC, iter-LS (and the
system's other rivals) at the same treatment, seed by seed, and the verdict on the goal (docs/design.md §6).
Pure: a report context in, lines out."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ...methods import BASELINE, METHODS, PRIOR, base_method, controller_name
from ..context import ReportContext
from ..counting import TIE_TOLERANCE, counted_mask, lower_count
from ..data import paired
from ..formatting import count_flags, format_number, format_ratio, format_value, win_cell
from ..labels import NOT_COUNTED_MARK, method_label
from .common import stop_counts
from .methods import describe

__all__ = ["candidates_section"]


def _candidate_stop(dm: pd.DataFrame) -> str:
    """How a candidate's runs ended, per seed: its held-out rule, its constraint's KKT test, or its optimizer's stop."""
    if not len(dm):
        return "n/a"
    if "held_out_round" in dm and dm.held_out_round.notna().any():
        kept = pd.to_numeric(dm.held_out_round, errors="coerce").dropna()
        own = int((kept == 0).sum())
        return (
            f"held-out rule: θ_TPC's own controller kept {own}/{len(dm)}, a round {len(kept) - own}/{len(dm)}; "
            f"{stop_counts(dm)}"
        )
    if "constraint_met" in dm and dm.constraint_met.notna().any():
        return f"constraint met {count_flags(dm.constraint_met)}; inner: {stop_counts(dm)}"
    return stop_counts(dm)


def _candidate_comparisons(ctx: ReportContext, m: str) -> tuple[list[str], list[str]]:
    """A candidate's counts against TPC's noise allowance and each rival at its treatment (over the results
    that count), and the parts of the goal it misses, each with its numbers (none: it meets the goal). A seed
    that does not count is not a win; the gap closed is checked where the goal asks for one."""
    goal = ctx.cfg.report.candidate_goal
    piv, counted = ctx.data.pivot(ctx.metric), ctx.data.counted(ctx.metric)
    treatment = ctx.cfg.disturbance_mode(m)
    cells: list[str] = []
    misses: list[str] = []
    tpc = controller_name(BASELINE, treatment)
    if tpc in piv and m in piv:  # never worse than TPC beyond noise: at most the goal's factor × TPC's
        total = len(paired(piv, m, tpc))
        both = paired(counted, m, tpc)
        fine = int((both[m] <= goal.never_worse_factor * both[tpc]).sum())
        cells.append(win_cell(fine, len(both), total))
        if not (fine == total and total > 0):
            misses.append(f"never worse than TPC on {fine}/{total} seeds, not all")
    else:
        cells.append("n/a")
        misses.append("no comparison with TPC")
    for c in ctx.facts.candidate_rivals:
        other = controller_name(c, treatment)
        if other not in piv or m not in piv:
            cells.append("n/a")
            misses.append(f"no comparison with {method_label(c)}")
            continue
        total = len(paired(piv, m, other))
        wins, n = lower_count(counted[m], counted[other])
        cells.append(win_cell(wins, n, total))
        needed = int(np.ceil(goal.seeds_share * total - 1e-9))
        if wins < needed:
            misses.append(f"lower than {method_label(c)} on {wins}/{total} seeds, not {needed}")
    if goal.gap_closed is not None:
        gaps = ctx.data.gaps[ctx.data.gaps.method == m].value.dropna()
        if not len(gaps):
            misses.append("no gap closed that counts")
        elif float(gaps.median()) < goal.gap_closed:
            misses.append(f"gap closed {float(gaps.median()):.0%} (median, n = {len(gaps)}), not {goal.gap_closed:.0%}")
    return cells, misses


def candidates_section(ctx: ReportContext) -> list[str]:
    """Each control-aware identification beyond the paper against TPC, iter-LS and the system's other rivals at
    the same treatment (:attr:`ReportFacts.candidate_rivals`).

    The goal (docs/design.md §6): lower V than TPC and iter-LS on ≥ 8 of 10 seeds on both linear benchmarks and
    ≥ 50 % of the gap closed on linear-lag (median); lower RMSE than TPC, iter-LS and the prior on every seed of
    the quadrotor. The verdict is this experiment's part of it, computed from the per-seed numbers below, with
    only the results that count (:func:`spc_cli.report.counts`): a seed that does not count is not a win.
    """
    cfg, data, name = ctx.cfg, ctx.data, ctx.symbol
    controllers = [m for m in cfg.evaluate.methods if METHODS[base_method(m)].candidate]
    if not controllers:
        return []
    rivals = ctx.facts.candidate_rivals
    marks = data.marks(controllers)
    factor = cfg.report.candidate_goal.never_worse_factor
    head = (
        f"| controller | {name} / {name}(TPC) (median) | closed-loop cost (median) | plant flights | gap closed "
        f"(median) | never worse than TPC (≤ {factor:g}×) | "
        + " | ".join(f"lower than {method_label(c)}" for c in rivals)
        + " | stopped | result counts |"
    )
    lines = [
        "## Beyond the paper: control-aware identifications",
        "",
        *[f"- {describe(ctx, m)}" for m in dict.fromkeys(map(base_method, controllers))],
        "",
        f"Each against TPC, iter-LS{' and the physics prior' if PRIOR in rivals else ''} with the same "
        f"disturbance treatment, seed by seed ({name}; a comparison not run is n/a). **Result counts**: the seeds "
        "where the result counts by the report's one rule (section What counts): a closed form, a run that converged "
        "or is stationary, a KKT test met over inner solves that count, or a choice by its own held-out rule, and not "
        "rounding-chaotic. The ratio and cost columns take every seed; the win counts, the gap closed and the verdict "
        f"only the results that count (a seed that does not count is not a win; lower means lower by more than "
        f"{TIE_TOLERANCE:g} relative).",
        "",
        head,
        "|---|" + "---|" * (len(rivals) + 7),
    ]
    verdicts = []
    for m in controllers:
        row, misses = _candidate_row(ctx, m, marks)
        lines.append(row)
        verdicts.append((m, misses))
    lines += data.mark_note(marks, controllers)
    lines += ["", *_candidates_per_seed(ctx, controllers), ""]
    lines += _diagnoses(ctx, controllers)
    return lines + _verdict_lines(ctx, verdicts)


def _candidate_row(ctx: ReportContext, m: str, marks: dict[str, str]) -> tuple[str, list[str]]:
    """A candidate's row of the table and the parts of the goal it misses."""
    data = ctx.data
    piv, flights, cl = data.pivot(ctx.metric), data.pivot("n_plant_flights"), data.pivot("cl_cost")
    cells, misses = _candidate_comparisons(ctx, m)
    mask = counted_mask(data.diag, [m], data.seeds)[m]
    dm = data.diag_of(base_method(m))
    tpc = controller_name(BASELINE, ctx.cfg.disturbance_mode(m))
    ratio = float((piv[m] / piv[tpc]).median()) if tpc in piv and m in piv else np.nan
    row = (
        f"| {method_label(m)}{marks.get(m, '')} | {format_ratio(ratio)} | "
        f"{format_value(float(cl[m].median())) if m in cl else 'n/a'} | "
        f"{format_number(float(flights[m].median())) if m in flights else 'n/a'} | {data.gap_text(m)} | "
        + " | ".join(cells)
        + f" | {_candidate_stop(dm)} | {int(mask.sum())}/{len(data.seeds)} |"
    )
    if not mask.any():
        misses.append("no result that counts")
    return row, misses


def _diagnoses(ctx: ReportContext, controllers: list[str]) -> list[str]:
    """Each candidate's first seed's diagnosis (and its constraint's count)."""
    lines = []
    for m in dict.fromkeys(map(base_method, controllers)):
        dm = ctx.data.diag_of(m)
        if len(dm):
            text = f"**{method_label(m)}** (seed {int(dm.iloc[0].seed)}): {dm.iloc[0].get('diagnosis', 'n/a')}"
            if "constraint_met" in dm and dm.constraint_met.notna().any():
                text += f"; constraint met on {count_flags(dm.constraint_met)} seeds"
            lines.append(f"- {text}.")
    return lines


def _verdict_lines(ctx: ReportContext, verdicts: list[tuple[str, list[str]]]) -> list[str]:
    """The candidates not run, the verdict on this experiment's part of the goal, and what each one misses."""
    cfg, name = ctx.cfg, ctx.symbol
    goal = cfg.report.candidate_goal
    lines = []
    seeds_text = "every seed" if goal.seeds_share == 1 else f"at least {goal.seeds_share:.0%} of the seeds"
    labels = [method_label(c) for c in ctx.facts.candidate_rivals]
    against = ", ".join(labels[:-1]) + " and " + labels[-1]
    part = (
        f"never worse than TPC (at most {goal.never_worse_factor:g}× its {name}) on every seed, and lower {name} than "
        f"{against}, at the same treatment, with a result that counts, on {seeds_text}"
    ) + (
        f", and at least {goal.gap_closed:.0%} of the gap to the reference closed (median over the seeds that count)"
        if goal.gap_closed is not None
        else ""
    )
    absent = [m for m, info in METHODS.items() if info.candidate and m not in cfg.refine.methods]
    if absent:
        lines.append(
            f"- Not run in this experiment (not in `refine.methods`; the config says why): "
            f"{', '.join(method_label(m) for m in absent)}."
        )
    winners = [method_label(m) for m, misses in verdicts if not misses]
    lines += [
        "",
        f"**Verdict** (this experiment's part of the goal: {part}): "
        + (f"met by {', '.join(winners)}." if winners else "none of the candidates meets it."),
    ]
    lines += [f"- {method_label(m)} misses it: {'; '.join(misses)}." for m, misses in verdicts if misses]
    lines.append("")
    return lines


def _candidates_per_seed(ctx: ReportContext, controllers: list[str]) -> list[str]:
    """Seed by seed, each candidate's metric over TPC's at its treatment (‡ where its numbers do not count), and
    for a method with a held-out judge the round it kept and the paired test's p-value."""
    data, piv = ctx.data, ctx.data.pivot(ctx.metric)
    judged = list(dict.fromkeys(base_method(m) for m in controllers if METHODS[base_method(m)].held_out_judge))
    mask = counted_mask(data.diag, controllers, data.seeds)
    head = ["seed", *[f"{method_label(m)} / TPC" for m in controllers]]
    head += [
        f"{method_label(m)}: round kept (p); best round's judge cost / θ_TPC's (smallest p of any round)"
        for m in judged
    ]
    lines = [
        f"Per seed ({ctx.symbol} over TPC's at the same treatment; ‡ its numbers do not count there; a method with a "
        "held-out judge: the round it kept, 0 for θ_TPC's own controller, and the one-sided paired test's p-value "
        "over its common judge flights):",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for seed in data.seeds:
        cells = [str(int(seed))]
        for m in controllers:
            tpc = controller_name(BASELINE, ctx.cfg.disturbance_mode(m))
            if m not in piv or tpc not in piv or pd.isna(piv.at[seed, m]) or pd.isna(piv.at[seed, tpc]):
                cells.append("n/a")
                continue
            mark = "" if mask.at[int(seed), m] else NOT_COUNTED_MARK
            cells.append(f"{format_ratio(float(piv.at[seed, m] / piv.at[seed, tpc]))}{mark}")
        cells += [_judge_cell(data.diag_rows.get((int(seed), m)) or {}) for m in judged]
        lines.append("| " + " | ".join(cells) + " |")
    for m in judged:
        lines += ["", _judge_sentence(m, data.diag_of(m))]
    return lines


def _judge_cell(row: dict) -> str:
    """The round a held-out judge kept on one seed, its p-value, and its best round against θ_TPC's controller."""
    kept, p = row.get("held_out_round"), row.get("held_out_p_value")
    if kept is None or pd.isna(kept):
        return "n/a"
    cell = f"{int(kept)} (p = {p:.2g})" if p is not None and not pd.isna(p) else f"{int(kept)}"
    best, least = row.get("held_out_best_round_ratio"), row.get("held_out_min_p_value")
    if best is not None and not pd.isna(best):
        cell += f"; {float(best):.3g}× (p = {least:.2g})"
    return cell


def _judge_sentence(method: str, dm: pd.DataFrame) -> str:
    """What a method's held-out judge decided over the seeds: how often it kept θ_TPC's own controller, and how
    close its best round came (judge cost over θ_TPC's controller's, and the smallest p-value)."""
    kept = pd.to_numeric(dm.get("held_out_round", pd.Series(dtype=float)), errors="coerce").dropna()
    best = pd.to_numeric(dm.get("held_out_best_round_ratio", pd.Series(dtype=float)), errors="coerce").dropna()
    least = pd.to_numeric(dm.get("held_out_min_p_value", pd.Series(dtype=float)), errors="coerce").dropna()
    own = int((kept == 0).sum())
    text = (
        f"{method_label(method)}'s judge kept θ_TPC's own controller on {own}/{len(kept)} "
        f"seed{'s' if len(kept) != 1 else ''} and a round of its own on {len(kept) - own}/{len(kept)}."
    )
    if len(best):
        text += (
            f" Its best round's judge cost was a median {float(best.median()):.3g}× θ_TPC's controller's "
            f"(from {float(best.min()):.4g}× to {float(best.max()):.3g}×), the smallest "
            f"p-value of any round against its incumbent {float(least.min()):.2g}: "
            + (
                "no round's deployed controller was measurably better than θ_TPC's on the judge's flights."
                if own == len(kept)
                else "where a round won, its controller was measurably better on the judge's flights."
            )
        )
    return text
