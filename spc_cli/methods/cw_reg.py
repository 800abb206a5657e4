"""CW-Reg: prediction loss plus λ × the plan's own cost, both normalized at θ_TPC, with its λ sweep."""

from __future__ import annotations

from typing import Annotated

from pydantic import ConfigDict, Field

from ..schema import Strict
from ..surrogates import cw_reg_objective, plan_only_objective
from ..sysid import PredictionLoss
from .base import DescriptionInputs, MethodInfo, MethodInputs, MethodUnit, Problem, theta_only

__all__ = ["CWRegConfig", "CW_REG"]


class CWRegConfig(Strict):
    """CW-Reg: ``L_pred(θ)/L_pred(θ_TPC) + λ F̄(θ)/F̄(θ_TPC)`` (both terms normalized at θ_TPC)."""

    lam: Annotated[float, Field(ge=0, alias="lambda")] = 1.0
    """λ (key ``lambda``), the dimensionless weight of the control term F̄(θ)/F̄(θ_TPC) beside L_pred(θ)/L_pred(θ_TPC)
    (Remark 1); a sweep point cw-reg@<λ> runs with its own λ instead."""
    sweep: list[Annotated[float, Field(ge=0)]] = []
    """Extra λ values run for the report's appendix (each becomes method cw-reg@<λ>)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)


def _build(inputs: MethodInputs) -> Problem:
    """CW-Reg at the config's λ, or at a sweep point's (cw-reg@<λ>)."""
    model, cost, scenarios, theta0 = inputs.task.model, inputs.task.cost, inputs.scenarios, inputs.theta0
    E_tr, U_tr = inputs.training_data()
    lam = inputs.method.lam if inputs.method.lam is not None else inputs.refine.cw_reg.lam
    pred = PredictionLoss.from_data(model, E_tr, U_tr)
    scale_pred = max(pred.value(theta0), 1e-300)
    scale_ctrl = plan_only_objective(model, theta0, scenarios, cost).value

    def objective(th, _emp):
        return cw_reg_objective(model, th, scenarios, cost, pred, lam, scale_pred, scale_ctrl)

    return Problem(objective, inputs.start, inputs.box, theta_only)


def _sweep(refine) -> tuple[str, float, list[float]]:
    return "λ", refine.cw_reg.lam, list(refine.cw_reg.sweep)


def _describe(about: DescriptionInputs) -> str:
    return (
        "**CW-Reg** (Remark 1): minimizes L_pred(θ)/L_pred(θ_TPC) + λ·F̄(θ)/F̄(θ_TPC), "
        f"λ = {about.config.refine.cw_reg.lam:g}, "
        "with L_pred the one-step prediction loss of eq. (4) and F̄ = mean_i F_i(U_i*(θ), θ); both terms are "
        "normalized at θ_TPC so λ is dimensionless (the literal L_pred + λ'F̄ with λ' = λ·L_pred(θ_TPC)/F̄(θ_TPC)). "
        "Same optimizer and Θ."
    )


CW_REG = MethodUnit(
    MethodInfo(
        "cw-reg",
        "CW-Reg",
        "prediction loss plus λ × the plan's own cost, both normalized at θ_TPC (@<λ>: one weight)",
        needs_plant_data=True,
        has_sweep=True,
    ),
    _describe,
    sections=(("cw_reg", CWRegConfig, CWRegConfig()),),
    build=_build,
    sweep=_sweep,
)
