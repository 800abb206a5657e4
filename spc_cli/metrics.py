"""Metrics: the deployment metric V of Definition 1 and closed-loop tracking measures."""

from __future__ import annotations

import numpy as np

from .lq import QuadraticCost, lq_cost
from .surrogates import scenario_optimal_control
from .systems.base import Plant

__all__ = ["deployment_cost", "closed_loop_metrics"]


def deployment_cost(
    plant: Plant,
    A: np.ndarray,
    B: np.ndarray,
    cost: QuadraticCost,
    w_bar: np.ndarray,
    x0_deploy: np.ndarray,
    W_deploy: np.ndarray,
    controller_cost: QuadraticCost | None = None,
) -> float:
    """Eq. (deploy): ``V(θ) = mean_i J(x0_i^dep, U^*(x0_i^dep; θ); θ_true, W_i^true)``.

    ``U^*(x0; θ)`` solves the scenario problem of eq. (mpc) with the training
    scenarios (their mean residual ``W̄``) and the model (A, B) = (A(θ), B(θ));
    the true plant then runs those inputs open loop under fresh disturbances.

    Parameters
    ----------
    A, B : (n, n), (n, m) model matrices; w_bar : (T, n).
    x0_deploy : (N_dep, n); W_deploy : (N_dep, T, n).
    controller_cost : weights the controller plans with, when they differ from the task's (DiffCtrl).
    """
    U, _ = scenario_optimal_control(A, B, controller_cost or cost, w_bar, x0_deploy)
    X = plant.apply_inputs(x0_deploy, U, W_deploy)
    return float(lq_cost(X, U, cost).mean())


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
    cl_cost : mean over runs of eq. (cost_explicit) on the error x − r.
    control_effort : mean over runs of Σ_t ‖u_t‖².
    """
    E = X - R_ref
    Et = E if tracked is None else E[..., list(tracked)]
    return {
        "rmse": float(np.sqrt(np.mean(np.sum(Et**2, axis=-1)))),
        "cl_cost": float(lq_cost(E, U, cost).mean()),
        "control_effort": float(np.mean(np.sum(U**2, axis=(1, 2)))),
    }
