"""A tracking report's findings: where we agree with the paper's Table I, where the RMSE change from TPC comes
from (the ablations), and the best identified controller against the physics prior. Pure: a report context in,
lines out."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pandas as pd

from ...methods import BASELINE, METHODS, base_method, controller_name
from ..context import ReportContext
from ..counting import is_refined, lower
from ..data import paired
from ..formatting import count_flags, format_change, format_gap, format_value, on_seeds
from ..labels import method_label
from ..tables import PAPER_TABLE_I, TABLE_I_METHODS, paper_column
from .common import falling_at_budget, has_path, ratio_summary, stop_counts
from .probe import rounding_probe_lines

__all__ = ["tracking_findings", "attribution_lines", "reference_lines"]


def tracking_findings(ctx: ReportContext) -> list[str]:
    """Each Table I method against TPC beside the paper's change, the prediction MSE, θ_emp, the refine paths, the
    step rule's caution and the rounding probe."""
    data = ctx.data
    out = [_against_the_paper(ctx, m) for m in ctx.cfg.evaluate.methods if m in TABLE_I_METHODS and m != BASELINE]
    pred = data.counted("pred_mse")
    means = {m: float(pred[m].median()) for m in TABLE_I_METHODS if m in pred and pred[m].notna().any()}
    if means:
        best_pred = min(means, key=lambda m: means[m])
        out.append(
            f"Lowest test one-step prediction MSE: {method_label(best_pred)}"
            + (" (as in the paper, TPC predicts best)." if best_pred == BASELINE else " (the paper has TPC lowest).")
        )
    d0 = data.diag.drop_duplicates("seed")
    out.append(
        f"‖θ_emp − θ0‖ ≤ {d0.theta_emp_distance.max():.1e}, at rounding level on "
        f"{count_flags(d0.theta_emp_at_rounding_level)} seeds, so F-SPC's surrogate is 2F(θ) − F(θ_TPC)."
    )
    moved = {}
    thetas = data.thetas
    for method in [m for m in ctx.cfg.refine.methods if has_path(m)]:
        dm = data.diag_of(method)
        if method in thetas:
            moved[method] = float(np.linalg.norm(thetas[method] - thetas["tpc"]) / np.linalg.norm(thetas["tpc"]))
        out.append(
            f"**{method_label(method)} path**: L̃ {dm.surrogate_initial.mean():.4g} → "
            f"{dm.surrogate_final.mean():.4g} (below zero on {int((dm.surrogate_final < 0).sum())}/{len(dm)} seeds, "
            f"stopped at its budget still falling on {falling_at_budget(dm)}/{len(dm)}; stopped: {stop_counts(dm)}); "
            f"box-boundary fraction at the end {dm.boundary_fraction_final.mean():.0%}; ‖θ_K − θ_TPC‖/‖θ_TPC‖ = "
            f"{moved.get(method, np.nan):.2e} (seed {data.seeds[0]}); c(A) is {dm.spread_share_initial.mean():.0%} of "
            "the self-evaluation at θ_TPC."
        )
    out += _step_rule_caution(data.diag)
    if moved:
        out.append(f"The refined θ moved by at most {max(moved.values()):.1e} (relative) from θ_TPC.")
    out.extend(rounding_probe_lines(data.diag))
    return out


def _against_the_paper(ctx: ReportContext, method: str) -> str:
    """A Table I method's RMSE and cost change against TPC, beside the paper's (the results that count)."""
    data = ctx.data
    ratio, lower_seeds, n = ratio_summary(data.counted("rmse"), method, "tpc")
    if not n:
        return f"**{method_label(method)}** vs TPC: no result that counts ({data.no_count_text(method)})."
    ours = ratio - 1
    ours_cost = ratio_summary(data.counted("cl_cost"), method, "tpc")[0] - 1
    line = (
        f"**{method_label(method)}** vs TPC: RMSE {format_change(ours + 1)}, closed-loop cost "
        f"{format_change(ours_cost + 1)} (lower RMSE on {on_seeds(lower_seeds, n, len(data.seeds))})"
    )
    paper = PAPER_TABLE_I
    column = paper_column(method)
    if column not in paper["rmse"]:
        return line + "."
    p_rmse = paper["rmse"][column][0] / paper["rmse"]["tpc"][0] - 1
    p_cost = paper["cl_cost"][column][0] / paper["cl_cost"]["tpc"][0] - 1
    agree = "agrees in sign" if np.sign(p_rmse) == np.sign(ours) else "disagrees in sign"
    line += f"; the paper reports RMSE {format_change(p_rmse + 1)} and cost {format_change(p_cost + 1)}: ours {agree}, "
    return line + f"{'smaller' if abs(ours) < abs(p_rmse) else 'larger'} in size."


