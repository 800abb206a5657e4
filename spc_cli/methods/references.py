"""The models ``spc refine`` does not produce: TPC (least squares, eq. (4)), and the references that use
knowledge no method has: the physics prior θ_nominal and the truth θ_true (a † in reports)."""

from __future__ import annotations

from .base import MethodInfo, MethodUnit

__all__ = ["TPC", "NOMINAL", "ORACLE"]

TPC = MethodUnit(MethodInfo("tpc", "TPC", refined=False, step_rule=False, theta_source="identify"))
NOMINAL = MethodUnit(
    MethodInfo(
        "nominal",
        "nominal (physics prior)",
        refined=False,
        step_rule=False,
        reference=True,
        needs_prior=True,
        theta_source="prior",
    )
)
ORACLE = MethodUnit(
    MethodInfo(
        "oracle",
        "oracle (θ_true)",
        refined=False,
        step_rule=False,
        reference=True,
        needs_truth=True,
        theta_source="truth",
    )
)
