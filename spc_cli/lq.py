"""Finite-horizon linear-quadratic control: Riccati solves, rollouts, costs, adjoints.

Everything here is batched over scenarios: arrays with a leading axis ``N``.
The dynamics are ``x_{t+1} = A x_t + B u_t + w_t`` and the cost is eq.
(2) of the paper,

.. math::  J(x_0, U; \\theta, W) = \\sum_{t=0}^{T-1} (x_t^T Q x_t + u_t^T R u_t) + x_T^T P x_T.

No dense ``(mT x mT)`` system is ever formed: the scenario-optimal control and
every linear solve with the Hessian ``H_UU`` go through one Riccati recursion,
``O(T (n+m)^3)``, shared by all scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import kernels
from .errors import NumericalError, ShapeError
from .kernels import f64

__all__ = [
    "dare_terminal_weight",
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
    "lqr_gain",
]


@dataclass(frozen=True)
class QuadraticCost:
    """Stage and terminal weights of eq. (2).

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
    SB : (T, n, m) products ``S_{t+1} B``, reused by every affine solve.
    A, B : the dynamics the factor was computed for.
    """

    S: np.ndarray
    K: np.ndarray
    G_inv: np.ndarray
    SB: np.ndarray
    A: np.ndarray
    B: np.ndarray

    @property
    def horizon(self) -> int:
        return self.K.shape[0]


def dare_terminal_weight(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The terminal weight ``P`` of ``cost.P: dare``: the stabilizing DARE solution of (A, B, Q, R), symmetrized.

    (n, n). Raises scipy's ValueError or LinAlgError where (A, B) has no stabilizing solution (the caller
    names the config field).
    """
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return 0.5 * (P + P.T)


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Stationary discrete-time LQR gain ``K`` (``u = -K x``) from the DARE.

    The same computation as python-control's ``dlqr`` on its SciPy path (the DARE by
    ``scipy.linalg.solve_discrete_are``, then ``K = (R + BᵀXB)⁻¹ BᵀXA`` by ``scipy.linalg.solve``); a test
    holds the two bit-for-bit equal, without importing python-control (about a second per process) in every stage that flies.

    Parameters
    ----------
    A : (n, n), B : (n, m), Q : (n, n) symmetric PSD, R : (m, m) symmetric PD.

    Returns
    -------
    K : (m, n).
    """
    try:
        X = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise NumericalError(
            f"LQR: the discrete algebraic Riccati equation has no stabilizing solution ({exc})"
        ) from exc
    return scipy.linalg.solve(B.T @ X @ B + R, B.T @ X @ A)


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
    S, K, G_inv, SB, failed_at = kernels.riccati_recursion(
        f64(A), f64(B), f64(cost.Q), f64(cost.R), f64(cost.P), int(horizon)
    )
    if failed_at >= 0:
        raise NumericalError(f"Riccati step t={failed_at}: R + B'SB is not positive definite")
    if not np.all(np.isfinite(S)):
        raise NumericalError("Riccati recursion produced non-finite values")
    return RiccatiFactor(S=S, K=K, G_inv=G_inv, SB=SB, A=A, B=B)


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

    which is eq. (9) when ``w`` is the mean residual sequence ``W̄`` and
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
    A, B = factor.A, factor.B
    T = factor.horizon
    n, m = B.shape
    x0 = np.atleast_2d(x0)
    N = x0.shape[0]
    if w is None:
        w = np.empty((0, T, n))
    if w.shape[-2:] != (T, n) or (w.ndim == 3 and w.shape[0] not in (0, 1, N)) or w.ndim not in (2, 3):
        raise ShapeError(f"disturbance must be (T={T}, n={n}) or (N={N}, T, n), got {w.shape}")
    if x0.shape != (N, n):
        raise ShapeError(f"initial states must be (N, n={n}), got {x0.shape}")
    if r is not None and r.shape != (N, T, m):
        raise ShapeError(f"linear input term must be (N={N}, T={T}, m={m}), got {r.shape}")
    w3 = w[None] if w.ndim == 2 else w
    r3 = np.empty((0, T, m)) if r is None else r
    return kernels.affine_lq_solve(
        f64(A), f64(B), factor.S, factor.K, factor.G_inv, factor.SB, f64(x0), f64(w3), f64(r3)
    )


def rollout(A: np.ndarray, B: np.ndarray, x0: np.ndarray, U: np.ndarray, W: np.ndarray | None = None) -> np.ndarray:
    """Open-loop rollout of eq. (1) for a batch.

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
    U3 = U[None] if U.ndim == 2 else U
    if U3.ndim != 3 or U3.shape[0] not in (1, N) or B.shape != (n, U3.shape[2]) or A.shape != (n, n):
        raise ShapeError(
            f"rollout needs A ({n}, {n}), B ({n}, m), U (N={N}, T, m) or (T, m); got {A.shape}, {B.shape}, {U.shape}"
        )
    T = U3.shape[1]
    if W is None:
        W3 = np.empty((0, T, n))
    else:
        W3 = W[None] if W.ndim == 2 else W
        if W3.ndim != 3 or W3.shape[0] not in (1, N) or W3.shape[1:] != (T, n):
            raise ShapeError(f"disturbances must be (N={N}, T={T}, n={n}) or (T, n), got {W.shape}")
    return kernels.linear_rollout(f64(A), f64(B), f64(x0), f64(U3), f64(W3))


