"""The regulation layout: a report whose headline is V (the deployment metric of a simulable truth), with its
paths, its findings and the theory's diagnostics. Pure: a report context in, lines and figure builders out."""

from __future__ import annotations

from functools import partial

import numpy as np
import pandas as pd

from ...methods import LIPSCHITZ_SUFFIX, REFINE_METHODS, TRUTH, split_method
from ..aggregation import GAP_MIN_SHARE
from ..context import ReportContext
from ..counting import TIE_TOLERANCE, lower
from ..data import METRICS, paired, refine_names
from ..figures import figure_bias_decomposition, figure_paths
from ..formatting import count_flags, format_number, format_ratio, format_value, on_seeds
from ..labels import METRIC_LABELS, NOT_COUNTED_MARK, method_label
from ..tables import diagnostics_table, metrics_table
from .candidates import candidates_section
from .common import falling_at_budget, has_path, path_stops, reference_note
from .methods import short_name
from .onpolicy import onpolicy_section
from .probe import rounding_probe_lines
from .step_rule import step_rule_section
from .sweep import sweep_section

__all__ = ["regulation_sections", "findings"]

#: the diagnostics table's columns (diagnostics.csv names)
DIAGNOSTIC_COLUMNS = [
    "iterations",
    "evaluations",
    "displacement_box_final",
    "lipschitz_estimate",
    "step_size",
    "surrogate_initial",
    "surrogate_final",
    "spread_share_initial",
    "boundary_fraction_final",
    "theta_displacement",
    "deployment_cost_initial",
    "deployment_cost_final",
    "bias_lipschitz_empirical",
]


def _bounds_text(cfg) -> str:
    """The closed loop's input bounds in words."""
    bounds = cfg.input_bounds()
    if bounds is None or not np.isfinite(np.concatenate(bounds)).any():  # an unbounded action space too
        return "no input bounds"
    lo, hi = bounds

    def number(v: float) -> str:
        return f"{v:g}" if np.isfinite(v) else ("∞" if v > 0 else "−∞")

    if np.allclose(lo, -hi) and np.allclose(hi, hi[0]):
        return f"|u| ≤ {number(hi[0])}"
    return "u within [" + ", ".join(map(number, lo)) + "] to [" + ", ".join(map(number, hi)) + "]"


def regulation_sections(ctx: ReportContext) -> list[str]:
    """The sections after the common ones: the metrics and their table, the step rule, the sweeps, the on-policy
    methods, the candidates, the findings, the theory's diagnostics and the figures."""
    data = ctx.data
    paths = {m: t for m, t in data.traces.items() if has_path(m)}
    converged = {m: t for m, t in paths.items() if not m.endswith(LIPSCHITZ_SUFFIX)}
    if paths:  # a run of least-squares methods only has no step-rule path to draw
        stops = path_stops(data.diag, paths)
        ctx.figures["deployment_path.png"] = partial(
            figure_paths,
            paths,
            "deployment_cost",
            "V(θ^(k)) / V(θ^(0))",
            "Deployment cost V along the refine paths",
            stops,
        )
        ctx.figures["surrogate_path.png"] = partial(
            figure_paths, paths, "loss", "L̃(θ^(k)) / |L̃(θ^(0))|", "The refine objective along the paths", stops
        )
    if converged:
        ctx.figures["bias_decomposition.png"] = partial(figure_bias_decomposition, converged, list(ctx.run_seeds))
    sweep_metrics = ["deployment_cost", "V_rel_tpc", "pred_mse"]
    return [
        *_metrics_section(ctx),
        *step_rule_section(ctx),
        *sweep_section(ctx, {m: METRIC_LABELS.get(m, m) for m in sweep_metrics}),
        *onpolicy_section(ctx),
        *candidates_section(ctx),
        "## What the numbers show",
        "",
        *[f"- {line}" for line in findings(ctx)],
        "",
        "## Theory diagnostics (section IV), mean over seeds",
        "",
        "L̃_best (the best iterate's surrogate value) stands in for L̃* in Theorem 5's bound; L_B is measured a "
        "posteriori on the path itself (Assumption 7 asks for it on all of Θ), so the transfer condition is a "
        "consistency check, not a prediction. Per-seed values: `diagnostics.csv`.",
        "",
        *diagnostics_table(data.diag, DIAGNOSTIC_COLUMNS),
        "",
        "## Figures",
        "",
        "![surrogate and gradient-mapping bound](figures/surrogate_and_bound.png)",
        "",
        "![deployment cost along the path](figures/deployment_path.png)",
        "",
        "![the objective along the path](figures/surrogate_path.png)",
        "",
        "![bias decomposition](figures/bias_decomposition.png)",
        "",
    ]


