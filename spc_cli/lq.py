"""Finite-horizon linear-quadratic control: Riccati solves, rollouts, costs, adjoints.

Everything here is batched over scenarios: arrays with a leading axis ``N``.
The dynamics are ``x_{t+1} = A x_t + B u_t + w_t`` and the cost is eq.
(cost_explicit) of the paper,

.. math::  J(x_0, U; \\theta, W) = \\sum_{t=0}^{T-1} (x_t^T Q x_t + u_t^T R u_t) + x_T^T P x_T.

No dense ``(mT x mT)`` system is ever formed: the scenario-optimal control and
every linear solve with the Hessian ``H_UU`` go through one Riccati recursion,
``O(T (n+m)^3)``, shared by all scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import NumericalError, ShapeError

__all__ = [
    "QuadraticCost",
    "RiccatiFactor",
    "riccati_factor",
    "solve_affine_lq",
    "rollout",
    "costate",
    "lq_cost",
    "cost_gradient_wrt_dynamics",
    "input_gradient_sensitivity",
    "dense_lq_matrices",
]


@dataclass(frozen=True)
class QuadraticCost:
    """Stage and terminal weights of eq. (cost_explicit).

    Attributes
    ----------
    Q : (n, n) state weight, symmetric positive semidefinite.
    R : (m, m) input weight, symmetric positive definite.
    P : (n, n) terminal weight, symmetric positive semidefinite.
    """

    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray


@dataclass(frozen=True)
class RiccatiFactor:
    """Backward Riccati recursion of one finite-horizon LQ problem.

    Attributes
    ----------
    S : (T+1, n, n) value-function Hessians, ``S[T] = P``.
    K : (T, m, n) feedback gains, ``u_t = -K_t x_t - k_t``.
    G_inv : (T, m, m) inverses of ``G_t = R + B^T S_{t+1} B`` (m×m, positive definite; formed once
        from a Cholesky factor so the many batched affine solves are plain matrix products).
    A, B : the dynamics the factor was computed for.
    """

    S: np.ndarray
    K: np.ndarray
    G_inv: np.ndarray
    A: np.ndarray
    B: np.ndarray

    @property
    def horizon(self) -> int:
        return self.K.shape[0]


def riccati_factor(A: np.ndarray, B: np.ndarray, cost: QuadraticCost, horizon: int) -> RiccatiFactor:
    """Factor the finite-horizon LQ problem once; all scenarios reuse it.

    Parameters
    ----------
    A : (n, n), B : (n, m) dynamics.
    cost : weights Q (n, n), R (m, m), P (n, n).
    horizon : T, number of inputs.

    Returns
    -------
    RiccatiFactor with S (T+1, n, n) and K (T, m, n).
    """
    n, m = B.shape
    if A.shape != (n, n):
        raise ShapeError(f"A must be ({n}, {n}) to match B {B.shape}, got {A.shape}")
    S = np.empty((horizon + 1, n, n))
    K = np.empty((horizon, m, n))
    G_inv = np.empty((horizon, m, m))
    S[horizon] = cost.P
    for t in range(horizon - 1, -1, -1):
        SB = S[t + 1] @ B
        G = cost.R + B.T @ SB
        try:
            L_inv = np.linalg.inv(np.linalg.cholesky(G))  # numpy's small-matrix path: less call overhead
        except np.linalg.LinAlgError as exc:
            raise NumericalError(f"Riccati step t={t}: R + B'SB is not positive definite") from exc
        G_inv[t] = L_inv.T @ L_inv
        K[t] = G_inv[t] @ (SB.T @ A)
        St = cost.Q + A.T @ S[t + 1] @ (A - B @ K[t])
        S[t] = 0.5 * (St + St.T)
    if not np.all(np.isfinite(S)):
        raise NumericalError("Riccati recursion produced non-finite values")
    return RiccatiFactor(S=S, K=K, G_inv=G_inv, A=A, B=B)


def solve_affine_lq(
    factor: RiccatiFactor,
    x0: np.ndarray,
    w: np.ndarray | None = None,
    r: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimize the LQ cost with an affine disturbance and a linear input term.

    Solves, for every scenario ``i`` in the batch,

    .. math:: \\min_U \\sum_t (x_t^T Q x_t + u_t^T R u_t + 2 r_t^T u_t) + x_T^T P x_T,
              \\quad x_{t+1} = A x_t + B u_t + w_t,

    which is eq. (mpc) when ``w`` is the mean residual sequence ``W̄`` and
    ``r = 0`` (see :func:`spc_cli.surrogates.scenario_objective`), and the
    adjoint solve ``H_UU v = λ`` when ``x0 = 0, w = 0, r = -λ/2``.

    Parameters
    ----------
    factor : Riccati factor of (A, B, Q, R, P, T).
    x0 : (N, n) initial states.
    w : (T, n) shared or (N, T, n) per-scenario disturbance; None means zero.
    r : (N, T, m) linear input weights; None means zero.

    Returns
    -------
    U : (N, T, m) optimal inputs.
    X : (N, T+1, n) the states they produce under (A, B, w).
    """
    A, B, S, K = factor.A, factor.B, factor.S, factor.K
    T = factor.horizon
    n, m = B.shape
    x0 = np.atleast_2d(x0)
    N = x0.shape[0]
    if w is None:
        w = np.zeros((T, n))
    if w.shape[-2:] != (T, n):
        raise ShapeError(f"disturbance must be (T={T}, n={n}) or (N, T, n), got {w.shape}")
    if r is not None and r.shape != (N, T, m):
        raise ShapeError(f"linear input term must be (N={N}, T={T}, m={m}), got {r.shape}")
    batched_w = w.ndim == 3
    # backward pass for the affine terms: s_t (N or 1, n), k_t (N or 1, m)
    width = N if (batched_w or r is not None) else 1
    s_next = np.zeros((width, n))
    k = np.empty((T, width, m))
    for t in range(T - 1, -1, -1):
        wt = w[:, t, :] if batched_w else w[t][None, :]
        Sw_s = wt @ S[t + 1] + s_next  # S symmetric: (S w)^T = w^T S
        rhs = Sw_s @ B
        if r is not None:
            rhs = rhs + r[:, t, :]
        k[t] = rhs @ factor.G_inv[t]  # G_inv symmetric
        s_next = (Sw_s - k[t] @ (S[t + 1] @ B).T) @ A
    # forward pass
    X = np.empty((N, T + 1, n))
    U = np.empty((N, T, m))
    X[:, 0] = x0
    for t in range(T):
        U[:, t] = -X[:, t] @ K[t].T - k[t]
        wt = w[:, t, :] if batched_w else w[t][None, :]
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + wt
    return U, X


