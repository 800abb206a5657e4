"""``min f(θ) s.t. g(θ) ≤ 0`` over Θ by augmented-Lagrangian rounds (Powell–Hestenes–Rockafellar)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..surrogates import SurrogateEvaluation
from .box import Box
from .projected_gradient import OptimizerSettings, optimize, scale_of
from .results import RefineResult
from .rounds import warm_start

__all__ = [
    "augmented_lagrangian",
    "multiplier_update",
    "ConstrainedRun",
    "projected_gradient_norm",
    "minimize_with_constraint",
]


def augmented_lagrangian(
    objective: SurrogateEvaluation,
    constraint: float,
    constraint_gradient: np.ndarray,
    multiplier: float,
    penalty: float,
) -> SurrogateEvaluation:
    """The augmented Lagrangian (Powell–Hestenes–Rockafellar) of ``min f s.t. g ≤ 0`` at one point.

    .. math:: L_A(θ) = f(θ) + \\frac{μ}{2} \\left[\\max(0, g(θ) + λ/μ)^2 − (λ/μ)^2\\right], \\quad
              ∇L_A = ∇f + \\max(0, λ + μ g) ∇g

    continuously differentiable in θ (its gradient has a kink only in its second derivative where λ + μg = 0).

    Parameters
    ----------
    objective : f and ∇f (p,) at θ; constraint : g(θ); constraint_gradient : ∇g (p,);
    multiplier : λ ≥ 0; penalty : μ > 0.
    """
    shifted = max(0.0, multiplier + penalty * constraint)
    value = objective.value + (shifted**2 - multiplier**2) / (2.0 * penalty)
    return SurrogateEvaluation(
        value=value,
        gradient=objective.gradient + shifted * constraint_gradient,
        self_cost=objective.self_cost,
        emp_cost=objective.emp_cost,
    )


def multiplier_update(multiplier: float, penalty: float, constraint: float) -> float:
    """The first-order multiplier update of the augmented Lagrangian: ``λ ← max(0, λ + μ g(θ))``."""
    return max(0.0, multiplier + penalty * constraint)


@dataclass
class ConstrainedRun:
    """Output of :func:`minimize_with_constraint`.

    Attributes
    ----------
    rounds : one RefineResult per multiplier round (the last one's θ is the solution).
    constraint_value : g at the solution; multiplier : λ after the last update; penalty : μ at the end.
    met : g ≤ the feasibility tolerance.
    complementary : the rounds stopped feasible and complementary (λ = 0 or |g| ≤ the tolerance), not at the
        round limit.
    stationarity : the Lagrangian's projected gradient, :func:`projected_gradient_norm` of ∇f + λ∇g at the
        solution, as a share of f's at the start.
    kkt : the KKT test held: complementary, and stationary (stationarity ≤ the optimizer's ``stationary_factor``).
    """

    rounds: list[RefineResult]
    constraint_value: float
    multiplier: float
    penalty: float
    met: bool
    complementary: bool
    stationarity: float
    kkt: bool


def projected_gradient_norm(gradient: np.ndarray, theta: np.ndarray, box: Box, scale: np.ndarray) -> float:
    """‖z − Π(z − ∇_z f)‖ at ``theta`` in box-scaled coordinates (z = D⁻¹θ, D = ``scale``, ∇_z f = D ∇f): the
    unit-step projected gradient the optimizer's stopping rules measure. ``gradient``, ``theta``, ``scale``: (p,)."""
    step = np.clip(-scale * gradient, (box.lower - theta) / scale, (box.upper - theta) / scale)
    return float(np.linalg.norm(step))


def minimize_with_constraint(
    objective: Callable[[np.ndarray], SurrogateEvaluation],
    constraint: Callable[[np.ndarray], tuple[float, np.ndarray]],
    theta0: np.ndarray,
    box: Box,
    settings: OptimizerSettings,
    rng: np.random.Generator,
    penalty: float = 10.0,
    max_rounds: int = 6,
    feasibility_tol: float = 1e-4,
    deployment_cost: Callable[[np.ndarray], float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ConstrainedRun:
    """``min f(θ) s.t. g(θ) ≤ 0`` over Θ by augmented-Lagrangian rounds (Powell–Hestenes–Rockafellar).

    Each round minimizes L_A(·; λ, μ) (:func:`augmented_lagrangian`) by :func:`optimize` to
    its stopping rule from the previous round's θ, then λ ← max(0, λ + μ g(θ)); μ grows tenfold when a round
    does not cut the violation max(g, 0) by 4. Stops when g ≤ ``feasibility_tol`` and λ = 0 or |g| ≤ the
    tolerance (feasibility and complementary slackness; stationarity is the inner stopping rule's), or after
    ``max_rounds``. The KKT test at that point also asks stationarity of the Lagrangian f + λg in Θ: its projected
    gradient (:func:`projected_gradient_norm`, λ the updated multiplier) at most ``stationary_factor`` × f's at the
    start, the optimizer's own "fallen by a stated factor"; a solution that fails it is not ``kkt``.

    Parameters
    ----------
    objective : θ -> f and ∇f; constraint : θ -> (g, ∇g (p,)); the rest as for :func:`optimize`.
    """
    if max_rounds < 1:
        raise ValueError(f"minimize_with_constraint: max_rounds must be at least 1, not {max_rounds}")
    state = {"multiplier": 0.0, "penalty": penalty}
    scale = scale_of(box, settings.scaling)
    start = box.project(np.asarray(theta0, dtype=float))
    start_gradient = projected_gradient_norm(objective(start).gradient, start, box, scale)

    def lagrangian(theta, _emp):
        g, dg = constraint(theta)
        return augmented_lagrangian(objective(theta), g, dg, state["multiplier"], state["penalty"])

    theta, violation, complementary = theta0, np.inf, False
    rounds: list[RefineResult] = []
    for r in range(max_rounds):
        res = optimize(
            lagrangian, theta, theta, box, warm_start(settings, rounds), rng, deployment_cost=deployment_cost
        )
        rounds.append(res)
        theta = res.theta
        g = float(constraint(theta)[0])
        state["multiplier"] = multiplier_update(state["multiplier"], state["penalty"], g)
        if progress is not None:
            progress(r + 1, max_rounds)
        if g <= feasibility_tol and (state["multiplier"] == 0.0 or -g <= feasibility_tol):
            complementary = True
            break
        if max(g, 0.0) > 0.25 * violation:
            state["penalty"] *= 10.0
        violation = max(g, 0.0)
    lagrangian_gradient = objective(theta).gradient + state["multiplier"] * constraint(theta)[1]
    stationarity = projected_gradient_norm(lagrangian_gradient, theta, box, scale) / max(start_gradient, 1e-300)
    kkt = complementary and stationarity <= settings.stationary_factor
    met = bool(g <= feasibility_tol)
    return ConstrainedRun(rounds, g, state["multiplier"], state["penalty"], met, complementary, stationarity, kkt)