#: the metrics that do not depend on the disturbance treatment (eq. (3) plans every model with θ_TPC's W̄;
#: the prediction error is the model's): a treated controller's cell says whose value it is
TREATMENT_FREE_METRICS = ("deployment_cost", "V_rel_tpc", "V_rel_oracle", "pred_mse", "gap_closed")


def _metrics_section(ctx: ReportContext) -> list[str]:
    """Section *Metrics*: what V and the closed-loop metrics are, and their table over every evaluated controller
    (a column only where some controller has it: V / V(oracle) with the oracle, the gap closed with the ceiling)."""
    cfg, data = ctx.cfg, ctx.data
    methods = list(cfg.evaluate.methods)
    marks = data.marks(methods)
    oracle, gaps = TRUTH in methods, bool(len(data.gaps))
    metrics = [m for m in METRICS if m != "V_rel_oracle" or oracle] + (["gap_closed"] if gaps else [])
    cells = dict(data.cells)
    for method in methods:  # V once per model: a treatment changes only the closed-loop metrics
        model, treatment = split_method(method)
        if treatment != "none" and model in methods:
            cells.update({(method, m): f"as {method_label(model)}" for m in TREATMENT_FREE_METRICS})
    return [
        "## Metrics",
        "",
        "- **V**: the deployment metric of Definition 1, eq. (3): the scenario-optimal open-loop inputs of each "
        f"model (horizon T = {cfg.data.horizon}, training W̄) applied to the true plant from "
        f"{cfg.evaluate.n_deploy} fresh (x0, W) deployment scenarios; exact, no approximation. It does not depend "
        "on the disturbance treatment (a treated controller's row says whose V it is).",
        "- **V / V(TPC)**"
        + (", **V / V(oracle)**" if oracle else "")
        + ": the same, per seed relative to TPC"
        + (" and to θ_true." if oracle else "."),
        f"- **closed-loop cost**: eq. (2) along a receding-horizon Clarabel MPC (horizon "
        f"{cfg.evaluate.closed_loop.horizon}, {_bounds_text(cfg)}) on the true plant, "
        f"mean over {cfg.evaluate.closed_loop.n_runs} deployment scenarios.",
        "- **closed-loop RMS ‖x‖**: root mean square of the state norm along those runs (the reference is 0).",
        "- **control effort**: Σ_t ‖u_t‖² along those runs, mean over runs.",
        "- **test one-step MSE**: one-step prediction error of the model on the test trajectories.",
        *(
            [
                "- **gap closed**: per seed (V(TPC) − V(method)) / (V(TPC) − V(ceiling)), the share of the gap to "
                "the best model in Θ the method closes (1: it reached the ceiling; negative: worse than TPC); the "
                "median over the seeds where it is defined, its interquartile range and their number n beside it. "
                f"It is n/a on a seed where V(TPC) − V(ceiling) < {GAP_MIN_SHARE:g} × V(TPC) (no gap, or one too "
                "small to divide by), or where the method's or the ceiling's result does not count."
            ]
            if gaps
            else []
        ),
        "",
        metrics_table(data.results, methods, metrics, marks=marks, cells=cells),
        *data.mark_note(marks, methods),
        "",
        *reference_note(methods),
    ]


def findings(ctx: ReportContext) -> list[str]:
    """Plain statements computed from the numbers (no hand-written results); verdicts take only results that count."""
    cfg, diag = ctx.cfg, ctx.data.diag
    out = [_against_tpc(ctx, method) for method in cfg.evaluate.methods if method in REFINE_METHODS]
    V = ctx.data.counted("deployment_cost")
    if TRUTH in V:
        gap = (V["tpc"] - V["oracle"]).median()
        out.append(
            "The oracle (θ_true, same scenarios) has V/V_TPC = "
            f"{format_ratio(float((V['oracle'] / V['tpc']).median()))} (median); the room for improvement over TPC "
            f"is {format_value(gap)} in V (median)."
        )
    d0 = diag.drop_duplicates("seed")
    share = diag[diag.method == cfg.refine.methods[0]].spread_share_initial
    out.append(
        f"At θ_TPC, {share.mean():.0%} of the self-evaluation mean_i F_i(U_i*, θ) is c(A), the open-loop spread of the "
        "residual deviations W_j − W̄ through the model's A (docs/design.md §4.2): it does not depend on the inputs, so its "
        "gradient pulls A (towards open-loop contraction) whatever the controls do."
    )
    out.append(
        f"‖θ_emp − θ0‖ = {d0.theta_emp_distance.max():.1e} at most; at rounding level on "
        f"{count_flags(d0.theta_emp_at_rounding_level)} seeds. With θ_emp = θ0 the F-SPC surrogate is "
        "L̃(θ) = mean_i [2 F_i(U_i*(θ), θ) − F_i(U_i*(θ), θ_TPC)], a self-evaluation term that the data never check."
    )
    out += [_path_diagnostics(ctx.data.diag_of(m), m) for m in refine_names(cfg) if has_path(m)]
    out.extend(rounding_probe_lines(diag))
    return out


