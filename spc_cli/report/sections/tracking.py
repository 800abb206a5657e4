"""The tracking layout: a report whose headline is the RMSE of tracking a reference (the paper's quadrotor), with
Table I, the physics prior, the evaluation conditions, the identification and the test flights. Pure: a report
context in, lines and figure builders out."""

from __future__ import annotations

from functools import partial

import numpy as np
import pandas as pd

from ...methods import BASELINE, METHODS, base_method
from ..context import ReportContext
from ..figures import figure_paths, figure_position_error, figure_trajectories
from ..labels import method_label
from ..tables import TABLE_I_METHODS, TABLE_I_METRICS, condition_table, diagnostics_table, paper_table_one, table_one
from .candidates import candidates_section
from .common import has_path, path_stops, reference_note
from .onpolicy import onpolicy_section
from .step_rule import step_rule_section
from .sweep import sweep_section
from .tracking_findings import attribution_lines, reference_lines, tracking_findings

__all__ = ["tracking_sections"]

#: the diagnostics table's columns (diagnostics.csv names)
DIAGNOSTIC_COLUMNS = [
    "lipschitz_estimate",
    "max_path_lipschitz",
    "step_size",
    "surrogate_initial",
    "surrogate_final",
    "spread_share_initial",
    "boundary_fraction_final",
    "theta_displacement",
    "theta_emp_distance",
]


def tracking_sections(ctx: ReportContext) -> list[str]:
    """The sections after the common ones: the metrics, Table I and the tables, the identification, the
    conditions, the on-policy methods, the candidates, the sweeps, the paper's table, the findings, the
    diagnostics and the figures."""
    data = ctx.data
    first = ctx.run_seeds[0]  # the rollouts are the first run's
    ctx.figures["trajectories.png"] = partial(
        figure_trajectories, {m: runs[0] for m, runs in data.rollouts.items()}, first
    )
    ctx.figures["position_error.png"] = partial(figure_position_error, data.rollouts, ctx.tracking.dt_s, first)
    paths = {m: t for m, t in data.traces.items() if has_path(m)}
    if paths:  # a run of least-squares methods only has no step-rule path to draw
        ctx.figures["surrogate_path.png"] = partial(
            figure_paths,
            paths,
            "loss",
            "L̃(θ^(k)) / |L̃(θ^(0))|",
            "The refine objective along the paths",
            path_stops(data.diag, paths),
        )
    sweep_metrics = ["rmse", "cl_cost", "pred_mse"]
    return [
        *_metric_lines(ctx),
        *_tables(ctx),
        "## Identification",
        "",
        *[f"- {line}" for line in _identification_lines(ctx)],
        "",
        *_conditions_section(ctx),
        *onpolicy_section(ctx, with_figure=False),
        *candidates_section(ctx),
        *sweep_section(ctx, {m: TABLE_I_METRICS.get(m, m) for m in sweep_metrics}),
        "",
        "## Table I: the paper's numbers (quoted for comparison, not produced here)",
        "",
        paper_table_one(),
        "",
        "Absolute scales differ (the paper does not define its cost and effort in full); compare changes relative "
        "to TPC.",
        "",
        "## Where we agree with the paper and where not",
        "",
        *[f"- {line}" for line in tracking_findings(ctx)],
        "",
        *_diagnostics(ctx),
        "## Figures",
        "",
        "![closed-loop trajectories](figures/trajectories.png)",
        "",
        "![position error over time](figures/position_error.png)",
        "",
        "![surrogate and gradient-mapping bound](figures/surrogate_and_bound.png)",
        "",
        "![the objective along the path](figures/surrogate_path.png)",
        "",
    ]


