"""Every method's describing sentence(s), and section *Methods*. Pure: a report context in, text out.

:data:`METHOD_PROSE` holds one function per method (its name the key), each returning the sentence(s) that
describe it as its section prints them: a list item of section *Methods* for the paper's methods and the
references, a list item of the candidates' section for a candidate beyond the paper, and a clause of the on-policy
section's paragraph for an on-policy method of the paper's issue 5. Each function can move next to its method.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ...methods import METHODS, base_method
from ..context import ReportContext
from ..labels import REFERENCE_NOTE, method_label
from .common import mean_of
from .rules import optimizer_field, optimizer_text

__all__ = [
    "METHOD_PROSE",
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
    flights = mean_of(ctx.data.results, "iter-ls", "n_plant_flights")
    return (
        int(flights)
        if np.isfinite(flights)
        else cfg.n_train + cfg.refine.onpolicy.flights_per_update * cfg.refine.n_updates
    )


def _start(ctx: ReportContext) -> str:
    return "θ_nominal (the physics prior)" if ctx.cfg.refine.start == "nominal" else "θ_TPC"


def _tpc(ctx: ReportContext) -> str:
    return "**TPC**: θ_TPC, least squares on the training trajectories, eq. (4)."


def _f_spc(ctx: ReportContext) -> str:
    opt = ctx.cfg.refine.optimizer
    how = (
        "projected gradient on Θ"
        if opt.rule in ("armijo", "lipschitz", "fixed")
        else f"minimized over Θ by refine.optimizer ({opt.rule}; its @lipschitz reading: Algorithm 1's projected "
        "gradient with η = 1/L̂_∇)"
    )
    return f"**F-SPC**: Algorithm 1's surrogate from {_start(ctx)}, {how}, θ_emp of eq. (7) held fixed."


def _u_spc(ctx: ReportContext) -> str:
    return (
        f"**U-SPC**: Remark 2 as implemented here: every τ = {ctx.cfg.refine.tau} accepted iterations θ_emp is "
        "recomputed by eq. (7) with θ^(0) replaced by the current iterate θ^(k) (counterfactual rollout of "
        "U*(θ^(k)) through θ^(k) with the fixed residuals W_i); the residuals stay those of θ_TPC."
    )


def _plan_only(ctx: ReportContext) -> str:
    return "**plan-only**: the ablation minimizing mean_i F_i(U_i*(θ), θ), the self-evaluation alone."


def _cw_reg(ctx: ReportContext) -> str:
    return (
        "**CW-Reg** (Remark 1): minimizes L_pred(θ)/L_pred(θ_TPC) + λ·F̄(θ)/F̄(θ_TPC), "
        f"λ = {ctx.cfg.refine.cw_reg.lam:g}, "
        "with L_pred the one-step prediction loss of eq. (4) and F̄ = mean_i F_i(U_i*(θ), θ); both terms are "
        "normalized at θ_TPC so λ is dimensionless (the literal L_pred + λ'F̄ with λ' = λ·L_pred(θ_TPC)/F̄(θ_TPC)). "
        "Same optimizer and Θ."
    )


def _diffctrl(ctx: ReportContext) -> str:
    settings = ctx.cfg.refine.diffctrl
    plans = {"none": "no disturbance model", "preview": "the +preview rows of W̄", "preview-full": "all rows of W̄"}
    return (
        "**DiffCtrl** (Amos et al., 2018): learns θ and log diag(Q), log diag(R) (within "
        f"±{settings.log_weight_radius:g} of the task weights' logs) by back-propagating through the "
        "MPC layer the loss mean_s J_task(x_{0,s}, U_s*(θ, Q, R); θ_TPC, W_s): each window s starts at a recorded "
        "state of a training trajectory, U_s* is the controller's QP solution there (input bounds included; it "
        f"plans with {plans[settings.disturbance]}), and the plan is scored with the task weights under "
        "θ_TPC driven by that window's recorded residuals W_s (the data SPC uses, no more). Gradients by implicit "
        "differentiation of the QP's KKT conditions at the solution with the active bounds held. Its controller "
        "keeps the learned weights at evaluation."
    )


def _nominal(ctx: ReportContext) -> str:
    return f"**nominal** (a reference, not a method): the physics prior θ_nominal, {ctx.facts.prior}"


def _oracle(ctx: ReportContext) -> str:
    return "**oracle**† (a reference): θ_true, with the same scenarios W̄."


def _ceiling(ctx: ReportContext) -> str:
    return (
        "**ceiling**† (a reference): argmin over Θ of V(θ) itself (Definition 1 with the true plant and the "
        "deployment scenarios), by the same optimizer, with V's exact gradient (the adjoint of eq. (16) with "
        "the true plant's input gradient in place of θ_emp's): the best any model in Θ does on this metric."
    )


def _r_spc(ctx: ReportContext) -> str:
    return (
        "R-SPC minimizes the regret under θ_emp, mean_i [F_i(U_i*(θ), θ_emp) − F_i(U_i*(θ_emp), θ_emp)] ≥ 0, plus "
        f"ρ‖θ − θ_TPC‖² (ρ = {ctx.cfg.refine.onpolicy.rho:g})"
    )


def _u_spc_onpolicy(ctx: ReportContext) -> str:
    return "U-SPC (on-policy) is the paper's surrogate with that θ_emp"


def _iter_ls(ctx: ReportContext) -> str:
    return f"iter-LS spends the budget, {flight_budget(ctx)} flights, on repeated least squares"


def _candidate(method: str, text: str) -> Callable[[ReportContext], str]:
    """A candidate's list item in its section: its label and what it is."""
    return lambda ctx: f"**{method_label(method)}**: {text}."