def _against_tpc(ctx: ReportContext, method: str) -> str:
    """A refine method's V against TPC's: its median ratio, the seeds where it is lower, and who made V worse."""
    V, seeds = ctx.data.counted("deployment_cost"), ctx.data.seeds
    both = paired(V, method, "tpc")
    if not len(both):
        return (
            f"**{method_label(method)}**: no result counts on any of the {len(seeds)} seeds "
            f"({ctx.data.no_count_text(method)}); its V is in the tables ({NOT_COUNTED_MARK})."
        )
    per_seed_ratio = both[method] / both["tpc"]
    rel = float(per_seed_ratio.median())
    better = int(lower(both[method], both["tpc"]).sum())
    n = len(both)
    worse_seeds = n - better
    if np.isposinf(rel):
        diverged = int(np.isposinf(both[method]).sum())
        return (
            f"**{method_label(method)}**: its controller diverged on {diverged} of its {n} counted seeds (V = "
            f"+∞, the worst value); V fell below TPC's on {on_seeds(better, n, len(seeds))}."
        )
    tie = abs(rel - 1) <= TIE_TOLERANCE
    if rel > 1 and not tie:
        who = short_name(method)
        tail = (
            f" {who} made V worse here."
            if worse_seeds > n / 2
            else f" {who} made V worse in the median, carried by {worse_seeds} seed(s) of {n}."
        )
    else:
        tail = ""
    if tie:
        size = "equal to TPC's (within the tie tolerance)"
    elif rel < 3:
        size = f"{abs(rel - 1):.1%} {'lower' if rel < 1 else 'higher'} than TPC's"
    else:
        size = f"{rel:.3g}× TPC's"
    return (
        f"**{method_label(method)}**: V is {size} (median V/V_TPC = {rel:.4g}); V fell below TPC's on "
        f"{on_seeds(better, n, len(seeds))}." + tail
    )


def _path_diagnostics(dm: pd.DataFrame, method: str) -> str:
    """A refine method's path over the seeds: the surrogate, the box, Theorem 5's bound, η·L on the path, the
    transfer condition and whether V fell."""
    neg = int((dm.surrogate_final < 0).sum())
    eta_l = pd.to_numeric(dm.get("eta_times_path_lipschitz"), errors="coerce")
    return (
        f"**{method_label(method)} diagnostics**: stopped at its budget with the objective still falling on "
        f"{falling_at_budget(dm)}/{len(dm)} seeds; final box-boundary fraction "
        f"{dm.boundary_fraction_final.mean():.0%}; L̃ ended below zero (so it cannot be a cost bound) on "
        f"{neg}/{len(dm)}; "
        + _theorem_text(dm)
        + (
            f"; η·max path secant = {format_number(eta_l.max())} "
            f"({'η ≤ 1/L on the path' if eta_l.max() <= 1 else 'η exceeded 1/L on the path'})"
            if np.isfinite(eta_l.max())
            else ""
        )
        + f"; transfer condition held on {count_flags(dm.transfer_condition_holds)}, "
        f"V fell on {count_flags(dm.deployment_cost_fell)}."
        + ("" if bool(dm.covered_by_theory.iloc[0]) else " (its objective changes during the run: outside the theory.)")
    )


def _theorem_text(dm: pd.DataFrame) -> str:
    """Theorem 5's bound on a method's paths: held on k/n in its rule's form, or no bound of that form (lbfgs, adam)."""
    rule = str(dm.rule.iloc[0]) if "rule" in dm and len(dm) else "?"
    flags = [f for f in dm.theorem1_bound_holds if f is not None and not (isinstance(f, float) and np.isnan(f))]
    if not flags:
        return f"Theorem 5's bound has no form for the {rule} rule (not a gradient-step rule)"
    form = {"armijo": "the armijo form"}.get(rule, "the constant-step form")
    return f"Theorem 5 bound held on {count_flags(dm.theorem1_bound_holds)} ({form})"
