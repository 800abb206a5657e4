"""Section IV made executable: the checks of Theorem 5, Proposition 6 and Theorem 8 along a refine path."""

from __future__ import annotations

import numpy as np

from .optim.rules import STEP_RULES

__all__ = ["gradient_mapping_bound", "diagnosis", "path_diagnostics"]


def gradient_mapping_bound(
    loss: np.ndarray, gradient_mapping_norm: np.ndarray, step_size: float, rule: str = "lipschitz", sigma: float = 0.0
):
    """Theorem 5 along the path, with L̃_best (the best iterate) standing in for L̃*.

    For k = 1..K, against ``min_{j<k} ‖G(θ^(j))‖²`` (G the gradient mapping of the step taken):

    The form is the rule's (:meth:`spc_cli.optim.rules.StepRule.bound`): a constant step η (``lipschitz``,
    ``fixed``), ``2 (L̃(θ0) − L̃_best) / (η k)``; ``armijo``, ``(L̃(θ0) − L̃_best) / (σ α_min k)``; ``adam`` and
    ``lbfgs`` have no bound of this form (NaN).

    Parameters
    ----------
    loss, gradient_mapping_norm : (K+1,) trace columns.
    step_size : η, or α_min for armijo.

    Returns
    -------
    bound : (K+1,) with NaN at k = 0; min_gm_sq : (K+1,) running min of ‖G‖² over j < k.
    """
    K = loss.size - 1
    bound = STEP_RULES[rule].bound(loss, step_size, sigma)
    bound[0] = np.nan
    min_gm_sq = np.full(K + 1, np.nan)
    running = np.fmin.accumulate(gradient_mapping_norm**2)
    min_gm_sq[1:] = running[:-1]
    return bound, min_gm_sq


def diagnosis(stop_reason: str, still_falling: bool, at_bound_fraction: float, displacement_box: float) -> str:
    """One line on where a refine path ended: stationary inside Θ, at the box, or still falling at the limit."""
    where = "inside Θ" if at_bound_fraction == 0 else f"at the box ({at_bound_fraction:.0%} of coordinates at a bound)"
    text = {
        "converged": f"converged (projected gradient at its tolerance) {where}",
        "stationary": f"stationary (no further decrease, projected gradient fallen) {where}",
        "unbounded": f"unbounded below (no minimum in Θ) {where}",
        "stalled": f"stalled (no relative decrease over the window, projected gradient not fallen) {where}",
        "no-decrease": f"no trial step decreased the objective, projected gradient not fallen, {where}",
        "evaluation-limit": f"stopped at its evaluation limit, {where}",
    }.get(stop_reason)
    if text is None and "failed" in stop_reason:  # an on-policy run whose flights least squares could not use
        text = f"ended early ({stop_reason.split('; ', 1)[-1]}), {where}"
    elif text is None and "rounds:" in stop_reason:
        text = f"{stop_reason}, {where}"
    if text is None:
        text = (
            f"still falling at the iteration limit, {where}"
            if still_falling
            else f"flat at the iteration limit, {where}"
        )
    return f"{text}; ‖Δz‖∞ = {displacement_box:.3g} box half-widths"