def rollout(A: np.ndarray, B: np.ndarray, x0: np.ndarray, U: np.ndarray, W: np.ndarray | None = None) -> np.ndarray:
    """Open-loop rollout of eq. (dynamics) for a batch.

    Parameters
    ----------
    A : (n, n), B : (n, m).
    x0 : (N, n).
    U : (N, T, m) or (T, m).
    W : (N, T, n), (T, n) or None.

    Returns
    -------
    X : (N, T+1, n).
    """
    x0 = np.atleast_2d(x0)
    N, n = x0.shape
    if U.ndim == 2:
        U = np.broadcast_to(U, (N,) + U.shape)
    T = U.shape[1]
    X = np.empty((N, T + 1, n))
    X[:, 0] = x0
    for t in range(T):
        nxt = X[:, t] @ A.T + U[:, t] @ B.T
        if W is not None:
            nxt += W[..., t, :]
        X[:, t + 1] = nxt
    return X


def lq_cost(X: np.ndarray, U: np.ndarray, cost: QuadraticCost) -> np.ndarray:
    """Eq. (cost_explicit) per scenario.

    Parameters
    ----------
    X : (N, T+1, n), U : (N, T, m).

    Returns
    -------
    (N,) costs.
    """
    stage_x = np.sum((X[:, :-1] @ cost.Q) * X[:, :-1], axis=(1, 2))
    stage_u = np.sum((U @ cost.R) * U, axis=(1, 2))
    terminal = np.sum((X[:, -1] @ cost.P) * X[:, -1], axis=1)
    return stage_x + stage_u + terminal


def costate(A: np.ndarray, X: np.ndarray, cost: QuadraticCost) -> np.ndarray:
    """Adjoint ``μ_t = ∂J/∂x_t`` (total) of eq. (cost_explicit) for fixed inputs.

    ``μ_T = 2 P x_T``, ``μ_t = 2 Q x_t + A^T μ_{t+1}``.

    Parameters
    ----------
    A : (n, n); X : (N, T+1, n).

    Returns
    -------
    mu : (N, T+1, n).
    """
    T = X.shape[1] - 1
    mu = np.empty_like(X)
    mu[:, T] = 2.0 * X[:, T] @ cost.P
    for t in range(T - 1, -1, -1):
        mu[:, t] = 2.0 * X[:, t] @ cost.Q + mu[:, t + 1] @ A
    return mu


