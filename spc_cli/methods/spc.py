"""The paper's surrogate methods: F-SPC (θ_emp fixed), U-SPC (θ_emp recomputed), and plan-only.

F-SPC and U-SPC minimize the SPC surrogate of eq. (10); U-SPC recomputes θ_emp by eq. (7) every τ accepted
iterations. Plan-only minimizes the scenario-optimal plan's own cost, the self-evaluation F (docs/design.md §4.2).
"""

from __future__ import annotations

from ..surrogates import plan_only_objective, spc_surrogate
from ..sysid import empirical_evaluation_parameter
from .base import DescriptionInputs, MethodInfo, MethodInputs, MethodUnit, Problem, theta_only

__all__ = ["F_SPC", "U_SPC", "PLAN_ONLY"]


def _f_spc(inputs: MethodInputs) -> Problem:
    """F-SPC: the surrogate of eq. (10) at the θ_emp of the scenarios, held fixed."""
    model, cost, scenarios = inputs.task.model, inputs.task.cost, inputs.scenarios
    return Problem(lambda th, emp: spc_surrogate(model, th, emp, scenarios, cost), inputs.start, inputs.box, theta_only)


def _u_spc(inputs: MethodInputs) -> Problem:
    """U-SPC: F-SPC's surrogate, θ_emp recomputed by eq. (7) every τ accepted iterations."""
    model, cost, scenarios = inputs.task.model, inputs.task.cost, inputs.scenarios
    problem = _f_spc(inputs)

    def update(th):
        emp = empirical_evaluation_parameter(model, th, scenarios, cost)
        return emp.theta_emp, emp.distance

    problem.update_theta_emp, problem.tau = update, inputs.refine.tau
    return problem


def _plan_only(inputs: MethodInputs) -> Problem:
    """Plan-only: the self-evaluation F of the scenario-optimal plan, minimized over θ."""
    model, cost, scenarios = inputs.task.model, inputs.task.cost, inputs.scenarios
    return Problem(
        lambda th, _emp: plan_only_objective(model, th, scenarios, cost), inputs.start, inputs.box, theta_only
    )


def _describe_f_spc(about: DescriptionInputs) -> str:
    opt = about.config.refine.optimizer
    reading = (
        "; its @lipschitz reading: Algorithm 1's projected gradient with η = 1/L̂_∇"
        if about.config.refine.reads_lipschitz("f-spc")
        else ""
    )
    how = (
        "projected gradient on Θ"
        if opt.rule in ("armijo", "lipschitz", "fixed")
        else f"minimized over Θ by refine.optimizer ({opt.rule}{reading})"
    )
    return f"**F-SPC**: Algorithm 1's surrogate from {about.start}, {how}, θ_emp of eq. (7) held fixed."


def _describe_u_spc(about: DescriptionInputs) -> str:
    return (
        f"**U-SPC**: Remark 2 as implemented here: every τ = {about.config.refine.tau} accepted iterations θ_emp is "
        "recomputed by eq. (7) with θ^(0) replaced by the current iterate θ^(k) (counterfactual rollout of "
        "U*(θ^(k)) through θ^(k) with the fixed residuals W_i); the residuals stay those of θ_TPC."
    )


def _describe_plan_only(about: DescriptionInputs) -> str:
    return "**plan-only**: the ablation minimizing mean_i F_i(U_i*(θ), θ), the self-evaluation alone."


F_SPC = MethodUnit(
    MethodInfo("f-spc", "F-SPC", "the paper's surrogate, eq. (10), with θ_emp fixed at its least-squares value"),
    _describe_f_spc,
    build=_f_spc,
)
U_SPC = MethodUnit(
    MethodInfo(
        "u-spc",
        "U-SPC",
        "the paper's surrogate, eq. (10), with θ_emp recomputed by eq. (7) every refine.tau iterations",
        covered_by_theory=False,
        recomputes_theta_emp=True,
    ),
    _describe_u_spc,
    build=_u_spc,
)
PLAN_ONLY = MethodUnit(
    MethodInfo(
        "plan-only", "plan-only", "the scenario-optimal plan's own cost F alone (the surrogate without its θ_emp term)"
    ),
    _describe_plan_only,
    build=_plan_only,
)
