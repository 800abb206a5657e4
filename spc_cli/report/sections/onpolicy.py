"""Section *On-policy refinement at an equal flight budget* (the paper's issue 5): R-SPC and U-SPC (on-policy)
against iter-LS, over the results that count. Pure: a report context in, lines out."""

from __future__ import annotations

from functools import partial

import numpy as np

from ...methods import BASELINE, ONPOLICY_METHODS, REGRET, SAME_BUDGET_LS
from ..context import ReportContext
from ..counting import TIE_TOLERANCE
from ..data import paired
from ..figures import figure_deployment_vs_flights
from ..formatting import format_change, on_seeds
from ..labels import method_label
from .common import median_of, ratio_summary
from .methods import flight_budget, onpolicy_prose

__all__ = ["onpolicy_section"]


def onpolicy_section(ctx: ReportContext, with_figure: bool = True) -> list[str]:
    """Issue 5's comparison at equal flight budgets: R-SPC and U-SPC (on-policy) against iter-LS (the results that
    count); ``with_figure``: also V against the flights used (the traces record V)."""
    cfg = ctx.cfg
    methods = [m for m in ONPOLICY_METHODS if m in cfg.evaluate.methods]
    if SAME_BUDGET_LS not in methods or len(methods) < 2:
        return []
    lines = [
        "## On-policy refinement at an equal flight budget",
        "",
        f"At each of its {cfg.refine.n_updates} updates, each on-policy method flies "
        f"{cfg.refine.onpolicy.flights_per_update} new flights with the LQR of its current θ (the collect code), "
        "pools them, refits θ_emp by least squares on the "
        "pool and refreshes the residual scenarios from it; between updates it optimizes to its stopping rule "
        f"(its @lipschitz reading takes {getattr(cfg.refine, 'lipschitz_iterations', cfg.refine.optimizer.max_iterations)} "
        f"steps of η = 1/L̂_∇ in all instead, updating its data every 1/updates of them). {onpolicy_prose(ctx)}; a "
        "method whose controller destabilized the "
        f"plant stops flying there (its flights are counted as flown). TPC uses {cfg.n_train}.",
        "",
    ]
    lines += [_against_iter_ls(ctx, m) for m in methods if m != SAME_BUDGET_LS]
    lines += _r_spc_line(ctx, methods)
    traces = ctx.data.traces
    if with_figure and any(traces.get(m) for m in methods):
        ctx.figures["deployment_vs_flights.png"] = partial(
            figure_deployment_vs_flights, {m: traces[m] for m in methods if traces.get(m)}
        )
        lines += ["", "![V against plant flights](figures/deployment_vs_flights.png)"]
    return [*lines, ""]


def _against_iter_ls(ctx: ReportContext, m: str) -> str:
    """One on-policy method against iter-LS and both against TPC: the verdict needs the median and the majority."""
    data, name = ctx.data, ctx.symbol
    piv = data.counted(ctx.metric)
    ratio, wins, n = ratio_summary(piv, m, "iter-ls")
    if not n:
        return f"- **{method_label(m)}** against iter-LS: no result that counts ({data.no_count_text(m)})."
    diff = ratio - 1
    # a verdict needs the median ratio and the per-seed majority to agree
    if diff < -TIE_TOLERANCE and wins > n / 2:
        verdict = "beats"
    elif diff >= -TIE_TOLERANCE and wins < n / 2:
        verdict = "does not beat"
    else:
        verdict = "is mixed against"
    with_tpc = paired(piv, m, "tpc")
    ls_tpc = paired(piv, "iter-ls", "tpc")
    return (
        f"- **{method_label(m)} {verdict} iter-LS**: {name} {format_change(ratio)} (median; lower "
        f"on {on_seeds(wins, n, len(data.seeds))}), with {median_of(data.results, m, 'n_plant_flights'):.3g} plant "
        f"flights (median) against iter-LS's {flight_budget(ctx)}; against TPC: "
        f"{format_change(float((with_tpc[m] / with_tpc['tpc']).median()))} and iter-LS "
        f"{format_change(float((ls_tpc['iter-ls'] / ls_tpc['tpc']).median()))} (medians over the seeds that count "
        "of the per-seed ratios)."
    )


def _r_spc_line(ctx: ReportContext, methods: list[str]) -> list[str]:
    """R-SPC's line where its metric equals TPC's on every seed (its θ barely moves)."""
    per_seed, full = ctx.data.per_seed, ctx.data.pivot(ctx.metric)
    moved = per_seed[(per_seed.metric == ctx.metric) & per_seed.method.isin([BASELINE, REGRET])]
    if REGRET in methods and len(moved) and {REGRET, BASELINE} <= set(full.columns):
        if np.allclose(full[REGRET], full[BASELINE], rtol=1e-3):
            return [
                f"- R-SPC's {ctx.symbol} equals TPC's to 0.1% on every seed: its θ barely moves, so any difference "
                "from iter-LS is iter-LS's own change from TPC."
            ]
    return []