def path_diagnostics(
    trace: dict[str, np.ndarray],
    thetas: np.ndarray,
    step_size: float,
    lipschitz_estimate: float,
    fixed_surrogate: bool,
    rule: str = "lipschitz",
    sigma: float = 0.0,
    stop_reason: str = "iteration-limit",
    bound: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, float | bool | str | None]:
    """Scalar diagnostics of one refine path.

    Parameters
    ----------
    trace : the refine trace (columns loss, gradient_mapping_norm, deployment_cost, bias, ...).
    thetas : (K+1, p) iterates.
    step_size : η.
    lipschitz_estimate : L̂_∇ used for η (NaN if η was given).
    fixed_surrogate : False for U-SPC and the on-policy methods, whose loss changes at each θ_emp
        or data update (Theorem 5 and 2 do not cover them; the numbers are reported but marked).
    rule, sigma : the step rule and Armijo's σ (the form of Theorem 5's bound).
    stop_reason : why the optimizer stopped.
    bound : Theorem 5's bound along the path and min ‖G‖² up to each row (:func:`gradient_mapping_bound` of this
        trace, step size, rule and σ), where the caller has it; else computed here.

    Returns
    -------
    dict with: theorem1_bound_holds, max_path_lipschitz, eta_times_path_lipschitz,
    surrogate_decrease, surrogate_still_falling, boundary_fraction_final,
    deployment_cost_initial/final, deployment_cost_fell, bias_lipschitz_empirical,
    transfer_condition_holds, theta_displacement, covered_by_theory.
    """
    loss = trace["loss"]
    K = loss.size - 1
    if bound is None:
        bound = gradient_mapping_bound(loss, trace["gradient_mapping_norm"], step_size, rule, sigma)
    along_path, min_gm_sq = bound
    step_rule = STEP_RULES[rule]
    if not step_rule.has_bound or K == 0:
        holds = None if not step_rule.has_bound else True
    else:
        holds = bool(np.all(min_gm_sq[1:] <= along_path[1:] * (1 + 1e-9) + 1e-12))
    path_lip = (
        float(np.nanmax(trace["local_lipschitz"]))
        if K > 0 and np.any(np.isfinite(trace["local_lipschitz"]))
        else float("nan")
    )
    tail = max(1, K // 10)
    scale = max(abs(loss[0]), 1e-12)
    still_falling = bool(K > 0 and (loss[K - tail] - loss[K]) / scale > 1e-6)
    displacement = np.linalg.norm(thetas - thetas[0], axis=1)
    at_bound = float(trace["on_boundary_fraction"][K])
    box_units = float(trace["displacement_box"][K]) if "displacement_box" in trace else float("nan")
    out: dict[str, float | bool | str | None] = {
        "rule": rule,
        "stop_reason": stop_reason,
        "iterations": K,
        "evaluations": float(trace["evaluations"][K]) if "evaluations" in trace else float("nan"),
        "displacement_box_final": box_units,
        "diagnosis": diagnosis(stop_reason, still_falling, at_bound, box_units),
        "covered_by_theory": fixed_surrogate,
        "step_size": step_size,
        "lipschitz_estimate": lipschitz_estimate,
        "max_path_lipschitz": path_lip,
        # η·L_path: a constant step against the secants met on the path (Armijo's α is in z and varies: no such product)
        "eta_times_path_lipschitz": step_size * path_lip if step_rule.constant_step else float("nan"),
        "theorem1_bound_holds": holds,
        "surrogate_initial": float(loss[0]),
        "surrogate_final": float(loss[K]),
        "surrogate_decrease": float(loss[0] - loss[K]),
        "surrogate_still_falling": still_falling,
        "boundary_fraction_final": float(trace["on_boundary_fraction"][K]),
        "theta_displacement": float(displacement[K]),
    }
    out.update(_traced_transfer_condition(trace, displacement))
    return out


def _traced_transfer_condition(trace: dict, displacement: np.ndarray) -> dict:
    """:func:`_transfer_condition` over the rows where V was recorded (every row, or every k-th and the last: NaN
    between), when the first and the last are among them and V is finite there; else nothing (no V)."""
    V = trace.get("deployment_cost")
    if V is None:
        return {}
    traced = ~np.isnan(V)
    if not (traced[0] and traced[-1] and np.all(np.isfinite(V[traced]))):
        return {}
    return _transfer_condition(V[traced], trace["bias"][traced], trace["loss"][traced], displacement[traced])


def _transfer_condition(V: np.ndarray, B: np.ndarray, loss: np.ndarray, displacement: np.ndarray) -> dict:
    """V along the path and Theorem 8's transfer condition: the surrogate's decrease beats L_B ‖θ_K − θ_0‖, L_B the
    bias's Lipschitz constant measured a posteriori on this very path (Assumption 7 needs it on all of Θ), at the
    rows where V was recorded (all of them, or every k-th and the last: then L_B is measured on fewer points).
    V, B (the bias V − L̃), loss, displacement: (R,), the recorded rows, the first and the last among them."""
    K = loss.size - 1
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.abs(B[1:] - B[0]) / displacement[1:]
    ratios = ratios[np.isfinite(ratios)]
    L_B = float(ratios.max()) if ratios.size else 0.0
    return {
        "deployment_cost_initial": float(V[0]),
        "deployment_cost_final": float(V[K]),
        "deployment_cost_fell": bool(V[K] < V[0]),
        "bias_initial": float(B[0]),
        "bias_final": float(B[K]),
        "bias_lipschitz_empirical": L_B,
        "transfer_condition_holds": bool(loss[0] - loss[K] > L_B * displacement[K]),
    }