def _metric_lines(ctx: ReportContext) -> list[str]:
    """What each tracking metric is."""
    facts = ctx.tracking
    return [
        "## Metrics",
        "",
        "- **RMSE (m)**: sqrt of the mean over test flights and steps of ‖p − p_ref‖², the Euclidean position error "
        "along the closed loop.",
        "- **CL cost**: eq. (2) in error coordinates along the closed loop, "
        "Σ_t (eᵀQe + δuᵀRδu) + e_TᵀPe_T, δu the deviation from the nominal feedforward; mean over test flights.",
        f"- **Ctrl eff.**: Σ_t ‖δu_t‖² ({facts.effort_units}), mean over test flights.",
        "- **Pred MSE**: one-step prediction MSE of the error model (with its reference propagation term) on the "
        f"test flights, mean over the {len(facts.state_names)} components.",
        f"- Closed loop: Clarabel MPC (horizon {ctx.cfg.evaluate.closed_loop.horizon}, the plant's input bounds) on the "
        "true nonlinear plant from each test flight's initial condition, under the same wind as the data.",
        "",
    ]


def _tables(ctx: ReportContext) -> list[str]:
    """Table I (ours), the references, the ablations, the step-rule section and the attribution."""
    data, methods = ctx.data, list(ctx.cfg.evaluate.methods)
    references = [m for m in methods if METHODS[base_method(m)].reference]
    ablations = [m for m in methods if m not in TABLE_I_METHODS and m not in references]
    marks = data.marks([*TABLE_I_METHODS, *references, *ablations])
    results, cells = data.results, data.cells
    return [
        "## Table I: ours",
        "",
        "The paper's F-SPC and U-SPC inject the wind preview into the prediction model and the feedforward tilt "
        "reference, so their columns here are F-SPC+preview and U-SPC+preview; TPC, CW-Reg and DiffCtrl plan with no "
        "disturbance model, as in the paper.",
        "",
        table_one(results, TABLE_I_METHODS, marks=marks, cells=cells),
        *data.mark_note(marks, TABLE_I_METHODS),
        "",
        "## References: the physics prior",
        "",
        f"θ_nominal {ctx.facts.prior_summary}, which no identified θ uses; a method is judged by how much of the gap "
        "to it, at the same disturbance treatment, it closes.",
        "",
        table_one(results, references, marks=marks, cells=cells) if references else "none configured",
        "",
        *[f"- {line}" for line in reference_lines(ctx)],
        "",
        "## Ablations (same metrics)",
        "",
        table_one(results, ablations, marks=marks, cells=cells) if ablations else "none configured",
        *data.mark_note(marks, ablations),
        "",
        *reference_note(ablations),
        *step_rule_section(ctx),
        "## Where the change from TPC comes from",
        "",
        *[f"- {line}" for line in attribution_lines(ctx)],
        "",
    ]


def _conditions_section(ctx: ReportContext) -> list[str]:
    """Section *Generalization*: the RMSE under each evaluation condition beyond the nominal one."""
    cfg, data = ctx.cfg, ctx.data
    conds = [c.name for c in cfg.evaluate.conditions]
    if len(conds) < 2:
        return []
    described = ", ".join(
        f"{c.name} (wind × {c.wind_scale:g}{', random gust phases' if c.random_phase else ''})"
        for c in cfg.evaluate.conditions
    )
    methods = [m for m in cfg.evaluate.methods if not cfg.nominal_condition_only(m)]
    marks = data.marks(methods)
    return [
        "## Generalization: RMSE (m) under other winds",
        "",
        f"Evaluation conditions, training data unchanged: {described}.",
        "",
        condition_table(data.results, methods, conds, marks=marks, cells=data.cells),
        *data.mark_note(marks, methods),
        "",
    ]


