"""The ceiling: the reference argmin_Θ V, with the truth (the plant and deployment scenarios of its own).

It minimizes V (eq. (3)) on a draw of deployment scenarios other than the one V is reported on
(``refine.ceiling.separate_draw``), from θ_TPC, θ_true (where it is in the model class, projected onto Θ) and
``random_starts`` seeded points of Θ, and keeps the lowest of the runs whose result counts.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from ..optim import RefineResult, optimize
from ..schema import Strict, config_error
from .base import DescriptionInputs, MethodInfo, MethodInputs, MethodUnit, Problem, theta_only

__all__ = ["CeilingConfig", "CEILING"]


class CeilingConfig(Strict):
    """The reference argmin_Θ V: multi-start, optimized on a draw of deployment scenarios of its own."""

    starts: list[Literal["tpc", "truth"]] = ["tpc", "truth"]
    """Named starts: θ_TPC (θ_nominal where refine.start is nominal), and θ_true where it lies in the model class
    (projected onto Θ)."""
    random_starts: Annotated[int, Field(ge=0)] = 2
    """Further starts drawn uniformly in Θ (seeded per run)."""
    separate_draw: bool = True
    """Its own deployment scenarios (as many as evaluate.n_deploy), not the draw V is reported on (false: V is
    optimized on the reported draw)."""


def _multistart(problem: Problem, settings, emp0, V, rng, progress=None) -> RefineResult:
    """One run from each start; the lowest final objective among the runs that count (else of all)."""
    runs = []
    for label, point in problem.starts or []:
        res = optimize(problem.objective, point, emp0, problem.box, settings, rng, deployment_cost=V)
        runs.append((label, res))
    pool = [(label, res) for label, res in runs if res.counts] or runs
    label, best = min(pool, key=lambda run: float(run[1].trace["loss"][-1]))
    summary = "; ".join(f"{lab}: {res.stop_reason}, {float(res.trace['loss'][-1]):.8g}" for lab, res in runs)
    best.stop_detail = f"{best.stop_detail}; lowest of {len(runs)} starts from {label} ({summary})"
    return best


def _build(inputs: MethodInputs) -> Problem:
    """V on its own draw of deployment scenarios, and its starts."""
    task, spec = inputs.task, inputs.refine.ceiling
    draw = task.deployment_scenarios(inputs.rng("deploy-ceiling")) if spec.separate_draw else inputs.deployment
    w_bar = inputs.scenarios.w_bar

    def objective(th, _emp):
        return task.deployment_objective(th, w_bar, draw)

    starts: list[tuple[str, np.ndarray]] = []
    if "tpc" in spec.starts:
        starts.append(("θ_TPC" if inputs.refine.start == "tpc" else "θ_nominal", inputs.start))
    truth = task.theta_true
    if "truth" in spec.starts and truth is not None:
        starts.append(("θ_true", inputs.box.project(np.asarray(truth, dtype=float))))
    rng = inputs.rng("ceiling-starts")
    box = inputs.box
    for j in range(spec.random_starts):
        starts.append((f"random {j + 1}", box.lower + rng.random(box.lower.shape) * box.width))
    if not starts:
        raise inputs.config_error("refine.ceiling: no start (θ_true is not in this model class); set random_starts ≥ 1")
    return Problem(objective, starts[0][1], box, theta_only, starts=starts, solve=_multistart)


def _validate(cfg, source: str) -> None:
    """The ceiling needs a known truth and a linear plant's gradient, and at least one start."""
    if not cfg.system_kind.has_ceiling:
        raise config_error(
            source,
            "refine.methods",
            "ceiling",
            "no 'ceiling' here: it minimizes V itself, which needs a known truth and a linear plant's gradient",
        )
    ceiling = cfg.refine.ceiling
    if len(ceiling.starts) + ceiling.random_starts < 1:
        raise config_error(
            source,
            "refine.ceiling.random_starts",
            ceiling.random_starts,
            "at least one start for the ceiling (refine.ceiling.starts lists none): e.g. random_starts: 2",
        )


def _describe(about: DescriptionInputs) -> str:
    return (
        "**ceiling**† (a reference): argmin over Θ of V(θ) itself (Definition 1 with the true plant and the "
        "deployment scenarios), by the same optimizer, with V's exact gradient (the adjoint of eq. (16) with "
        "the true plant's input gradient in place of θ_emp's): the best any model in Θ does on this metric."
    )


CEILING = MethodUnit(
    MethodInfo(
        "ceiling",
        "ceiling (argmin_Θ V)",
        "the reference argmin_Θ V, found with the truth on deployment scenarios of its own",
        reference=True,
        needs_truth=True,
    ),
    _describe,
    sections=(("ceiling", CeilingConfig, CeilingConfig()),),
    build=_build,
    validate=_validate,
)
