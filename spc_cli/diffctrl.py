"""DiffCtrl baseline: differentiable MPC in the sense of Amos et al. (2018).

The controller is the box-constrained finite-horizon LQ-MPC with learnable
dynamics θ and learnable diagonal weights (log scale). Its loss back-propagates
a fixed task cost through the optimization layer:

.. math:: \\mathcal L(θ, q, r) = \\frac{1}{S} \\sum_s J_{task}\\bigl(x_{0,s}, U_s^*(θ, q, r); θ_{TPC}, W_s\\bigr),

where each window s is a stretch of a training trajectory (its recorded
initial state and recorded residuals W_s), ``U_s^*`` is the controller's QP
solution from that state, and the plan is scored under the identified model
θ_TPC driven by the window's own residuals with the task weights: the same
data SPC uses, and no more.

Gradients are exact: implicit differentiation of the QP's KKT conditions at
the solution, with the active input bounds held (strict complementarity
assumed): ``dU_free = −H_ff⁻¹ ∂_p(∇_U J)_free``, ``dU_active = 0``, applied as
an adjoint ``v = [H_ff⁻¹ ∂L/∂U_free; 0]`` and a directional derivative of
``∇_U J · v`` in (θ, q, r).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .box_qp import solve_box_qp
from .errors import NumericalError, ShapeError
from .lq import (
    QuadraticCost,
    costate,
    dense_lq_matrices,
    input_gradient_sensitivity,
    lq_cost,
    riccati_factor,
    rollout,
    solve_affine_lq,
)
from .model import AffineParametricModel
from .surrogates import SurrogateEvaluation

__all__ = ["concatenate_windows", "DiffCtrlWindows", "controller_cost", "box_qp_solution", "diffctrl_loss"]


@dataclass(frozen=True)
class DiffCtrlWindows:
    """Training windows of the DiffCtrl loss.

    Attributes
    ----------
    x0 : (S, n) recorded states where each window starts.
    W : (S, N, n) the recorded residuals over the window (what the world adds).
    preview : (S, N, n) disturbance preview each window's controller plans with, or None.
    lower, upper : (S, N, m) input bounds of each window's QP, or None (unconstrained).
    start : (S,) the reference step where each window starts (tracking models: the model's
        reference propagation term d_t(θ) is taken from there), or None.
    """

    x0: np.ndarray
    W: np.ndarray
    preview: np.ndarray | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    start: np.ndarray | None = None

    @property
    def horizon(self) -> int:
        return self.W.shape[1]


def controller_cost(log_q: np.ndarray, log_r: np.ndarray, P: np.ndarray) -> QuadraticCost:
    """Diagonal Q = diag(exp log_q), R = diag(exp log_r) with the fixed terminal weight P."""
    return QuadraticCost(np.diag(np.exp(log_q)), np.diag(np.exp(log_r)), P)


def box_qp_solution(
    A: np.ndarray,
    B: np.ndarray,
    cost: QuadraticCost,
    x0: np.ndarray,
    w: np.ndarray | None,
    lower: np.ndarray | None,
    upper: np.ndarray | None,
    dense=None,
    mpc=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution of one box-constrained LQ-MPC QP and its active set.

    The cascade of :func:`spc_cli.box_qp.solve_box_qp` (the MPC's too) from the unconstrained Riccati plan:
    that plan when it is feasible (it is then the optimum); otherwise the primal-dual active-set method from
    the bounds that plan violates; only if it does not settle does Clarabel find the active set, which the
    same method then polishes to the exact KKT point (a KKT sign check on the multipliers). Either way the
    answer is the QP's unique optimum, to rounding.
    ``dense`` (:func:`~spc_cli.lq.dense_lq_matrices`) and ``mpc`` (a bounded
    :class:`~spc_cli.mpc.LinearMPC` of the same A, B, cost and horizon) may be passed in
    when many windows share them; the solver's data are updated per window, not rebuilt.

    Parameters
    ----------
    A : (n, n), B : (n, m); cost : the controller's weights; x0 : (n,); w : (N, n) the planned disturbance or
    None; lower, upper : (N, m) or both None.

    Returns
    -------
    U : (N, m); active : (N, m) bool.

    Raises
    ------
    ShapeError for one bound without the other or no horizon; NumericalError when no exact KKT point is found.
    """
    if w is not None:
        N = w.shape[0]
    elif lower is not None:
        N = lower.shape[0]
    else:
        raise ShapeError("box_qp_solution: the horizon comes from w or the bounds; both are None")
    if (lower is None) != (upper is None):
        raise ShapeError("box_qp_solution: give both bounds (lower and upper) or neither; one is None")
    m = B.shape[1]
    factor = riccati_factor(A, B, cost, N)
    U, _ = solve_affine_lq(factor, x0[None, :], w=w)

    def objective() -> tuple[np.ndarray, np.ndarray]:
        H, Gx, Phi, Ew, Qbar = dense if dense is not None else dense_lq_matrices(A, B, cost, N)
        free_state = Phi @ x0 + (Ew @ w.ravel() if w is not None else 0.0)
        return H, 2.0 * Gx.T @ (Qbar @ free_state)  # matrix-vector products only

    def clarabel():
        from .mpc import LinearMPC

        return (mpc if mpc is not None else LinearMPC(A, B, cost, N, with_bounds=True)).solve(x0, w, lower, upper)

    lo = None if lower is None else lower.ravel()
    hi = None if upper is None else upper.ravel()
    result = solve_box_qp(U[0].ravel(), lo, hi, objective, clarabel, polish=True)
    if not result.exact:
        raise NumericalError(
            "DiffCtrl: no exact KKT point found for a box-constrained QP (active-set loop did not settle)"
        )
    return result.u.reshape(N, m), (result.at_lo | result.at_hi).reshape(N, m)