def _identification_lines(ctx: ReportContext) -> list[str]:
    """Θ against θ_nominal and θ_TPC, and the size of W̄'s rows (the rows no disturbance enters should be about
    zero)."""
    diag = ctx.data.diag
    d0 = diag.drop_duplicates("seed") if "seed" in diag else pd.DataFrame({"seed": []})  # no refine method: no rows
    out = []
    for column, name in (("nominal_outside_theta", "θ_nominal"), ("tpc_outside_theta", "θ_TPC")):
        if column not in d0:
            continue
        outside = {int(r.seed): r[column] for _, r in d0.iterrows() if isinstance(r[column], str) and r[column]}
        if not outside:
            out.append(f"{name} lies in Θ on every seed.")
        else:
            listed = "; ".join(f"seed {seed}: {entries.replace(',', ', ')}" for seed, entries in outside.items())
            flag = " **The box excludes the physics prior: no method can reach it.**" if name == "θ_nominal" else ""
            out.append(f"{name} lies outside Θ in these entries ({listed}).{flag}")
    out += _residual_lines(ctx)
    out += _prior_lines(ctx, d0)
    return out


def _residual_lines(ctx: ReportContext) -> list[str]:
    """The largest |entry| of W̄ per row group over the flight and the seeds."""
    facts = ctx.tracking
    state_names, wind_rows = facts.state_names, facts.wind_rows
    rows = [r for r in ctx.data.residual_rows.values() if r is not None]
    if not rows:
        return []
    worst = np.max(np.array(rows), axis=0)
    wind = [state_names[k] for k in wind_rows]
    other = [k for k in range(len(state_names)) if k not in wind_rows]
    largest_other = max(other, key=lambda k: worst[k])
    return [
        f"W̄, the mean training residual, largest |entry| over the flight and the seeds: wind rows "
        f"({', '.join(wind)}) up to {max(worst[k] for k in wind_rows):.2e}; the other rows up to "
        f"{worst[largest_other]:.2e} ({state_names[largest_other]}); attitude rows up to "
        f"{max(worst[k] for k in facts.attitude_rows):.1e}. {facts.residual_note}"
    ]


def _prior_lines(ctx: ReportContext, d0: pd.DataFrame) -> list[str]:
    """θ_TPC's attitude lags and gains against the prior's, and its largest relative difference."""
    facts, thetas = ctx.tracking, ctx.data.thetas
    nominal = np.asarray(facts.theta_nominal, dtype=float)
    if BASELINE not in thetas or not len(nominal):
        return []
    rel = np.abs(thetas["tpc"] / nominal - 1)
    k = int(np.argmax(rel))
    attitude = ", ".join(f"{thetas['tpc'][j]:.5f}" for j in (*facts.lag_parameters, *facts.gain_parameters))
    return [
        f"θ_TPC against the physics prior ({f'seed {int(d0.seed.min())}' if len(d0) else 'the first seed'}): "
        "the attitude lags and gains "
        f"{attitude} against "
        f"{nominal[facts.lag_parameters[0]]:.5f} and {nominal[facts.gain_parameters[0]]:.5f}; the largest relative "
        f"difference is {facts.parameter_names[k]} ({rel[k]:.1%}), where {facts.unmodelled} enter least squares"
        + (f", and where {facts.prior_mismatch}." if facts.prior_mismatch else ".")
    ]


def _diagnostics(ctx: ReportContext) -> list[str]:
    """The optimizers' diagnostics (mean over seeds) and the first seed's parameters against the prior."""
    facts, thetas = ctx.tracking, ctx.data.thetas
    nominal = facts.theta_nominal
    cols = ["nominal physics", *[method_label(m) for m in thetas]]
    theta_lines = ["| parameter | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for k, name in enumerate(facts.parameter_names):
        values = " | ".join(f"{t[k]:.5g}" for t in thetas.values())
        theta_lines.append(f"| `{name}` | {nominal[k]:.5g} | {values} |")
    return [
        "## Diagnostics, mean over seeds",
        "",
        *diagnostics_table(ctx.data.diag, DIAGNOSTIC_COLUMNS),
        "",
        f"Parameters of seed {int(ctx.data.per_seed.seed.min())} (the error model's {len(facts.parameter_names)} "
        "entries):",
        "",
        *theta_lines,
        "",
    ]
