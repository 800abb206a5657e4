"""Section IV made executable: the checks of Theorem 1, Proposition 2 and Theorem 2 along a refine path."""

from __future__ import annotations

import numpy as np

__all__ = ["gradient_mapping_bound", "path_diagnostics"]


def gradient_mapping_bound(loss: np.ndarray, gradient_mapping_norm: np.ndarray, step_size: float):
    """Theorem 1 along the path, with L̃_best (the best iterate) standing in for L̃*.

    For k = 1..K: ``bound_k = 2 (L̃(θ0) − L̃_best) / (η k)`` and
    ``min_{j<k} ‖G_η(θ^(j))‖²``. The telescoped proof bounds the latter by
    ``2 (L̃(θ0) − L̃(θ^(k))) / (η k)`` ≤ the bound with L̃_best, so the check is
    valid whenever η ≤ 1/L_∇, and a violation shows that η exceeded 1/L_∇.

    Parameters
    ----------
    loss, gradient_mapping_norm : (K+1,) trace columns.

    Returns
    -------
    bound : (K+1,) with NaN at k = 0; min_gm_sq : (K+1,) running min of ‖G‖² over j < k.
    """
    K = loss.size - 1
    best = float(np.nanmin(loss))
    k = np.arange(K + 1, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = 2.0 * (loss[0] - best) / (step_size * k)
    bound[0] = np.nan
    min_gm_sq = np.full(K + 1, np.nan)
    running = np.minimum.accumulate(gradient_mapping_norm**2)
    min_gm_sq[1:] = running[:-1]
    return bound, min_gm_sq


def path_diagnostics(
    trace: dict[str, np.ndarray],
    thetas: np.ndarray,
    step_size: float,
    lipschitz_estimate: float,
    fixed_surrogate: bool,
) -> dict[str, float | bool | None]:
    """Scalar diagnostics of one refine path.

    Parameters
    ----------
    trace : the refine trace (columns loss, gradient_mapping_norm, deployment_cost, bias, ...).
    thetas : (K+1, p) iterates.
    step_size : η.
    lipschitz_estimate : L̂_∇ used for η (NaN if η was given).
    fixed_surrogate : False for U-SPC, whose loss changes definition at each θ_emp update
        (Theorem 1 and 2 do not cover it; the numbers are reported but marked).

    Returns
    -------
    dict with: theorem1_bound_holds, max_path_lipschitz, eta_times_path_lipschitz,
    surrogate_decrease, surrogate_still_falling, boundary_fraction_final,
    deployment_cost_initial/final, deployment_cost_fell, bias_lipschitz_empirical,
    transfer_condition_holds, theta_displacement, covered_by_theory.
    """
    loss = trace["loss"]
    K = loss.size - 1
    bound, min_gm_sq = gradient_mapping_bound(loss, trace["gradient_mapping_norm"], step_size)
    holds = bool(np.all(min_gm_sq[1:] <= bound[1:] * (1 + 1e-9) + 1e-12)) if K > 0 else True
    path_lip = (
        float(np.nanmax(trace["local_lipschitz"]))
        if K > 0 and np.any(np.isfinite(trace["local_lipschitz"]))
        else float("nan")
    )
    tail = max(1, K // 10)
    scale = max(abs(loss[0]), 1e-12)
    still_falling = bool(K > 0 and (loss[K - tail] - loss[K]) / scale > 1e-6)
    displacement = np.linalg.norm(thetas - thetas[0], axis=1)
    out: dict[str, float | bool | None] = {
        "covered_by_theory": fixed_surrogate,
        "step_size": step_size,
        "lipschitz_estimate": lipschitz_estimate,
        "max_path_lipschitz": path_lip,
        "eta_times_path_lipschitz": step_size * path_lip,
        "theorem1_bound_holds": holds,
        "surrogate_initial": float(loss[0]),
        "surrogate_final": float(loss[K]),
        "surrogate_decrease": float(loss[0] - loss[K]),
        "surrogate_still_falling": still_falling,
        "boundary_fraction_final": float(trace["on_boundary_fraction"][K]),
        "theta_displacement": float(displacement[K]),
    }
    V = trace.get("deployment_cost")
    if V is not None and np.all(np.isfinite(V)):
        B = trace["bias"]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.abs(B[1:] - B[0]) / displacement[1:]
        ratios = ratios[np.isfinite(ratios)]
        L_B = float(ratios.max()) if ratios.size else 0.0
        out.update(
            deployment_cost_initial=float(V[0]),
            deployment_cost_final=float(V[K]),
            deployment_cost_fell=bool(V[K] < V[0]),
            bias_initial=float(B[0]),
            bias_final=float(B[K]),
            # a posteriori: L_B measured on this very path (Assumption 3 needs it on all of Θ)
            bias_lipschitz_empirical=L_B,
            transfer_condition_holds=bool(loss[0] - loss[K] > L_B * displacement[K]),
        )
    return out
