"""Readable NumPy references for the compiled and adjoint fast paths: the tests' ground truth and the benchmark's
baselines. Test support only: nothing in the runtime package imports this.

- :func:`dense_reference_gradient`: ∇L̃ of eq. (10) with U* and H_UU⁻¹λ from the dense (mT × mT) system.
- :func:`numpy_loop_gradient`: the same Riccati/adjoint algorithm as the surrogate, with per-step NumPy calls
  instead of the compiled kernels (the implementation before the speed work).
- :func:`numpy_rk4_step`: the quadrotor sample by NumPy RK4 over ``plant.derivative``.
- :func:`numpy_box_qp_active_set`: the box-QP active-set method with per-iteration NumPy calls (LU solves), as
  :func:`spc_cli.box_qp.box_qp_active_set` was before its loop was compiled.
- :func:`python_box_qp_active_set`: the compiled loop's arithmetic in plain Python floats, in its textbook order:
  the reference the compiled loop equals bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from spc_cli.lq import QuadraticCost, costate, dense_lq_matrices, input_gradient_sensitivity, rollout
from spc_cli.surrogates import _self_cost_and_gradient

__all__ = [
    "dense_reference_gradient",
    "numpy_loop_gradient",
    "numpy_rk4_step",
    "numpy_box_qp_active_set",
    "python_box_qp_active_set",
]


def dense_reference_gradient(model, theta, theta_emp, scenarios, cost) -> np.ndarray:
    """(p,) gradient of eq. (10) with the dense reference for the H_UU solves."""
    """∇L̃ with U* and H_UU⁻¹λ from the dense (mT × mT) system: the reference the adjoint path avoids."""
    A, B = model.matrices(theta)
    Ae, Be = model.matrices(theta_emp)
    T, N = scenarios.horizon, scenarios.count
    H, Gx, Phi, Ew, Qbar = dense_lq_matrices(A, B, cost, T)
    chol = scipy.linalg.cho_factor(H)
    free = scenarios.x0 @ Phi.T + scenarios.w_bar.ravel() @ Ew.T  # (N, (T+1) n)
    U = -scipy.linalg.cho_solve(chol, 2.0 * Gx.T @ Qbar @ free.T).T.reshape(N, T, -1)
    X = rollout(A, B, scenarios.x0, U, scenarios.w_bar)
    X_emp = rollout(Ae, Be, scenarios.x0, U, scenarios.w_bar)
    lam = 2.0 * U @ cost.R + costate(Ae, X_emp, cost)[:, 1:] @ Be
    V = scipy.linalg.cho_solve(chol, lam.reshape(N, -1).T).T.reshape(U.shape)
    Xi = rollout(A, B, np.zeros_like(scenarios.x0), V, None)
    dA, dB, _ = input_gradient_sensitivity(A, X, U, Xi, V, cost)
    # the self-evaluation part needs no solve with H_UU (envelope identity): the same in both paths
    _, dA_self, dB_self, _ = _self_cost_and_gradient(A, cost, scenarios, U, X)
    return model.chain_gradient(2.0 * dA_self + dA / N, 2.0 * dB_self + dB / N)


# -- the NumPy loops the compiled kernels replaced (kept here as the benchmark's baseline) ---------


def _numpy_riccati(A, B, cost, T):
    n, m = B.shape
    S, K, G_inv = np.empty((T + 1, n, n)), np.empty((T, m, n)), np.empty((T, m, m))
    S[T] = cost.P
    for t in range(T - 1, -1, -1):
        SB = S[t + 1] @ B
        L_inv = np.linalg.inv(np.linalg.cholesky(cost.R + B.T @ SB))
        G_inv[t] = L_inv.T @ L_inv
        K[t] = G_inv[t] @ (SB.T @ A)
        St = cost.Q + A.T @ S[t + 1] @ (A - B @ K[t])
        S[t] = 0.5 * (St + St.T)
    return S, K, G_inv


def _numpy_affine_solve(A, B, S, K, G_inv, x0, w=None, r=None):
    T, m, n = K.shape
    N = x0.shape[0]
    width = N if r is not None else 1
    s_next, k = np.zeros((width, n)), np.empty((T, width, m))
    for t in range(T - 1, -1, -1):
        Sw_s = (w[t][None, :] @ S[t + 1] if w is not None else 0.0) + s_next
        rhs = Sw_s @ B + (r[:, t, :] if r is not None else 0.0)
        k[t] = rhs @ G_inv[t]
        s_next = (Sw_s - k[t] @ (S[t + 1] @ B).T) @ A
    X, U = np.empty((N, T + 1, n)), np.empty((N, T, m))
    X[:, 0] = x0
    for t in range(T):
        U[:, t] = -X[:, t] @ K[t].T - k[t]
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + (w[t] if w is not None else 0.0)
    return U, X


def _numpy_rollout(A, B, x0, U, W):
    X = np.empty((x0.shape[0], U.shape[1] + 1, x0.shape[1]))
    X[:, 0] = x0
    for t in range(U.shape[1]):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + (W[..., t, :] if W is not None else 0.0)
    return X


def _numpy_costate(A, X, cost):
    mu = np.empty_like(X)
    mu[:, -1] = 2.0 * X[:, -1] @ cost.P
    for t in range(X.shape[1] - 2, -1, -1):
        mu[:, t] = 2.0 * X[:, t] @ cost.Q + mu[:, t + 1] @ A
    return mu


def _numpy_lq_cost(X, U, cost):
    return (
        np.sum((X[:, :-1] @ cost.Q) * X[:, :-1], axis=(1, 2))
        + np.sum((U @ cost.R) * U, axis=(1, 2))
        + np.sum((X[:, -1] @ cost.P) * X[:, -1], axis=1)
    )


def numpy_loop_gradient(model, theta, theta_emp, scenarios, cost) -> tuple[float, np.ndarray]:
    """Value and (p,) gradient of eq. (10) by the same Riccati/adjoint algorithm as
    :func:`~spc_cli.surrogates.spc_surrogate`, with per-step NumPy calls instead of the compiled
    kernels: the implementation before the speed work, the baseline of the kernel ratio."""
    A, B = model.matrices(theta)
    Ae, Be = model.matrices(theta_emp)
    N, w_bar, dev = scenarios.count, scenarios.w_bar, scenarios.deviations
    zeros = np.zeros_like(scenarios.x0)
    S, K, G_inv = _numpy_riccati(A, B, cost, scenarios.horizon)
    U, X = _numpy_affine_solve(A, B, S, K, G_inv, scenarios.x0, w=w_bar)
    # self term (envelope): costates of the plan and of the residual spread c(A)
    mu = _numpy_costate(A, X, cost)
    D = _numpy_rollout(A, np.zeros((A.shape[0], 0)), zeros, np.zeros(U.shape[:2] + (0,)), dev)
    mu_D = _numpy_costate(A, D, cost)
    spread = QuadraticCost(cost.Q, np.zeros((0, 0)), cost.P)
    self_cost = _numpy_lq_cost(X, U, cost).mean() + _numpy_lq_cost(D, np.zeros(U.shape[:2] + (0,)), spread).mean()
    dA_self = (
        np.tensordot(mu[:, 1:], X[:, :-1], ([0, 1], [0, 1])) + np.tensordot(mu_D[:, 1:], D[:, :-1], ([0, 1], [0, 1]))
    ) / N
    dB_self = np.tensordot(mu[:, 1:], U, ([0, 1], [0, 1])) / N
    # evaluation term: eq. (16) as an adjoint
    X_emp = _numpy_rollout(Ae, Be, scenarios.x0, U, w_bar)
    D_emp = _numpy_rollout(Ae, np.zeros((A.shape[0], 0)), zeros, np.zeros(U.shape[:2] + (0,)), dev)
    emp_cost = (
        _numpy_lq_cost(X_emp, U, cost).mean() + _numpy_lq_cost(D_emp, np.zeros(U.shape[:2] + (0,)), spread).mean()
    )
    lam = 2.0 * U @ cost.R + _numpy_costate(Ae, X_emp, cost)[:, 1:] @ Be
    V, Xi = _numpy_affine_solve(A, B, S, K, G_inv, zeros, r=-0.5 * lam)
    beta = _numpy_costate(A, Xi, cost)
    dA = np.einsum("nti,ntj->ij", mu[:, 1:], Xi[:, :-1]) + np.einsum("nti,ntj->ij", beta[:, 1:], X[:, :-1])
    dB = np.einsum("nti,ntj->ij", mu[:, 1:], V) + np.einsum("nti,ntj->ij", beta[:, 1:], U)
    return 2.0 * self_cost - emp_cost, model.chain_gradient(2.0 * dA_self + dA / N, 2.0 * dB_self + dB / N)


def numpy_rk4_step(plant, x, u, t_s):
    """The quadrotor sample with NumPy RK4 over ``plant.derivative``: the plant before the compiled kernel."""
    h = plant.params.dt_s / plant.params.substeps
    t = t_s
    for _ in range(plant.params.substeps):
        k1 = plant.derivative(x, u, t)
        k2 = plant.derivative(x + 0.5 * h * k1, u, t + 0.5 * h)
        k3 = plant.derivative(x + 0.5 * h * k2, u, t + 0.5 * h)
        k4 = plant.derivative(x + h * k3, u, t + h)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return x


def numpy_box_qp_active_set(H, g, lo, hi, at_lo, at_hi, iterations):
    """min ½uᵀHu + gᵀu on lo ≤ u ≤ hi by the primal-dual active-set method, NumPy calls per iteration.

    Returns (u, at_lo, at_hi), or None where the active set did not settle.
    """
    at_lo, at_hi = at_lo.copy(), at_hi.copy() & ~at_lo
    for _ in range(iterations):
        active = at_lo | at_hi
        u = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
        free = ~active
        if free.any():
            rhs = -(g[free] + H[np.ix_(free, active)] @ u[active])
            try:
                u[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
            except np.linalg.LinAlgError:
                return None
        grad = H @ u + g
        scale = 1e-9 * max(1.0, float(np.abs(grad).max()))
        wrong_lo = at_lo & (grad < -scale)
        wrong_hi = at_hi & (grad > scale)
        over = free & (u > hi + 1e-12)
        under = free & (u < lo - 1e-12)
        if not (wrong_lo.any() or wrong_hi.any() or over.any() or under.any()):
            return u, at_lo, at_hi
        at_lo = (at_lo & ~wrong_lo) | under
        at_hi = (at_hi & ~wrong_hi) | over
    return None


def python_box_qp_active_set(H, g, lo, hi, at_lo, at_hi, iterations):
    """The compiled active-set method's arithmetic in plain Python floats (IEEE doubles, no fused multiply-add):
    every dot product summed in index order from 0.0, the Cholesky factor column by column, forward then back
    substitution, each as the textbook row-by-row loop. The reference of its order, bit for bit; d of a few dozen.

    Returns (settled, u, at_lo, at_hi) as :func:`spc_cli.kernels.box_qp_active_set` does.
    """
    d = len(g)
    H, g, lo, hi = H.tolist(), g.tolist(), lo.tolist(), hi.tolist()
    at_lo = [bool(a) for a in at_lo]
    at_hi = [bool(high) and not low for high, low in zip(at_hi, at_lo, strict=True)]
    u = [0.0] * d

    def result(settled):
        return settled, np.array(u), np.array(at_lo), np.array(at_hi)

    for _ in range(iterations):
        u = [lo[i] if at_lo[i] else hi[i] if at_hi[i] else 0.0 for i in range(d)]
        free = [i for i in range(d) if not (at_lo[i] or at_hi[i])]
        nf = len(free)
        if nf:
            rhs = []
            for i in free:
                acc = 0.0
                for j in range(d):
                    if at_lo[j] or at_hi[j]:
                        acc += H[i][j] * u[j]
                rhs.append(-(g[i] + acc))
            L = [[0.0] * nf for _ in range(nf)]
            for b in range(nf):
                s = H[free[b]][free[b]]
                for k in range(b):
                    s -= L[b][k] * L[b][k]
                if not s > 0.0:
                    return result(False)
                L[b][b] = math.sqrt(s)
                for a in range(b + 1, nf):
                    s = H[free[a]][free[b]]
                    for k in range(b):
                        s -= L[a][k] * L[b][k]
                    L[a][b] = s / L[b][b]
            for a in range(nf):
                s = rhs[a]
                for k in range(a):
                    s -= L[a][k] * rhs[k]
                rhs[a] = s / L[a][a]
            for a in range(nf - 1, -1, -1):
                s = rhs[a]
                for k in range(a + 1, nf):
                    s -= L[k][a] * rhs[k]
                rhs[a] = s / L[a][a]
            for a, i in enumerate(free):
                u[i] = rhs[a]
        grad = []
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += H[i][j] * u[j]
            grad.append(acc + g[i])
        scale = 1e-9 * max(1.0, max(abs(x) for x in grad))
        changed = False
        for i in range(d):
            if at_lo[i] and grad[i] < -scale:
                at_lo[i], changed = False, True
            elif at_hi[i] and grad[i] > scale:
                at_hi[i], changed = False, True
            elif not (at_lo[i] or at_hi[i]):
                if u[i] > hi[i] + 1e-12:
                    at_hi[i], changed = True, True
                elif u[i] < lo[i] - 1e-12:
                    at_lo[i], changed = True, True
        if not changed:
            return result(True)
    return result(False)