def _step_rule_caution(diag: pd.DataFrame) -> list[str]:
    """How cautious η = 1/L̂_∇ was against the largest gradient secant met on any path."""
    eta_l = pd.to_numeric(diag.get("eta_times_path_lipschitz"), errors="coerce")
    if eta_l is None or not np.isfinite(eta_l.max()):
        return []
    ratio = float(eta_l.max())
    if ratio < 1:
        return [
            f"η = 1/L̂_∇ with L̂_∇ sampled over Θ: the largest gradient secant met along any path is {ratio:.1e} of "
            "L̂_∇, so the theory's step rule is that much more cautious than the paths needed."
        ]
    return [
        f"η = 1/L̂_∇ with L̂_∇ sampled over Θ: a path met a gradient secant {ratio:.2g}× L̂_∇, so η exceeded "
        "1/L_∇ there and Theorem 5's premise did not hold on that path."
    ]


class _Ablations:
    """The RMSE pivots (nominal and per condition) of the results that count, and the comparisons between them."""

    def __init__(self, ctx: ReportContext):
        self.ctx, self.methods = ctx, set(ctx.cfg.evaluate.methods)
        self.out: list[str] = []

    def piv(self, cond=None) -> pd.DataFrame:
        return self.ctx.data.counted("rmse" if cond is None else f"rmse@{cond}")

    def ratio(self, a, b, cond=None) -> float:
        return ratio_summary(self.piv(cond), a, b)[0]

    def compare(self, label: str, a: str, b: str) -> None:
        """One line: a's RMSE change against b's, where both are evaluated."""
        if {a, b} <= self.methods:
            data = self.ctx.data
            r, lower_seeds, n = ratio_summary(self.piv(), a, b)
            text = (
                f"RMSE {format_change(r)} (lower on {on_seeds(lower_seeds, n, len(data.seeds))})"
                if n
                else f"no result that counts ({data.no_count_text(a if is_refined(a) else b)})"
            )
            self.out.append(f"**{label}** ({method_label(a)} against {method_label(b)}): {text}.")


def attribution_lines(ctx: ReportContext) -> list[str]:
    """Where the RMSE change from TPC comes from, computed from the ablation rows (the results that count)."""
    ab = _Ablations(ctx)
    ab.compare("The wind preview alone, same θ_TPC", "tpc+preview", "tpc")
    ab.compare(
        f"All {len(ctx.tracking.state_names)} rows of W̄ instead of the wind rows", "tpc+preview-full", "tpc+preview"
    )
    ab.compare("The observer instead of no disturbance model", "tpc+dob", "tpc")
    for spc in ("f-spc", "u-spc"):
        with_preview = f"{spc}+preview"
        ab.compare(f"Refining θ by {method_label(spc)}, given the preview", with_preview, "tpc+preview")
        ab.compare(f"Refining θ by {method_label(spc)}, without a disturbance model", spc, "tpc")
        if {with_preview, BASELINE, controller_name(BASELINE, "preview")} <= ab.methods:
            three = ab.piv()[[with_preview, "tpc", "tpc+preview"]].dropna()
            tpc_mean = float(three["tpc"].median()) if len(three) else np.nan  # medians over the seeds
            gain = tpc_mean - float(three[with_preview].median()) if len(three) else np.nan
            if (
                np.isfinite(gain) and gain > 0
            ):  # a share of a decrease; where refining made it worse the lines above say so
                ab.out.append(
                    f"Of {method_label(with_preview)}'s RMSE change against TPC "
                    f"({format_change(1 - gain / tpc_mean)} in the medians over {len(three)} seeds that count), the "
                    f"preview accounts for {(tpc_mean - float(three['tpc+preview'].median())) / gain:.0%}."
                )
    for treatment in ("", "+preview", "+dob"):
        ab.compare(
            f"The physics prior instead of least squares{', with ' + treatment if treatment else ''}",
            "nominal" + treatment,
            "tpc" + treatment,
        )
    return ab.out + _condition_lines(ctx, ab)


