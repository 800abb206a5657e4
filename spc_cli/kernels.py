"""Compiled inner loops of the LQ core, the quadrotor plant and the box QP (numba, no I/O).

The numerics of :mod:`spc_cli.lq` and of the quadrotor RK4 are sequential recursions over time with tiny matrices
(n ≤ 8, m ≤ 3) and a batch of ~30 scenarios. In NumPy every step costs several ~1 µs library calls whose arithmetic
is a few hundred flops, so the call overhead, not arithmetic, set the run time (a quadrotor gradient: ~12 000 NumPy
calls). These kernels run the same recursions as plain loops compiled once by numba and cached on disk
(``cache=True``), without BLAS, so they need no thread pinning either.

Each kernel keeps the arithmetic of the NumPy code it replaced, term by term and in the same order where the order
is visible; the results agree with the earlier NumPy loops to rounding (the regression test holds them to the
committed reports at rtol 1e-7). ``fastmath`` stays off: IEEE semantics, no reassociation, no fused multiply-add.
numba vectorizes a loop over a zero-based range (``range(n)`` over a view), not one from an offset
(``range(b, n)``): the box QP's loops over independent entries are written that way.

Shapes follow :mod:`spc_cli.lq`: a leading batch axis ``N``; a batch axis of length 1 broadcasts (a disturbance
shared by every scenario); a batch axis of length 0 means "absent" (no disturbance, no linear input term), which
keeps every kernel to one compiled signature per dtype layout.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "f64",
    "riccati_recursion",
    "affine_lq_solve",
    "linear_rollout",
    "lagged_input_rollout",
    "costate_recursion",
    "sum_outer",
    "quadratic_cost",
    "quadrotor_rk4_step",
    "box_qp_active_set",
    "QUADROTOR_PHYSICS",
]

#: every kernel: cached on disk, no GIL, IEEE arithmetic (no fastmath: the results equal the NumPy references)
_kernel = njit(cache=True, nogil=True, fastmath=False)
#: a helper inlined into the kernels that call it
_inline_kernel = njit(inline="always", cache=True, nogil=True, fastmath=False)


def f64(a) -> np.ndarray:
    """C-contiguous float64 view or copy: the one memory layout the kernels are compiled for."""
    return np.ascontiguousarray(a, dtype=np.float64)


@_inline_kernel
def _matmul(a, b, out):  # pragma: no cover - compiled
    """``out = a @ b`` for small matrices, each entry summed over k in order from 0.0."""
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@_kernel
def riccati_recursion(A, B, Q, R, P, horizon):  # pragma: no cover - compiled
    """Backward Riccati recursion; see :func:`spc_cli.lq.riccati_factor`.

    Parameters
    ----------
    A : (n, n), B : (n, m), Q : (n, n), R : (m, m), P : (n, n); horizon : T.

    Returns
    -------
    S : (T+1, n, n), K : (T, m, n), G_inv : (T, m, m), SB : (T, n, m) with ``SB[t] = S[t+1] B``,
    failed_at : the step t where ``R + Bᵀ S_{t+1} B`` was not positive definite, or -1.
    """
    n, m = B.shape
    T = horizon
    S = np.empty((T + 1, n, n))
    K = np.empty((T, m, n))
    G_inv = np.empty((T, m, m))
    SB = np.empty((T, n, m))
    S[T] = P
    AT, BT = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)
    G = np.empty((m, m))
    L_inv = np.zeros((m, m))
    SBT, SBtA = np.empty((m, n)), np.empty((m, n))
    ABK, AtS = np.empty((n, n)), np.empty((n, n))
    for t in range(T - 1, -1, -1):
        Sn = S[t + 1]
        _matmul(Sn, B, SB[t])
        _matmul(BT, SB[t], G)
        G += R
        # Cholesky G = L Lᵀ, then L⁻¹ by forward substitution and G⁻¹ = L⁻ᵀ L⁻¹
        L = np.zeros((m, m))
        for j in range(m):
            d = G[j, j]
            for k in range(j):
                d -= L[j, k] * L[j, k]
            if not d > 0.0:
                return S, K, G_inv, SB, t
            L[j, j] = math.sqrt(d)
            for i in range(j + 1, m):
                acc = G[i, j]
                for k in range(j):
                    acc -= L[i, k] * L[j, k]
                L[i, j] = acc / L[j, j]
        L_inv[:, :] = 0.0
        for j in range(m):
            L_inv[j, j] = 1.0 / L[j, j]
            for i in range(j + 1, m):
                acc = 0.0
                for k in range(j, i):
                    acc -= L[i, k] * L_inv[k, j]
                L_inv[i, j] = acc / L[i, i]
        _matmul(L_inv.T, L_inv, G_inv[t])
        # K = G⁻¹ (SBᵀ A)
        SBT[:, :] = SB[t].T
        _matmul(SBT, A, SBtA)
        _matmul(G_inv[t], SBtA, K[t])
        # S_t = sym(Q + Aᵀ S_{t+1} (A − B K))
        _matmul(B, K[t], ABK)
        for i in range(n):
            for j in range(n):
                ABK[i, j] = A[i, j] - ABK[i, j]
        _matmul(AT, Sn, AtS)
        _matmul(AtS, ABK, S[t])
        S[t] += Q
        for i in range(n):
            for j in range(i + 1, n):
                s = 0.5 * (S[t, i, j] + S[t, j, i])
                S[t, i, j] = s
                S[t, j, i] = s
    return S, K, G_inv, SB, -1


@_inline_kernel
def _next_state(x, u, AT, BT, w, with_w, out, ax, bu):  # pragma: no cover - compiled
    """``out = A x + B u (+ w if with_w)``: one step of the dynamics, x (n,), u (m,), w (n,).

    ``AT``, ``BT`` are Aᵀ and Bᵀ (contiguous); ``ax``, ``bu`` (n,) scratch. Each output's sum runs
    over j in order, as ``x @ A.T`` does, but the loops are interchanged so that the inner loop
    updates n independent accumulators from contiguous rows (it vectorizes; the bits are the same).
    """
    n = x.shape[0]
    m = u.shape[0]
    ax[:] = 0.0
    bu[:] = 0.0
    for j in range(n):
        xj = x[j]
        for i in range(n):
            ax[i] += xj * AT[j, i]
    for j in range(m):
        uj = u[j]
        for i in range(n):
            bu[i] += uj * BT[j, i]
    for i in range(n):
        nxt = ax[i] + bu[i]
        if with_w:
            nxt += w[i]
        out[i] = nxt


@_kernel
def affine_lq_solve(A, B, S, K, G_inv, SB, x0, w, r):  # pragma: no cover - compiled
    """Affine LQ solve for a batch; see :func:`spc_cli.lq.solve_affine_lq`.

    Parameters
    ----------
    A : (n, n), B : (n, m); S, K, G_inv, SB : from :func:`riccati_recursion`.
    x0 : (N, n). w : (Nw, T, n) with Nw ∈ {0 (none), 1 (shared), N}. r : (Nr, T, m), Nr ∈ {0, N}.

    Returns
    -------
    U : (N, T, m), X : (N, T+1, n).
    """
    T, m, n = K.shape
    N, Nw, Nr = x0.shape[0], w.shape[0], r.shape[0]
    width = N if (Nw > 1 or Nr > 0) else 1
    k = np.empty((width, T, m))
    s, Sws, rhs = np.empty(n), np.empty(n), np.empty(m)
    for b in range(width):
        iw = b if Nw > 1 else 0
        s[:] = 0.0
        for t in range(T - 1, -1, -1):
            Sn = S[t + 1]
            for i in range(n):
                acc = 0.0
                if Nw > 0:
                    for j in range(n):
                        acc += w[iw, t, j] * Sn[j, i]
                Sws[i] = acc + s[i]
            for j in range(m):
                acc = 0.0
                for i in range(n):
                    acc += Sws[i] * B[i, j]
                if Nr > 0:
                    acc += r[b, t, j]
                rhs[j] = acc
            for j in range(m):
                acc = 0.0
                for i in range(m):
                    acc += rhs[i] * G_inv[t, i, j]
                k[b, t, j] = acc
            for i in range(n):
                acc = 0.0
                for j in range(m):
                    acc += k[b, t, j] * SB[t, i, j]
                Sws[i] -= acc
            for j in range(n):
                acc = 0.0
                for i in range(n):
                    acc += Sws[i] * A[i, j]
                s[j] = acc
    X, U = np.empty((N, T + 1, n)), np.empty((N, T, m))
    AT, BT = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)
    ax, bu = np.empty(n), np.empty(n)
    for b in range(N):
        kb = b if width > 1 else 0
        iw = b if Nw > 1 else 0
        for i in range(n):
            X[b, 0, i] = x0[b, i]
        for t in range(T):
            for j in range(m):
                acc = 0.0
                for i in range(n):
                    acc += X[b, t, i] * K[t, j, i]
                U[b, t, j] = -acc - k[kb, t, j]
            _next_state(X[b, t], U[b, t], AT, BT, w[iw, t] if Nw > 0 else X[b, t], Nw > 0, X[b, t + 1], ax, bu)
    return U, X


@_kernel
def linear_rollout(A, B, x0, U, W):  # pragma: no cover - compiled
    """``x_{t+1} = A x_t + B u_t + w_t`` for a batch; see :func:`spc_cli.lq.rollout`.

    Parameters
    ----------
    x0 : (N, n); U : (Nu, T, m) with Nu ∈ {1 (shared), N}; W : (Nw, T, n), Nw ∈ {0, 1, N}.

    Returns
    -------
    X : (N, T+1, n).
    """
    N, n = x0.shape
    Nu, T, m = U.shape
    Nw = W.shape[0]
    X = np.empty((N, T + 1, n))
    AT, BT = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)
    ax, bu = np.empty(n), np.empty(n)
    for b in range(N):
        iu = b if Nu > 1 else 0
        iw = b if Nw > 1 else 0
        for i in range(n):
            X[b, 0, i] = x0[b, i]
        for t in range(T):
            _next_state(X[b, t], U[iu, t], AT, BT, W[iw, t] if Nw > 0 else X[b, t], Nw > 0, X[b, t + 1], ax, bu)
    return X


@_kernel
def lagged_input_rollout(A, B, lag, x0, U, W):  # pragma: no cover - compiled
    """The linear plant with a first-order actuator lag, open loop; see ``LinearPlant.apply_inputs``.

    ``a_t = lag · a_{t−1} + (1 − lag) · u_t`` (a_{−1} = 0), ``x_{t+1} = A x_t + B a_t + w_t``.

    Parameters
    ----------
    A : (n, n), B : (n, m), lag : scalar in [0, 1); x0 : (N, n); U : (N, T, m); W : (N, T, n).

    Returns
    -------
    X : (N, T+1, n).
    """
    N, n = x0.shape
    T, m = U.shape[1], U.shape[2]
    X = np.empty((N, T + 1, n))
    AT, BT = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)
    ax, bu = np.empty(n), np.empty(n)
    applied = np.empty(m)
    for b in range(N):
        applied[:] = 0.0
        for i in range(n):
            X[b, 0, i] = x0[b, i]
        for t in range(T):
            for j in range(m):
                applied[j] = lag * applied[j] + (1.0 - lag) * U[b, t, j]
            _next_state(X[b, t], applied, AT, BT, W[b, t], True, X[b, t + 1], ax, bu)
    return X


@_kernel
def costate_recursion(A, X, Q, P):  # pragma: no cover - compiled
    """``μ_T = 2 P x_T``, ``μ_t = 2 Q x_t + Aᵀ μ_{t+1}``; see :func:`spc_cli.lq.costate`.

    Parameters
    ----------
    A : (n, n); X : (N, T+1, n); Q, P : (n, n).

    Returns
    -------
    mu : (N, T+1, n).
    """
    N, T1, n = X.shape
    T = T1 - 1
    mu = np.empty((N, T1, n))
    for b in range(N):
        for j in range(n):
            acc = 0.0
            for i in range(n):
                acc += X[b, T, i] * P[i, j]
            mu[b, T, j] = 2.0 * acc
        for t in range(T - 1, -1, -1):
            for j in range(n):
                qx = 0.0
                for i in range(n):
                    qx += X[b, t, i] * Q[i, j]
                am = 0.0
                for i in range(n):
                    am += mu[b, t + 1, i] * A[i, j]
                mu[b, t, j] = 2.0 * qx + am
    return mu


@_kernel
def sum_outer(a, a_start, b, b_start, steps):  # pragma: no cover - compiled
    """``Σ_i Σ_{t<steps} a[i, a_start+t] b[i, b_start+t]ᵀ``: the (p, q) sum of outer products.

    Parameters
    ----------
    a : (N, Ta, p), b : (N, Tb, q); a_start, b_start : time offsets; steps : number of terms in t.
    """
    N = a.shape[0]
    p = a.shape[2]
    q = b.shape[2]
    out = np.zeros((p, q))
    for i in range(N):
        for t in range(steps):
            for j in range(p):
                aj = a[i, a_start + t, j]
                for k in range(q):
                    out[j, k] += aj * b[i, b_start + t, k]
    return out


@_kernel
def quadratic_cost(X, U, Q, R, P):  # pragma: no cover - compiled
    """Eq. (2) per scenario; see :func:`spc_cli.lq.lq_cost`.

    Parameters
    ----------
    X : (N, T+1, n), U : (N, T, m), Q (n, n), R (m, m), P (n, n).

    Returns
    -------
    (N,) costs ``Σ_t (x_tᵀ Q x_t + u_tᵀ R u_t) + x_Tᵀ P x_T``.
    """
    N, T1, n = X.shape
    T = T1 - 1
    m = U.shape[2]
    out = np.empty(N)
    for b in range(N):
        stage_x = 0.0
        stage_u = 0.0
        for t in range(T):
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += X[b, t, j] * Q[j, i]
                stage_x += acc * X[b, t, i]
            for i in range(m):
                acc = 0.0
                for j in range(m):
                    acc += U[b, t, j] * R[j, i]
                stage_u += acc * U[b, t, i]
        terminal = 0.0
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += X[b, T, j] * P[j, i]
            terminal += acc * X[b, T, i]
        out[b] = stage_x + stage_u + terminal
    return out


#: the quadrotor kernel's physics vector, entry by entry (its :class:`~spc_cli.systems.quadrotor.QuadrotorParams`
#: field names): the one place that fixes their order
QUADROTOR_PHYSICS = ("mass_kg", "gravity_m_s2", "drag_linear_n_s_m", "drag_quadratic_n_s2_m2", "attitude_lag_s")
_MASS, _GRAVITY, _DRAG_LINEAR, _DRAG_QUADRATIC, _ATTITUDE_LAG = range(len(QUADROTOR_PHYSICS))


@_kernel
def _quadrotor_derivative(x, u, t_s, physics, wind, out):  # pragma: no cover - compiled
    """ẋ = f(x, u, t) of one flight, written into ``out`` (8,); see ``QuadrotorPlant.derivative``.

    physics = (mass, gravity, linear drag, quadratic drag, attitude lag); wind (4, 3): the rows
    mean, amplitude, frequency and phase of ``F = mean + amplitude · sin(2π f t + phase)``.
    """
    mass, gravity = physics[_MASS], physics[_GRAVITY]
    drag_lin, drag_quad, lag = physics[_DRAG_LINEAR], physics[_DRAG_QUADRATIC], physics[_ATTITUDE_LAG]
    roll = x[6]
    pitch = x[7]
    cr = math.cos(roll)
    direction0 = cr * math.sin(pitch)
    direction1 = -math.sin(roll)
    direction2 = cr * math.cos(pitch)
    thrust = u[2]
    for a in range(3):
        v = x[3 + a]
        drag = drag_lin * v + drag_quad * abs(v) * v
        direction = direction0 if a == 0 else (direction1 if a == 1 else direction2)
        gust = wind[0, a] + wind[1, a] * math.sin(2 * math.pi * wind[2, a] * t_s + wind[3, a])
        acc = (thrust * direction - drag + gust) / mass
        if a == 2:
            acc -= gravity
        out[a] = v
        out[3 + a] = acc
    out[6] = (u[0] - x[6]) / lag
    out[7] = (u[1] - x[7]) / lag


@_kernel
def quadrotor_rk4_step(x, u, t_s, dt, substeps, physics, wind):  # pragma: no cover - compiled
    """One sample of the true quadrotor with the input held: RK4 with ``substeps`` sub-steps.

    Parameters
    ----------
    x : (N, 8) states, u : (N, 3) inputs, t_s : time at the start of the sample (s), dt : sample (s).
    physics : (5,) the :data:`QUADROTOR_PHYSICS` entries of a
        :class:`~spc_cli.systems.quadrotor.QuadrotorParams`, in that order.
    wind : (N, 4, 3) per flight: mean, amplitude, frequency, phase (:class:`~spc_cli.systems.quadrotor.Wind`).

    Returns
    -------
    (N, 8) states one sample later.
    """
    N = x.shape[0]
    h = dt / substeps
    out = np.empty((N, 8))
    k = np.empty((4, 8))  # the four RK4 slopes
    xs = np.empty(8)
    xi = np.empty(8)
    for b in range(N):
        for i in range(8):
            xi[i] = x[b, i]
        t = t_s
        for _ in range(substeps):
            _quadrotor_derivative(xi, u[b], t, physics, wind[b], k[0])
            for stage in range(1, 4):
                node = 0.5 if stage < 3 else 1.0  # RK4 nodes 1/2, 1/2, 1
                for i in range(8):
                    xs[i] = xi[i] + node * h * k[stage - 1, i]
                _quadrotor_derivative(xs, u[b], t + node * h, physics, wind[b], k[stage])
            for i in range(8):
                xi[i] = xi[i] + (h / 6.0) * (k[0, i] + 2 * k[1, i] + 2 * k[2, i] + k[3, i])
            t += h
        for i in range(8):
            out[b, i] = xi[i]
    return out


@_inline_kernel
def _fix_active(lo, hi, at_lo, at_hi, u, free):  # pragma: no cover - compiled
    """Set the guessed active inputs of u at their bounds (the free ones to 0) and list the free indices in
    ``free``; returns how many are free."""
    nf = 0
    for i in range(u.shape[0]):
        if at_lo[i]:
            u[i] = lo[i]
        elif at_hi[i]:
            u[i] = hi[i]
        else:
            u[i] = 0.0
            free[nf] = i
            nf += 1
    return nf


@_inline_kernel
def _sum_columns(HT, u, use, out):  # pragma: no cover - compiled
    """``out[i] = Σ_{j: use[j]} H[i, j] u[j]`` for every row i, over j in order from 0.0 (``HT`` = Hᵀ, contiguous:
    j outside, each row's sum inside, from one row of Hᵀ; it vectorizes, each sum's additions in their order)."""
    for i in range(out.shape[0]):
        out[i] = 0.0
    for j in range(HT.shape[0]):
        if use[j]:
            uj = u[j]
            row = HT[j]
            for i in range(out.shape[0]):
                out[i] += row[i] * uj


@_inline_kernel
def _solve_free(H, HT, g, at_lo, at_hi, u, free, nf, active, acc):  # pragma: no cover - compiled
    """The free inputs of u from the reduced system ``H_ff u_f = −(g_f + H_fa u_a)`` by a Cholesky factorization
    ``H_ff = L Lᵀ``; False (u unchanged) when H_ff is not positive definite to rounding. Each entry is the sum of
    the column-by-column Cholesky and substitutions, term for term in order, with the independent entries
    innermost over zero-based views (the loops numba vectorizes) of Lᵀ's contiguous rows."""
    d = g.shape[0]
    LT = np.empty((nf, nf))  # Lᵀ: row k is column k of L
    rhs = np.empty(nf)
    col = np.empty(nf)
    for j in range(d):
        active[j] = at_lo[j] or at_hi[j]
    _sum_columns(HT, u, active, acc)  # H_fa u_a, every row
    for a in range(nf):
        rhs[a] = -(g[free[a]] + acc[free[a]])
    # Cholesky H_ff = L Lᵀ, column by column: column b is H_ff's, less L[:, k] L[b, k] for k < b in order
    for b in range(nf):
        c, rows = col[b:nf], free[b:nf]
        for a in range(c.shape[0]):
            c[a] = H[rows[a], free[b]]
        for k in range(b):
            lbk, lk = LT[k, b], LT[k, b:nf]
            for a in range(c.shape[0]):
                c[a] -= lk[a] * lbk
        if not c[0] > 0.0:
            return False
        diagonal, lb = math.sqrt(c[0]), LT[b, b:nf]
        lb[0] = diagonal
        for a in range(1, c.shape[0]):
            lb[a] = c[a] / diagonal
    for k in range(nf):  # L y = rhs: y_k, then its term out of every later row
        yk = rhs[k] / LT[k, k]
        rhs[k] = yk
        later, lk = rhs[k + 1 : nf], LT[k, k + 1 : nf]
        for a in range(later.shape[0]):
            later[a] -= lk[a] * yk
    for a in range(nf - 1, -1, -1):  # Lᵀ u_f = y
        s = rhs[a]
        for k in range(a + 1, nf):
            s -= LT[a, k] * rhs[k]
        rhs[a] = s / LT[a, a]
    for a in range(nf):
        u[free[a]] = rhs[a]
    return True


