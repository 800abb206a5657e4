"""Section *What counts*: the share of the refine runs whose result counts, per method its counted seeds and how
its runs ended, and where the ceiling is local. Pure: a :class:`~spc_cli.report.context.ReportContext` in, lines
out."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pandas as pd

from ...methods import CEILING, METHODS, TRUTH, base_method, parse_method, split_method, uses_lipschitz_rule
from ..context import ReportContext
from ..counting import (
    TIE_TOLERANCE,
    counts,
    given_counted_seeds,
    lower,
    not_counted_reason,
    numbers_count,
    stop_summary,
)
from ..formatting import and_join, format_value, share
from ..labels import NOT_COUNTED_MARK, method_label
from .methods import GIVEN_NAMES, GIVEN_TEXT
from .probe import PROBE_MARGIN, REPRODUCIBLE_RELATIVE, ROUNDING_CHAOTIC_ABOVE, ROUNDING_PROBE_SIZE, probe_path

__all__ = ["what_counts_section", "ceiling_lines"]


def what_counts_section(ctx: ReportContext) -> list[str]:
    """The share of the runs whose result counts, per method its counted seeds and how its runs ended, and where
    the ceiling is local: the facts every finding, win count, gap closed and verdict below is filtered by."""
    cfg, data = ctx.cfg, ctx.data
    given = [
        m for m, info in METHODS.items() if not info.refined and m in {base_method(c) for c in cfg.evaluated_methods}
    ]
    table, tally = _runs_table(ctx, given)
    runs = list(cfg.refine.all_methods)
    readings = [m for m in runs if uses_lipschitz_rule(m)]
    sweeps = [m for m in runs if parse_method(m).lam is not None]
    kinds = ["the methods", *(["the references"] if any(METHODS[m].reference for m in cfg.refine.methods) else [])]
    kinds += [*(["their @lipschitz readings"] if readings else []), *(["the sweep points"] if sweeps else [])]

    def share_row(label: str, group: str) -> str:
        k, k_numbers, n = tally[group]
        return f"| {label} | {share(k, n)} | {share(k_numbers, n)} |"

    shares = [
        "| runs (method × seed) | results that count | numbers that count (in the verdicts) |",
        "|---|---|---|",
        share_row(f"every refine run of the experiment ({', '.join(kinds)})", "all"),
    ]
    if readings or sweeps:
        shares.append(
            share_row(
                f"the methods{' and references' if 'the references' in kinds else ''} alone (`refine.methods`)", "core"
            )
        )
    values = data.per_seed[data.per_seed.metric != "gap_closed"].value.astype(float)
    return [
        "## What counts",
        "",
        _rule_text(data.diag, given, diverged=bool(np.isposinf(values).any())),
        "",
        *shares,
        "",
        *table,
        "",
        *[f"- {line}" for line in ceiling_lines(ctx)],
        "",
    ]


def _runs_table(ctx: ReportContext, given: list[str]) -> tuple[list[str], dict[str, list[int]]]:
    """The table of every model: the given ones by construction, each refine run's counted seeds, stops and why
    not; and the tally {all, core: [results that count, numbers that count, runs]}."""
    cfg = ctx.cfg
    seeds = sorted(int(s) for s in ctx.data.per_seed.seed.unique())
    rows = ctx.data.diag_rows
    core = set(cfg.refine.methods)
    table = [
        "| method | results that count | numbers that count | how its runs ended | not counted because |",
        "|---|---|---|---|---|",
    ]
    for model in given:
        n, k = len(seeds), given_counted_seeds(ctx.data.diag, model, seeds)
        moved = f"its evaluation rounding-chaotic {n - k}/{n}" if k < n else ""
        table.append(
            f"| {method_label(model)} | {n}/{n} | {k}/{n} | {GIVEN_TEXT[model]} | {moved} |".replace("|  |", "| |")
        )
    tally = {"all": [0, 0, 0], "core": [0, 0, 0]}  # results that count, numbers that count, runs
    for m in cfg.refine.all_methods:
        k = sum(counts(rows.get((s, m))) for s in seeds)
        k_numbers = sum(numbers_count(rows.get((s, m))) for s in seeds)
        for group in ("all", "core") if m in core else ("all",):
            tally[group] = [a + b for a, b in zip(tally[group], (k, k_numbers, len(seeds)), strict=True)]
        reasons = [rows[(s, m)].get("stop_reason") for s in seeds if (s, m) in rows]
        why: Counter[str] = Counter()
        for s in seeds:
            why.update((not_counted_reason(rows.get((s, m))) or "").split("; "))
        why_text = ", ".join(f"{reason} {count}/{len(seeds)}" for reason, count in why.items() if reason)
        table.append(
            f"| {method_label(m)} | {k}/{len(seeds)} | {k_numbers}/{len(seeds)} | {stop_summary(reasons)} | "
            f"{why_text} |".replace("|  |", "| |")
        )
    return table, tally


def _rule_text(diag: pd.DataFrame, given: list[str], diverged: bool) -> str:
    """The one rule of what counts, in words: results, numbers, the given models, the tie tolerance."""
    return (
        "A result **counts** when its refine run ended converged, stationary, unbounded or diverged, in a closed "
        "form, or by its own held-out rule over inner solves that count (`result_counts` in `diagnostics.csv`). Its "
        f"**numbers** (θ, V, RMSE) count when, besides, the rounding probe reproduced them: a rerun{probe_path(diag)} "
        f"from a start perturbed by {ROUNDING_PROBE_SIZE:g} moved V, else θ, by at most {ROUNDING_CHAOTIC_ABOVE:g} "
        + (
            "relative, and every controller of its model, evaluated again there at the rerun's θ, moved no number "
            f"of the tables by more than {ROUNDING_CHAOTIC_ABOVE:g} (else `rounding_chaotic`)"
            if "evaluation_probe_change" in diag
            else "relative (else `rounding_chaotic`)"
        )
        + f": 1/{PROBE_MARGIN:g} of the {REPRODUCIBLE_RELATIVE:g} a number that counts is held to on another machine, "
        "as one rerun estimates another machine's change only to within a few times. "
        + "An unbounded run's result is the finding that its objective has no "
        "minimum in Θ; where its θ is rounding-chaotic, it counts only if the rerun found no minimum either "
        "(`no_minimum_reproduced`). "
        + (
            f"{and_join([GIVEN_NAMES[m] for m in given])} {'is' if len(given) == 1 else 'are'} not refined: "
            f"{'it counts' if len(given) == 1 else 'they count'} by construction (not in the shares)"
            + (
                ", their numbers where their second evaluation reproduced them. "
                if "evaluation_probe_change" in diag
                else ". "
            )
            if given
            else ""
        )
        + "Findings, win counts, gaps closed and verdicts take only the numbers that count; the tables show every "
        f"method and mark with {NOT_COUNTED_MARK} those whose numbers do not count on some seed. One method is "
        f"lower than another only when it is below it by more than {TIE_TOLERANCE:g} of the other's value "
        "(closer is a tie, not lower)."
        + (
            " A controller that destabilized the true plant has the value +∞, printed `diverged`: a result, the "
            "worst there is, never lower than another."
            if diverged
            else ""
        )
    )


def _in_ceiling_search(controller: str, seed: int, rows: dict) -> bool:
    """Whether a controller's model lies where the ceiling searches, θ ∈ Θ with the task's weights: a refine
    method with a step rule (projected onto Θ) that learns no weights, or θ_TPC where it lies in Θ."""
    info = METHODS[base_method(controller)]
    if not info.refined and not info.reference:  # θ_TPC, least squares: in Θ unless the box excludes it
        outside = [r.get("tpc_outside_theta") for (s, _), r in rows.items() if s == int(seed)]
        return not any(isinstance(o, str) and o for o in outside)
    return info.refined and info.step_rule and not info.reference and not info.learns_weights


def ceiling_lines(ctx: ReportContext) -> list[str]:
    """Where a model in the ceiling's search has a lower V than the ceiling (by more than the tie tolerance): there
    the ceiling is a local minimum, not argmin_Θ V. None where no model beats it (or the report has no V)."""
    V = ctx.data.pivot("deployment_cost")
    rows = ctx.data.diag_rows
    out = []
    for ceiling in [m for m in V.columns if base_method(m) == CEILING]:
        treatment = split_method(ceiling)[1]
        rivals = [m for m in V.columns if m != ceiling and split_method(m)[1] == treatment]
        found = {}
        for seed in V.index:
            beaten = [
                m
                for m in rivals
                if _in_ceiling_search(m, seed, rows) and bool(lower(V.at[seed, m], V.at[seed, ceiling]))
            ]
            if beaten:
                found[int(seed)] = min(beaten, key=lambda m: V.at[seed, m]), len(beaten)
        out += _references_below_the_ceiling(ctx, V, ceiling, rivals)
        if not found:
            continue
        parts = []
        for seed, (best, count) in found.items():
            row = rows.get((seed, split_method(ceiling)[0]))
            stop = row.get("stop_reason") if row is not None else None
            parts.append(
                f"seed {seed}: {method_label(best)} V {format_value(V.at[seed, best])} against "
                f"{format_value(V.at[seed, ceiling])}"
                + (f" and {count - 1} more model{'s' if count > 2 else ''}" if count > 1 else "")
                + (f"; the ceiling's run: {stop}" if stop else "")
            )
        listed = ", ".join(map(str, found))
        out.append(
            f"**The ceiling is local** on seed{'s' if len(found) > 1 else ''} {listed}: there a model in Θ with the "
            f"task's weights has a lower V than {method_label(ceiling)} by more than {TIE_TOLERANCE:g} "
            f"({'; '.join(parts)}), so the ceiling is not argmin_Θ V there and the gaps closed on "
            f"{'those seeds' if len(found) > 1 else 'that seed'} are measured against a local minimum."
        )
    return out


def _references_below_the_ceiling(ctx: ReportContext, V: pd.DataFrame, ceiling: str, rivals: list[str]) -> list[str]:
    """Where the oracle (θ_true) has a lower V than a ceiling optimized on a draw of its own: said, with the two
    reasons it can (the draws differ; θ_true need not lie in Θ). Nothing where the ceiling shares the reported draw
    (then θ_true outside Θ is the only reason, and the report does not know whether it is)."""
    if not ctx.cfg.refine.ceiling.separate_draw:
        return []
    lines = []
    for oracle in [m for m in rivals if base_method(m) == TRUTH]:
        below = [int(s) for s in V.index if bool(lower(V.at[s, oracle], V.at[s, ceiling]))]
        if not below:
            continue
        values = "; ".join(
            f"seed {s}: {format_value(V.at[s, oracle])} against {format_value(V.at[s, ceiling])}" for s in below
        )
        lines.append(
            f"On seed{'s' if len(below) > 1 else ''} {', '.join(map(str, below))} {method_label(oracle)} has a "
            f"lower V than {method_label(ceiling)} on the reported draw ({values}): the ceiling is argmin_Θ V on "
            "a deployment draw of its own (`refine.ceiling.separate_draw`), not on the reported one, and θ_true need "
            "not lie in Θ."
        )
    return lines