def cost_gradient_wrt_dynamics(
    A: np.ndarray, X: np.ndarray, U: np.ndarray, cost: QuadraticCost
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradient of the summed cost ``Σ_i J(x0_i, U_i; A, B, W_i)`` for fixed inputs.

    Parameters
    ----------
    A : (n, n); X : (N, T+1, n) rollout under (A, B, W); U : (N, T, m).

    Returns
    -------
    dA : (n, n), dB : (n, m) gradients of the sum over scenarios.
    mu : (N, T+1, n) costate; ``∂J/∂u_t = 2 R u_t + B^T μ_{t+1}``.
    """
    mu = costate(A, X, cost)
    dA = np.tensordot(mu[:, 1:], X[:, :-1], axes=([0, 1], [0, 1]))
    dB = np.tensordot(mu[:, 1:], U, axes=([0, 1], [0, 1]))
    return dA, dB, mu


def input_gradient_sensitivity(
    A: np.ndarray, X: np.ndarray, U: np.ndarray, Xi: np.ndarray, V: np.ndarray, cost: QuadraticCost
) -> tuple[np.ndarray, np.ndarray]:
    """Gradient in (A, B) of ``φ = Σ_i ∇_U J(x0_i, U_i; A, B, W) · v_i`` at fixed inputs U and directions V.

    This is ``(∇²_{θU} J) v`` of eq. (DUstar) as an adjoint: with ξ the rollout of v (ξ_0 = 0),
    ``φ = 2 Σ_t (x_tᵀQ ξ_t + u_tᵀR v_t) + 2 x_Tᵀ P ξ_T``, and the two costates of x and ξ give

    ``∂φ/∂A = Σ_t (α_{t+1} ξ_tᵀ + β_{t+1} x_tᵀ)``, ``∂φ/∂B = Σ_t (α_{t+1} v_tᵀ + β_{t+1} u_tᵀ)``.

    Parameters
    ----------
    A : (n, n); X : (N, T+1, n) rollout of U; U : (N, T, m); Xi : (N, T+1, n) rollout of V from 0; V : (N, T, m).
    """
    alpha = costate(A, X, cost)
    beta = costate(A, Xi, cost)
    dA = np.einsum("nti,ntj->ij", alpha[:, 1:], Xi[:, :-1]) + np.einsum("nti,ntj->ij", beta[:, 1:], X[:, :-1])
    dB = np.einsum("nti,ntj->ij", alpha[:, 1:], V) + np.einsum("nti,ntj->ij", beta[:, 1:], U)
    return dA, dB


def dense_lq_matrices(A: np.ndarray, B: np.ndarray, cost: QuadraticCost, horizon: int):
    """Condensed form ``J(U) = U^T H U / 2 + g(x0, W)^T U + c`` (for tests and the benchmark).

    Returns
    -------
    H : (mT, mT) Hessian ``∇²_UU J``.
    Gx : (nT+n, mT) map from U to the stacked states ``[x_0; ...; x_T]`` (x0 = 0, W = 0).
    Phi : (nT+n, n) map from x0 to the stacked states.
    Ew : (nT+n, nT) map from the stacked disturbances to the stacked states.
    """
    n, m = B.shape
    T = horizon
    Phi = np.zeros(((T + 1) * n, n))
    Gx = np.zeros(((T + 1) * n, T * m))
    Ew = np.zeros(((T + 1) * n, T * n))
    Ak = np.eye(n)
    powers = [np.eye(n)]
    for _ in range(T):
        Ak = A @ Ak
        powers.append(Ak)
    for t in range(T + 1):
        Phi[t * n : (t + 1) * n] = powers[t]
        for s in range(t):
            Gx[t * n : (t + 1) * n, s * m : (s + 1) * m] = powers[t - 1 - s] @ B
            Ew[t * n : (t + 1) * n, s * n : (s + 1) * n] = powers[t - 1 - s]
    Qbar = scipy.linalg.block_diag(*([cost.Q] * T + [cost.P]))
    Rbar = scipy.linalg.block_diag(*([cost.R] * T))
    H = 2.0 * (Gx.T @ Qbar @ Gx + Rbar)
    return H, Gx, Phi, Ew, Qbar
