"""The models ``spc refine`` does not produce: TPC (least squares, eq. (4)), and the references that use
knowledge no method has: the physics prior θ_nominal and the truth θ_true (a † in reports)."""

from __future__ import annotations

from .base import DescriptionInputs, MethodInfo, MethodUnit

__all__ = ["TPC", "NOMINAL", "ORACLE"]


def _tpc(about: DescriptionInputs) -> str:
    return "**TPC**: θ_TPC, least squares on the training trajectories, eq. (4)."


def _nominal(about: DescriptionInputs) -> str:
    return f"**nominal** (a reference, not a method): the physics prior θ_nominal, {about.prior}"


def _oracle(about: DescriptionInputs) -> str:
    return "**oracle**† (a reference): θ_true, with the same scenarios W̄."


TPC = MethodUnit(
    MethodInfo(
        "tpc",
        "TPC",
        "least squares, eq. (4): the prediction-optimal model every method is judged against",
        refined=False,
        step_rule=False,
        theta_source="identify",
    ),
    _tpc,
)
NOMINAL = MethodUnit(
    MethodInfo(
        "nominal",
        "nominal (physics prior)",
        "the physics prior θ_nominal (a reference, on systems that have one)",
        refined=False,
        step_rule=False,
        reference=True,
        needs_prior=True,
        theta_source="prior",
    ),
    _nominal,
)
ORACLE = MethodUnit(
    MethodInfo(
        "oracle",
        "oracle (θ_true)",
        "the truth θ_true (a reference, where it is in the model class)",
        refined=False,
        step_rule=False,
        reference=True,
        needs_truth=True,
        theta_source="truth",
    ),
    _oracle,
)