@_inline_kernel
def _update_active_set(HT, g, lo, hi, u, at_lo, at_hi, grad, every):  # pragma: no cover - compiled
    """Release the bounds whose multiplier (a component of ``H u + g``, kept in ``grad``) has the wrong sign and fix
    the free inputs that left their box; returns whether the active set changed."""
    d = g.shape[0]
    _sum_columns(HT, u, every, grad)  # H u + g: the bound multipliers on the active set (their sign: which side)
    largest = 0.0
    for i in range(d):
        grad[i] = grad[i] + g[i]
        largest = max(largest, abs(grad[i]))
    scale = 1e-9 * max(1.0, largest)
    changed = False
    for i in range(d):
        if at_lo[i] and grad[i] < -scale:
            at_lo[i] = False
            changed = True
        elif at_hi[i] and grad[i] > scale:
            at_hi[i] = False
            changed = True
        elif not (at_lo[i] or at_hi[i]):
            if u[i] > hi[i] + 1e-12:
                at_hi[i] = True
                changed = True
            elif u[i] < lo[i] - 1e-12:
                at_lo[i] = True
                changed = True
    return changed


@_kernel
def box_qp_active_set(H, g, lo, hi, at_lo_start, at_hi_start, iterations):  # pragma: no cover - compiled
    """The primal-dual active-set method of :func:`spc_cli.box_qp.box_qp_active_set`, compiled: each iteration fixes
    the guessed active inputs at their bounds (:func:`_fix_active`), solves the free ones (:func:`_solve_free`; H is
    positive definite, so is H_ff), then releases bounds whose multiplier has the wrong sign and fixes free inputs
    that left their box (:func:`_update_active_set`).

    Parameters
    ----------
    H : (d, d) positive definite; g, lo, hi : (d,); at_lo_start, at_hi_start : (d,) bool, the starting guess.
    iterations : the most iterations to try.

    Returns
    -------
    (settled, u (d,), at_lo (d,), at_hi (d,)); ``settled``: the active set settled within ``iterations`` and every
    reduced system was positive definite to rounding.
    """
    d = g.shape[0]
    HT = np.ascontiguousarray(H.T)
    at_lo = at_lo_start.copy()
    at_hi = at_hi_start & ~at_lo
    u = np.empty(d)
    grad = np.empty(d)
    free = np.empty(d, dtype=np.int64)
    active, every, acc = np.empty(d, dtype=np.bool_), np.ones(d, dtype=np.bool_), np.empty(d)
    for _ in range(iterations):
        nf = _fix_active(lo, hi, at_lo, at_hi, u, free)
        if nf > 0 and not _solve_free(H, HT, g, at_lo, at_hi, u, free, nf, active, acc):
            return False, u, at_lo, at_hi
        if not _update_active_set(HT, g, lo, hi, u, at_lo, at_hi, grad, every):
            return True, u, at_lo, at_hi
    return False, u, at_lo, at_hi
