"""Section *Methods*, and each method's describing sentence(s) with the report's facts. Pure: a report context in,
text out.

A method's sentences are its unit's ``describe`` (:class:`~spc_cli.methods.MethodUnit`), next to the method: a
list item of section *Methods* for the paper's methods and the references, a list item of the candidates' section
for a candidate beyond the paper, and a clause of the on-policy section's sentence for an on-policy method of the
paper's issue 5. :func:`describe` hands it the config and the facts the report knows (the prior in words, the
measured flight budget).
"""

from __future__ import annotations

import numpy as np

from ...methods import (
    CEILING,
    METHOD_UNITS,
    METHODS,
    PRIOR,
    REFERENCES,
    REGRET,
    SAME_BUDGET_LS,
    TRUTH,
    DescriptionInputs,
    base_method,
    split_method,
)
from ..context import ReportContext
from ..formatting import and_join
from ..labels import method_label
from .common import median_of, reference_note
from .rules import optimizer_field, optimizer_text

__all__ = [
    "describe",
    "GIVEN_TEXT",
    "GIVEN_NAMES",
    "flight_budget",
    "short_name",
    "methods_section",
    "onpolicy_prose",
]

#: how a model refine does not produce comes about, in the What counts table
GIVEN_TEXT = {"tpc": "closed form (least squares)", "nominal": "given (the physics prior)", "oracle": "given (θ_true)"}
#: their names in a sentence
GIVEN_NAMES = {"tpc": "TPC", "nominal": "the physics prior", "oracle": "the oracle"}
#: the paper's surrogates and their on-policy forms, called "SPC" in a verdict
SPC_SURROGATES = ("f-spc", "u-spc", "u-spc-onpolicy", "r-spc")


def short_name(method: str) -> str:
    """What a verdict calls a method: ``SPC`` for the paper's surrogates, else its label."""
    return "SPC" if method in SPC_SURROGATES else method_label(method)


def flight_budget(ctx: ReportContext) -> int:
    """The on-policy methods' flight budget: iter-LS's plant flights (mean over seeds), else the config's."""
    cfg = ctx.cfg
    flights = median_of(ctx.data.results, SAME_BUDGET_LS, "n_plant_flights")
    return (
        int(flights)
        if np.isfinite(flights)
        else cfg.n_train + cfg.refine.onpolicy.flights_per_update * cfg.refine.n_updates
    )


def describe(ctx: ReportContext, method: str) -> str:
    """The sentence(s) that describe a method (its unit's ``describe``), with the report's facts."""
    about = DescriptionInputs(ctx.cfg, ctx.facts.prior, flight_budget(ctx))
    return METHOD_UNITS[method].describe(about)


def onpolicy_prose(ctx: ReportContext) -> str:
    """The on-policy methods of the paper's issue 5 (not the candidates), one clause each, in one sentence: the
    regret first (the others' clauses refer to its θ_emp)."""
    methods = [m for m in METHODS if METHODS[m].onpolicy and not METHODS[m].candidate]
    return "; ".join(describe(ctx, m) for m in sorted(methods, key=lambda m: m != REGRET))


def _in_the_run(ctx: ReportContext, method: str) -> bool:
    """Whether section Methods describes a model: TPC always; a refine method that runs; a given one evaluated."""
    info = METHODS[method]
    if info.refined:
        return method in ctx.cfg.refine.methods
    return not info.reference or any(base_method(m) == method for m in ctx.cfg.evaluate.methods)


def methods_section(ctx: ReportContext) -> list[str]:
    """Section *Methods*: each of the paper's methods and references that runs, the treatments, Θ, the optimizer,
    the terminal weight, and the system's note on its model."""
    cfg = ctx.cfg
    opt = cfg.refine.optimizer
    step_text = (
        f"refine.optimizer, rule {opt.rule} ({optimizer_text(opt)}), at most {opt.max_iterations} iterations and "
        f"{optimizer_field(opt, 'max_evaluations', 100_000)} objective evaluations (section 'Optimized to convergence')"
        + (
            f"; per-method overrides: {', '.join(cfg.refine.optimizer_by_method)}"
            if cfg.refine.optimizer_by_method
            else ""
        )
        + _lipschitz_text(cfg)
    )
    truth_users = [method_label(m) for m in (TRUTH, CEILING) if _in_the_run(ctx, m)]
    P_text = (
        "P is the DARE of θ_TPC, held fixed for every model"
        + (f" (only {and_join(truth_users)} use the truth)" if truth_users else "")
        if cfg.cost.P == "dare"
        else "P as given in cost.P"
    )
    listed = [m for m in METHODS if not (METHODS[m].candidate or METHODS[m].onpolicy or METHODS[m].reference)]
    # the references last: the prior, the truth, the best model in Θ, then any other
    listed += sorted(REFERENCES, key=lambda m: (PRIOR, TRUTH, CEILING, m).index(m))
    described = [m for m in listed if _in_the_run(ctx, m)]
    lines = ["## Methods", "", *[f"- {describe(ctx, m)}" for m in described]]
    lines += [
        f"- {_treatment_text(ctx)}",
        f"- Θ: {_box_text(cfg)}; optimizer: {step_text}.",
        f"- Terminal weight: {P_text}.",
        *[f"- {line}" for line in reference_note(described)[:1]],
        "",
    ]
    if ctx.facts.model_note:
        lines += [ctx.facts.model_note, ""]
    return lines


def _box_text(cfg) -> str:
    """Θ in words: its centre and half-widths (and the physical range where there is a prior)."""
    box = cfg.refine.box
    center = "θ_nominal" if box.center == "nominal" else "θ_TPC"
    if box.radius is not None:
        text = f"{center} ± {box.radius} in every entry"
    elif box.relative is not None:
        text = f"{center} ± {box.relative:g}·|{center}| entry by entry"
    else:
        text = "explicit bounds"
    return text + (", intersected with each parameter's physically admissible range" if cfg.has_prior else "")


def _treatment_text(ctx: ReportContext) -> str:
    """How the evaluated controllers treat the disturbance: only the treatments evaluated (the rows: the system's)."""
    facts = ctx.facts
    treatments = {split_method(m)[1] for m in ctx.cfg.evaluated_methods}
    clauses = []
    if treatments & {"preview", "preview-full"}:
        clauses.append(
            f"**+preview** with the time-aligned mean training residual W̄ in {facts.preview_rows}"
            + facts.preview_note
            + " (a preview is the mean training residual of the controller's own model, eq. (5) with its θ; the "
            "objectives that plan over scenarios plan with θ_TPC's W̄, as eq. (5) defines them)"
        )
    if "dob" in treatments:
        clauses.append(
            "**+DOB** with an online disturbance observer (offset-free MPC: the mean of the last "
            f"{ctx.cfg.evaluate.dob_window} one-step residuals, held over the horizon" + facts.observer_note + ")"
        )
    if not clauses:
        return "Every controller plans with no disturbance model."
    return (
        "A controller's name is its model plus its disturbance treatment: a plain name plans with no disturbance "
        "model; " + "; ".join(clauses) + "."
    )


def _lipschitz_text(cfg) -> str:
    """Which methods the run also reads under η = 1/L̂_∇ (all, the listed ones, or none)."""
    ablation = cfg.refine.lipschitz_ablation
    if not ablation:
        return ""
    if ablation is True:
        return "; each method also as <method>@lipschitz, η = 1/L̂_∇"
    listed = ", ".join(m for m in cfg.refine.methods if cfg.refine.reads_lipschitz(m))
    return f"; {listed} also as <method>@lipschitz, η = 1/L̂_∇ (the others not, to keep the run's time)"