#: one function per method: the sentence(s) that describe it, as its section prints them (the module docstring)
METHOD_PROSE: dict[str, Callable[[ReportContext], str]] = {
    "tpc": _tpc,
    "f-spc": _f_spc,
    "u-spc": _u_spc,
    "plan-only": _plan_only,
    "cw-reg": _cw_reg,
    "diffctrl": _diffctrl,
    "nominal": _nominal,
    "oracle": _oracle,
    "ceiling": _ceiling,
    "r-spc": _r_spc,
    "u-spc-onpolicy": _u_spc_onpolicy,
    "iter-ls": _iter_ls,
    "pc-diffctrl": _candidate(
        "pc-diffctrl",
        "DiffCtrl's loss subject to L_pred(θ) ≤ (1 + ε)·L_pred(θ_TPC), the ε-constraint form of CW-Reg "
        "(bounded by construction), solved by augmented-Lagrangian rounds (each an inner solve to the optimizer's "
        "stopping rule, then λ ← max(0, λ + μg)); DiffCtrl's loss in place of R-SPC's regret, whose minimizer is "
        "θ_emp, the least-squares fit (so it would return iter-LS)",
    ),
    "rollout-diffctrl": _candidate(
        "rollout-diffctrl",
        "DiffCtrl trained on its own plant rollouts: each round first flies training flights with "
        "the LQR of its incumbent θ (the collect policy), whose windows join the training windows, then optimizes "
        "inside a trust region of Θ's half-widths around the incumbent; a held-out judge flies the controller it "
        "would deploy (its MPC with the learned weights, as evaluate flies it, without a disturbance preview: its "
        "+preview row deploys the θ this plain judge chose) on the same held-out flights every round (common "
        "random numbers), θ_TPC's own controller first (round 0), and a round replaces the incumbent only if a "
        "one-sided paired t-test over those flights finds its cost (eq. (2)) lower at "
        "`refine.rollout_diffctrl.test_level`; every flight, the judge's included, counts in the budget (iter-LS's)",
    ),
    "ar-ls": _candidate(
        "ar-ls",
        "least squares with an AR(1) noise model around the disturbance's mean, e_t = Φe_{t−1} + c + ν_t (the "
        "prediction-error method with a noise model, the direct method of closed-loop identification), in (θ, Φ, c) "
        "jointly over θ ∈ Θ by scipy's trust-region least squares, from θ_TPC to the optimizer's tolerance on its "
        "projected gradient",
    ),
    "pw-ls": _candidate(
        "pw-ls",
        "eq. (4) with each one-step error weighted by the terminal weight P (the cost-to-go, so eᵀPe is what "
        "the error costs the closed loop to second order): the one-step form of identification for control",
    ),
}


def onpolicy_prose(ctx: ReportContext) -> str:
    """The on-policy methods of the paper's issue 5 (not the candidates), one clause each, in one sentence."""
    methods = [m for m in METHOD_PROSE if METHODS[m].onpolicy and not METHODS[m].candidate]
    return "; ".join(METHOD_PROSE[m](ctx) for m in methods)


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
    P_text = (
        "P is the DARE of θ_TPC, held fixed for every model (only the oracle and the ceiling use the truth)"
        if cfg.cost.P == "dare"
        else "P as given in cost.P"
    )
    described = [m for m in METHOD_PROSE if not (METHODS[m].candidate or METHODS[m].onpolicy) and _in_the_run(ctx, m)]
    lines = ["## Methods", "", *[f"- {METHOD_PROSE[m](ctx)}" for m in described]]
    lines += [
        f"- {_treatment_text(ctx)}",
        f"- Θ: {_box_text(cfg)}; optimizer: {step_text}.",
        f"- Terminal weight: {P_text}.",
        f"- {REFERENCE_NOTE}",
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
    """How the evaluated controllers treat the disturbance, from their names (the rows: the system's)."""
    facts = ctx.facts
    return (
        "A controller's name is its model plus its disturbance treatment: a plain name plans with no disturbance "
        f"model; **+preview** with the time-aligned mean training residual W̄ in {facts.preview_rows}"
        + facts.preview_note
        + " (a preview is the mean training residual of the controller's own model, eq. (5) with its θ; the "
        "SPC surrogates and DiffCtrl's training plan with θ_TPC's W̄, as eq. (5) defines the scenarios)"
        + f"; **+DOB** with an online disturbance observer (offset-free MPC: the mean of the last "
        f"{ctx.cfg.evaluate.dob_window} one-step residuals, held over the horizon" + facts.observer_note + ")."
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
