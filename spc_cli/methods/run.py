"""One method, whole: its inputs in, its result out (the refine stage runs a method, and the rounding probe reruns
it, through here).

A closed form (iter-LS, AR-LS, PW-LS) is its unit's ``solve``; a method with a step rule is its unit's ``build``
run by the shared driver (:func:`spc_cli.methods.step_rule.solve`). Either way the result carries which entries
of θ_TPC and θ_nominal lie outside Θ.
"""

from __future__ import annotations

import numpy as np

from . import unit_of
from .base import MethodInputs, MethodResult, MethodUnit
from .step_rule import optimizer_settings, rerun_perturbed
from .step_rule import solve as solve_step_rule

__all__ = ["run_method", "rerun_method"]


def _built(unit: MethodUnit, inputs: MethodInputs):
    if unit.build is None:  # a bug, not data: a closed form has a solve, and only a step-rule method is probed
        raise TypeError(f"refine {inputs.method.model}: a refine method without a build")
    return unit.build(inputs)


def run_method(inputs: MethodInputs) -> MethodResult:
    """Run the method ``inputs.method`` names on its inputs.

    Raises
    ------
    RefineDiverged where the loss became non-finite (its trace up to the failure attached), NumericalError naming
    the method and seed where a solve failed, ConfigError naming the config file where it cannot run.
    """
    unit = unit_of(inputs.method.model)
    result = unit.solve(inputs) if unit.solve is not None else solve_step_rule(inputs, _built(unit, inputs))
    result.diagnostics.update(inputs.outside_theta_set())
    return result


def rerun_method(inputs: MethodInputs, kept_start: np.ndarray | None) -> tuple[str, object]:
    """The rounding probe's rerun of a method with a step rule (:func:`~spc_cli.methods.step_rule.rerun_perturbed`):
    its problem built again from ``inputs``, its start and θ_emp perturbed, nothing written."""
    problem = _built(unit_of(inputs.method.model), inputs)
    return rerun_perturbed(inputs, problem, optimizer_settings(inputs, problem), kept_start)