def diffctrl_loss(
    model: AffineParametricModel,
    params: np.ndarray,
    theta_world: np.ndarray,
    task_cost: QuadraticCost,
    windows: DiffCtrlWindows,
) -> SurrogateEvaluation:
    """DiffCtrl loss and its exact gradient in ``params = [θ (p), log q (n), log r (m)]``.

    Parameters
    ----------
    model : parametric model of the controller's dynamics.
    params : (p + n + m,).
    theta_world : (p,) θ_TPC, the model that scores the plans together with the recorded residuals.
    task_cost : the fixed task weights (also supplies the controller's terminal weight P).
    windows : training windows.
    """
    p, n, m = model.n_params, model.state_dim, model.input_dim
    theta, log_q, log_r = params[:p], params[p : p + n], params[p + n :]
    A, B = model.matrices(theta)
    ctrl = controller_cost(log_q, log_r, task_cost.P)
    S, N = windows.x0.shape[0], windows.horizon
    propagation, start = model.propagation, windows.start
    if propagation is not None and start is None:
        raise ShapeError("DiffCtrl: a tracking model needs each window's start step on the reference")
    drift = None if propagation is None or start is None else propagation.terms(A, B, N, start)
    w = _plus(windows.preview, drift)  # what the controller plans with
    # controller solutions: batched Riccati where feasible, polished QP elsewhere
    factor = riccati_factor(A, B, ctrl, N)
    U, X = solve_affine_lq(factor, windows.x0, w=w)
    active = np.zeros(U.shape, dtype=bool)
    dense, mpc = None, None  # the dense matrices: built at the first window that needs them, shared by the others
    lower, upper = windows.lower, windows.upper
    if lower is not None and upper is not None:
        for s in range(S):
            if np.all(U[s] >= lower[s]) and np.all(U[s] <= upper[s]):
                continue
            dense = dense or dense_lq_matrices(A, B, ctrl, N)
            ws = None if w is None else w[s]
            lo, hi = lower[s], upper[s]
            U[s], active[s] = box_qp_solution(A, B, ctrl, windows.x0[s], ws, lo, hi, dense, mpc)
        X = rollout(A, B, windows.x0, U, w)
    # task loss under the world model with each window's recorded residuals
    Aw, Bw = model.matrices(theta_world)
    world_drift = None if propagation is None or start is None else propagation.terms(Aw, Bw, N, start)
    Xw = rollout(Aw, Bw, windows.x0, U, _plus(windows.W, world_drift))
    value = float(lq_cost(Xw, U, task_cost).mean())
    mu = costate(Aw, Xw, task_cost)
    lam = (2.0 * U @ task_cost.R + mu[:, 1:] @ Bw) / S  # ∂L/∂U_s
    # adjoint v_s = [H_ff⁻¹ λ_f; 0]
    if not active.any():
        V, Xi = solve_affine_lq(factor, np.zeros_like(windows.x0), r=-0.5 * lam)
    else:
        V, _ = solve_affine_lq(factor, np.zeros_like(windows.x0), r=-0.5 * lam)
        H = (dense or dense_lq_matrices(A, B, ctrl, N))[0]
        for window in np.flatnonzero(active.reshape(S, -1).any(axis=1)):
            f = ~active[window].ravel()
            v = np.zeros(N * m)
            v[f] = scipy.linalg.solve(H[np.ix_(f, f)], lam[window].ravel()[f], assume_a="pos")
            V[window] = v.reshape(N, m)
        Xi = rollout(A, B, np.zeros_like(windows.x0), V, None)
    # φ = Σ_s ∇_U J_ctrl(U_s; θ, q, r) · v_s at fixed (U, v); dL/dparams = −∇φ
    dA, dB, beta = input_gradient_sensitivity(A, X, U, Xi, V, ctrl)
    grad_theta = model.chain_gradient(dA, dB)
    if drift is not None:  # φ also depends on θ through the planned d(θ); its sensitivity is β
        grad_theta = grad_theta + model.chain_drift(beta[:, 1:], start)
    dQ = 2.0 * np.einsum("sti,sti->i", X[:, 1:-1], Xi[:, 1:-1])  # stage weights act on x_1..x_{N-1}
    dR = 2.0 * np.einsum("sti,sti->i", U, V)
    grad = -np.concatenate([grad_theta, dQ * np.exp(log_q), dR * np.exp(log_r)])
    return SurrogateEvaluation(value=value, gradient=grad, self_cost=value)


def _plus(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    """a + b where either may be None (no disturbance)."""
    if a is None:
        return b
    return a if b is None else a + b


def concatenate_windows(first: DiffCtrlWindows, second: DiffCtrlWindows) -> DiffCtrlWindows:
    """The windows of both sets (same horizon and fields), first's then second's."""
    if first.horizon != second.horizon:
        raise ShapeError(f"DiffCtrl windows of horizons {first.horizon} and {second.horizon} cannot be pooled")

    def join(a, b):
        if (a is None) != (b is None):
            raise ShapeError("DiffCtrl windows with and without a field cannot be pooled")
        return None if a is None else np.concatenate([a, b])

    return DiffCtrlWindows(
        x0=np.concatenate([first.x0, second.x0]),
        W=np.concatenate([first.W, second.W]),
        preview=join(first.preview, second.preview),
        lower=join(first.lower, second.lower),
        upper=join(first.upper, second.upper),
        start=join(first.start, second.start),
    )