def lq_cost(X: np.ndarray, U: np.ndarray, cost: QuadraticCost) -> np.ndarray:
    """Eq. (2) per scenario.

    Parameters
    ----------
    X : (N, T+1, n), U : (N, T, m).

    Returns
    -------
    (N,) costs.
    """
    if X.ndim != 3 or U.ndim != 3 or X.shape[0] != U.shape[0] or X.shape[1] != U.shape[1] + 1:
        raise ShapeError(f"cost needs X (N, T+1, n) and U (N, T, m); got {X.shape}, {U.shape}")
    return kernels.quadratic_cost(f64(X), f64(U), f64(cost.Q), f64(cost.R), f64(cost.P))


def costate(A: np.ndarray, X: np.ndarray, cost: QuadraticCost) -> np.ndarray:
    """Adjoint ``μ_t = ∂J/∂x_t`` (total) of eq. (2) for fixed inputs.

    ``μ_T = 2 P x_T``, ``μ_t = 2 Q x_t + A^T μ_{t+1}``.

    Parameters
    ----------
    A : (n, n); X : (N, T+1, n).

    Returns
    -------
    mu : (N, T+1, n).
    """
    if X.ndim != 3 or A.shape != (X.shape[2], X.shape[2]):
        raise ShapeError(f"costate needs X (N, T+1, n) and A (n, n); got {X.shape}, {A.shape}")
    return kernels.costate_recursion(f64(A), f64(X), f64(cost.Q), f64(cost.P))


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
    T = U.shape[1]
    dA = kernels.sum_outer(mu, 1, X, 0, T)
    dB = kernels.sum_outer(mu, 1, f64(U), 0, T)
    return dA, dB, mu


def input_gradient_sensitivity(
    A: np.ndarray,
    X: np.ndarray,
    U: np.ndarray,
    Xi: np.ndarray,
    V: np.ndarray,
    cost: QuadraticCost,
    alpha: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradient in (A, B, W) of ``φ = Σ_i ∇_U J(x0_i, U_i; A, B, W) · v_i`` at fixed inputs U and directions V.

    This is ``(∇²_{θU} J) v`` of eq. (16) as an adjoint: with ξ the rollout of v (ξ_0 = 0),
    ``φ = 2 Σ_t (x_tᵀQ ξ_t + u_tᵀR v_t) + 2 x_Tᵀ P ξ_T``, and the two costates of x and ξ give

    ``∂φ/∂A = Σ_t (α_{t+1} ξ_tᵀ + β_{t+1} x_tᵀ)``, ``∂φ/∂B = Σ_t (α_{t+1} v_tᵀ + β_{t+1} u_tᵀ)``,
    ``∂φ/∂w_{t,i} = β_{t+1,i}`` (x depends on the disturbance, ξ does not).

    Parameters
    ----------
    A : (n, n); X : (N, T+1, n) rollout of U; U : (N, T, m); Xi : (N, T+1, n) rollout of V from 0; V : (N, T, m).
    alpha : (N, T+1, n) costate of X when the caller already has it (``cost_gradient_wrt_dynamics``
        returns it); computed here otherwise.

    Returns
    -------
    dA : (n, n), dB : (n, m); beta : (N, T+1, n) the costate of Ξ (``beta[:, 1:]`` is ∂φ/∂W).
    """
    if alpha is None:
        alpha = costate(A, X, cost)
    beta = costate(A, Xi, cost)
    T = U.shape[1]
    U, V = f64(U), f64(V)
    dA = kernels.sum_outer(alpha, 1, Xi, 0, T) + kernels.sum_outer(beta, 1, X, 0, T)
    dB = kernels.sum_outer(alpha, 1, V, 0, T) + kernels.sum_outer(beta, 1, U, 0, T)
    return dA, dB, beta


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
    powers = np.empty((T + 1, n, n))
    powers[0] = np.eye(n)
    for k in range(1, T + 1):
        powers[k] = A @ powers[k - 1]
    powers_B = powers[:T] @ B  # (T, n, m): A^k B
    # block (t, s) of Gx is A^{t-1-s} B and of Ew A^{t-1-s}, for s < t (written a block row at a time)
    Gx_blocks = np.zeros((T + 1, n, T, m))
    Ew_blocks = np.zeros((T + 1, n, T, n))
    for t in range(1, T + 1):
        Gx_blocks[t, :, :t, :] = powers_B[t - 1 :: -1].transpose(1, 0, 2)
        Ew_blocks[t, :, :t, :] = powers[t - 1 :: -1].transpose(1, 0, 2)
    Phi = powers.reshape((T + 1) * n, n)
    Gx = Gx_blocks.reshape((T + 1) * n, T * m)
    Ew = Ew_blocks.reshape((T + 1) * n, T * n)
    weights = np.stack([cost.Q] * T + [cost.P])  # the diagonal blocks of Qbar
    Qbar = np.zeros(((T + 1) * n, (T + 1) * n))
    for t in range(T + 1):
        Qbar[t * n : (t + 1) * n, t * n : (t + 1) * n] = weights[t]
    # Qbar Gx block by block: the block-diagonal product costs (T+1) n² mT, not ((T+1) n)² mT
    weighted_Gx = (weights @ Gx.reshape(T + 1, n, T * m)).reshape((T + 1) * n, T * m)
    Rbar = np.kron(np.eye(T), cost.R)
    H = 2.0 * (Gx.T @ weighted_Gx + Rbar)
    return H, Gx, Phi, Ew, Qbar
