"""Metrics: the deployment metric V of Definition 1 and closed-loop tracking measures."""

from __future__ import annotations

import numpy as np

from .lq import QuadraticCost, lq_cost, riccati_factor, solve_affine_lq
from .model import AffineParametricModel, Plant
from .mpc import active_divergence_bound, beyond_bound
from .surrogates import (
    SurrogateEvaluation,
    gradient_through_optimal_inputs,
    planned_disturbance,
    scenario_optimal_control,
)

__all__ = ["deployment_cost", "deployment_divergence", "deployment_objective", "closed_loop_metrics"]


def deployment_cost(
    plant: Plant,
    model: AffineParametricModel,
    theta: np.ndarray,
    cost: QuadraticCost,
    w_bar: np.ndarray,
    x0_deploy: np.ndarray,
    W_deploy: np.ndarray,
    controller_cost: QuadraticCost | None = None,
) -> float:
    """Eq. (3): ``V(θ) = mean_i J(x0_i^dep, U^*(x0_i^dep; θ); θ_true, W_i^true)``.

    ``U^*(x0; θ)`` solves the scenario problem of eq. (9) with the training
    scenarios (their mean residual ``W̄``) and the model (A, B) = (A(θ), B(θ)), planning with
    the model's planning disturbance ``W̄ + d(θ)`` (its reference propagation term where it tracks a
    reference), as the ceiling's :func:`deployment_objective` does; the true plant then runs those
    inputs open loop under fresh disturbances.

    Parameters
    ----------
    model, theta : the parametric model and its (p,) parameters; w_bar : (T, n).
    x0_deploy : (N_dep, n); W_deploy : (N_dep, T, n).
    controller_cost : weights the controller plans with, when they differ from the task's (DiffCtrl).

    Returns +inf when the plant diverges under those inputs: a run's state is not finite or (inside evaluate's
    :func:`~spc_cli.mpc.watching_divergence`) leaves its bound. :func:`deployment_divergence` tells which runs.
    """
    A, B = model.matrices(theta)
    U, _ = scenario_optimal_control(A, B, controller_cost or cost, planned_disturbance(model, A, B, w_bar), x0_deploy)
    X = plant.apply_inputs(x0_deploy, U, W_deploy)
    if deployment_divergence(X).any():
        return float("inf")
    return float(lq_cost(X, U, cost).mean())


def deployment_divergence(X: np.ndarray) -> np.ndarray:
    """Which deployment runs X (N, T+1, n) diverged: (N,) bool, a state not finite or beyond the active bound."""
    return beyond_bound(X, active_divergence_bound())


def deployment_objective(
    model: AffineParametricModel,
    theta: np.ndarray,
    plant,
    cost: QuadraticCost,
    w_bar: np.ndarray,
    x0_deploy: np.ndarray,
    W_deploy: np.ndarray,
) -> SurrogateEvaluation:
    """V(θ) of eq. (3) with its exact gradient: the objective of the ``ceiling`` reference.

    ``∇V = mean_i (DU_i^*)ᵀ λ_i`` with ``λ_i = ∂J_true/∂U`` from the true plant's adjoint
    (``plant.cost_and_input_gradient``) and ``DU^*`` by eq. (16) as an adjoint, as in the
    surrogates' evaluation term: ``v_i = H_UU⁻¹ λ_i`` by one LQ solve, then the directional
    derivative of ``∇_U J · v`` in θ. It needs the truth; only the reference uses it.

    Parameters
    ----------
    plant : has ``cost_and_input_gradient(x0, U, W, cost) -> (J (N,), ∂J/∂U (N, T, m))``.
    w_bar : (T, n) the training W̄ U^*(θ) plans with; x0_deploy : (N, n); W_deploy : (N, T, n).
    """
    A, B = model.matrices(theta)
    T = w_bar.shape[0]
    factor = riccati_factor(A, B, cost, T)
    U, X = solve_affine_lq(factor, x0_deploy, w=planned_disturbance(model, A, B, w_bar))
    J, lam = plant.cost_and_input_gradient(x0_deploy, U, W_deploy, cost)
    gradient = gradient_through_optimal_inputs(model, A, factor, U, X, lam, cost)
    value = float(J.mean())
    return SurrogateEvaluation(value=value, gradient=gradient, self_cost=value)


def closed_loop_metrics(
    X: np.ndarray, U: np.ndarray, R_ref: np.ndarray, cost: QuadraticCost, tracked: tuple[int, ...] | None = None
) -> dict[str, float]:
    """Metrics of closed-loop runs, averaged over runs.

    Parameters
    ----------
    X : (runs, T+1, n) states; U : (runs, T, m) inputs in model coordinates; R_ref : (runs, T+1, n)
    reference states; tracked : state components entering the RMSE (all when None).

    Returns
    -------
    rmse : sqrt of the mean over runs and steps of ‖x_t − r_t‖² over the tracked components
        (for the quadrotor: the Euclidean position error).
    cl_cost : mean over runs of eq. (2) on the error x − r.
    control_effort : mean over runs of Σ_t ‖u_t‖².
    """
    E = X - R_ref
    Et = E if tracked is None else E[..., list(tracked)]
    return {
        "rmse": float(np.sqrt(np.mean(np.sum(Et**2, axis=-1)))),
        "cl_cost": float(lq_cost(E, U, cost).mean()),
        "control_effort": float(np.mean(np.sum(U**2, axis=(1, 2)))),
    }