def _condition_lines(ctx: ReportContext, ab: _Ablations) -> list[str]:
    """What randomized gust phases leave of the preview's gain, and the lowest RMSE under every other condition."""
    cfg, out = ctx.cfg, []
    random = next((c.name for c in cfg.evaluate.conditions if c.random_phase), None)
    spc = "f-spc+preview"
    if (
        random
        and spc in ab.methods
        and ratio_summary(ab.piv(), spc, "tpc")[2]
        and ratio_summary(ab.piv(random), spc, "tpc")[2]
    ):
        nominal_gain = 1 - ab.ratio(spc, "tpc")
        random_gain = 1 - ab.ratio(spc, "tpc", random)
        line = (
            f"**With randomized gust phases** the time-aligned preview no longer matches the wind: "
            f"{method_label(spc)}'s RMSE change against TPC goes from {format_change(1 - nominal_gain)} (nominal) "
            f"to {format_change(1 - random_gain)}"
        )
        if np.isfinite(nominal_gain) and nominal_gain > 0 and np.isfinite(random_gain):
            line += f", so {max(random_gain, 0) / nominal_gain:.0%} of it survives"
        for dob in ("tpc+dob", "nominal+dob"):
            if dob in ab.methods:
                line += (
                    f". {method_label(dob)} (no memorized wind) changes RMSE against TPC by "
                    f"{format_change(ab.ratio(dob, 'tpc'))} nominally and "
                    f"{format_change(ab.ratio(dob, 'tpc', random))} with random phases"
                )
        out.append(line + ".")
    for cond in [c.name for c in cfg.evaluate.conditions][1:]:
        if cond == random:
            continue
        table = ab.piv(cond)
        means = {m: float(table[m].median()) for m in cfg.evaluate.methods if m in table and table[m].notna().any()}
        if not means or BASELINE not in means:
            continue
        best = min(means, key=lambda m: means[m])
        out.append(
            f"Wind condition **{cond}**: lowest RMSE {method_label(best)} ({format_value(means[best])} m, median); "
            f"TPC {format_value(means['tpc'])} m."
        )
    return out


def reference_lines(ctx: ReportContext) -> list[str]:
    """Each disturbance treatment's best identified controller against the physics prior with the same treatment
    (the results that count)."""
    cfg, data = ctx.cfg, ctx.data
    rmse = data.counted("rmse")
    out = []
    for treatment in ("none", "preview", "dob"):
        ref = controller_name("nominal", treatment)
        if ref not in rmse:
            continue
        rivals = [
            m
            for m in cfg.evaluate.methods
            if not METHODS[base_method(m)].reference
            and cfg.disturbance_mode(m) == treatment
            and m in rmse
            and rmse[m].notna().any()
        ]
        if not rivals:
            continue
        best = min(rivals, key=lambda m: float(rmse[m].median()))
        both = paired(rmse, best, ref)
        ref_rmse, best_rmse = float(both[ref].median()), float(both[best].median())
        lower_seeds = int(lower(both[best], both[ref]).sum())
        tpc_s = controller_name(BASELINE, treatment)
        rows = data.gaps[data.gaps.method == best]
        closed = ""
        if len(rows):
            values = rows.value.dropna()
            if len(values):
                closed = (
                    f"; it closes {format_gap(float(values.median()))} of the gap from {method_label(tpc_s)} "
                    f"to it (median, n = {len(values)})"
                )
            else:
                why = ", ".join(f"{reason} {count}/{len(rows)}" for reason, count in Counter(rows.why).items())
                closed = f"; the gap from {method_label(tpc_s)} to it is n/a ({why})"
        verdict = "beats" if bool(lower(best_rmse, ref_rmse)) else "does not beat"
        out.append(
            f"**{method_label(ref)}** (RMSE {format_value(ref_rmse)} m, median): the best identified controller with the "
            f"same treatment, {method_label(best)} ({format_value(best_rmse)} m, lower on "
            f"{on_seeds(lower_seeds, len(both), len(data.seeds))}), {verdict} it{closed}."
        )
    return out
