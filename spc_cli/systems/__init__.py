"""Plants (true simulators), parametric prediction models, and the system kinds that bind them to a config.

A system kind (:class:`SystemKind`) is one file of this package: its config section, its validation and the
task it builds. :data:`SYSTEM_KINDS` registers them; adding a kind is its file plus one line here
(``docs/design.md`` §2 shows how).
"""

from __future__ import annotations

import numpy as np

from .base import AffineParametricModel, Flight, Plant, SystemKind, Task
from .gymnasium_env import GYMNASIUM
from .linear import LINEAR, AR1Disturbance, LinearBenchmark, LinearPlant, full_linear_model
from .plugin import PLUGIN
from .quadrotor import (
    QUADROTOR,
    QuadrotorParams,
    QuadrotorPlant,
    QuadrotorTracking,
    Wind,
    nominal_theta,
    quadrotor_error_model,
)
from .references import ReferenceSpec, build_reference

__all__ = [
    "AffineParametricModel",
    "Flight",
    "Plant",
    "SystemKind",
    "Task",
    "SYSTEM_KINDS",
    "AR1Disturbance",
    "LinearPlant",
    "LinearBenchmark",
    "full_linear_model",
    "QuadrotorParams",
    "QuadrotorPlant",
    "QuadrotorTracking",
    "Wind",
    "nominal_theta",
    "quadrotor_error_model",
    "ReferenceSpec",
    "build_reference",
    "build_task",
    "system_kind",
]

#: every system kind, by its ``system.kind`` name (one line per kind)
SYSTEM_KINDS: dict[str, SystemKind] = {kind.name: kind for kind in (LINEAR, QUADROTOR, PLUGIN, GYMNASIUM)}


def system_kind(name: str) -> SystemKind:
    """The registered kind ``name`` (a config's ``system.kind``)."""
    return SYSTEM_KINDS[name]


def build_task(config, theta_tpc: np.ndarray | None = None) -> Task:
    """The task an (already validated) :class:`~spc_cli.config.ExperimentConfig` describes, built whole: its
    cost is fixed here and never reassigned (the tasks are frozen).

    ``theta_tpc`` (p,): θ_TPC, identify's θ. With ``cost.P: dare`` the terminal weight is the DARE of its model
    (:func:`~spc_cli.systems.base.task_cost`), the one every stage after identify uses (the stages reach it
    through ``RunContext.task``); without it, the DARE of the system's own model (collect and identify, before
    θ_TPC exists, and the tests that need no θ_TPC). Raises NumericalError when the DARE of θ_TPC has no
    stabilizing solution.
    """
    return system_kind(config.system.kind).build_task(config, theta_tpc)
