"""The refine optimizer: Θ (:mod:`.box`), the step rules (:mod:`.rules`), the projected-gradient loop and its
stops (:mod:`.projected_gradient`, :mod:`.results`), runs in rounds (:mod:`.rounds`) and the constrained solve
(:mod:`.constrained`). Pure numerics: it knows no method, system or stage."""

from __future__ import annotations

from .box import Box, resolve_box, trust_region
from .constrained import (
    ConstrainedRun,
    augmented_lagrangian,
    minimize_with_constraint,
    multiplier_update,
    projected_gradient_norm,
)
from .projected_gradient import OptimizerSettings, optimize
from .results import (
    AT_FLOOR_RELATIVE,
    PROBE_MARGIN,
    REPRODUCIBLE_RELATIVE,
    ROUNDING_CHAOTIC_ABOVE,
    ROUNDING_PROBE_SIZE,
    ROUNDING_PROBE_TRIGGER,
    STOP_REASONS,
    RefineDiverged,
    RefineResult,
    stop_counts,
)
from .rounds import concatenate_rounds, paired_improvement_p_value, warm_start
from .rules import PAPER_RULE, STEP_RULES, StepRule, estimate_gradient_lipschitz

__all__ = [
    "Box",
    "resolve_box",
    "trust_region",
    "ConstrainedRun",
    "augmented_lagrangian",
    "minimize_with_constraint",
    "multiplier_update",
    "projected_gradient_norm",
    "AT_FLOOR_RELATIVE",
    "REPRODUCIBLE_RELATIVE",
    "PROBE_MARGIN",
    "ROUNDING_CHAOTIC_ABOVE",
    "ROUNDING_PROBE_SIZE",
    "ROUNDING_PROBE_TRIGGER",
    "STOP_REASONS",
    "OptimizerSettings",
    "RefineDiverged",
    "RefineResult",
    "optimize",
    "stop_counts",
    "concatenate_rounds",
    "paired_improvement_p_value",
    "warm_start",
    "PAPER_RULE",
    "STEP_RULES",
    "StepRule",
    "estimate_gradient_lipschitz",
]
