"""Receding-horizon MPC as a sparse QP solved by Clarabel.

The QP over ``z = [u_0 … u_{N-1}, x_1 … x_N]`` is

.. math:: \\min_z \\tfrac12 z^T P z
          \\;\\text{s.t.}\\; x_{k+1} = A x_k + B u_k + w_k,\\; u_{lo,k} ≤ u_k ≤ u_{hi,k},

with ``P = 2 blkdiag(R…R, Q…Q, P_N)``, i.e. the cost of eq. (2)
without the constant ``x_0^T Q x_0``. Only the right-hand side ``b``
changes between steps (initial state, disturbance preview, input bounds), so
one solver is built with presolve off and updated with ``solver.update(b=…)``.
Every status is checked; the solution is read only when it is Solved.

With ``fast_path`` a step whose unconstrained LQ plan satisfies the bounds takes
it (the QP's exact optimum); with ``active_set`` as well, a step where a bound
binds is solved exactly by :func:`box_qp_active_set`, and goes to Clarabel only
if that does not settle.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field

import clarabel
import numpy as np
import scipy.linalg
import scipy.sparse as sp

from . import kernels
from .errors import ShapeError, SolverError
from .lq import QuadraticCost, dense_lq_matrices

__all__ = [
    "MPCSolution",
    "LinearMPC",
    "ClosedLoopResult",
    "DIVERGENCE_FACTOR",
    "divergence_bound",
    "active_divergence_bound",
    "beyond_bound",
    "watching_divergence",
    "first_inputs",
    "run_closed_loop",
    "box_qp_active_set",
    "UNCONSTRAINED",
    "ACTIVE_SET",
    "QP_SOLVER",
]

#: the QP solver behind every bounded MPC step, as recorded in each evaluation's metrics.json
QP_SOLVER = f"clarabel {clarabel.__version__}"

#: status of a step answered by the exact unconstrained fast path
UNCONSTRAINED = "Unconstrained"
#: status of a step answered exactly by the active-set method (bounds active, no Clarabel call)
ACTIVE_SET = "ActiveSet"
#: iterations the active-set method may take before the step goes to Clarabel
ACTIVE_SET_ITERATIONS = 25

#: a controller has destabilized the plant when a run's tracking error |x − r| (any component) exceeds
#: ``DIVERGENCE_FACTOR × (1 + the largest |state| of the training data)`` or is not finite
DIVERGENCE_FACTOR = 1e6

_DIVERGENCE_BOUND: ContextVar[float | None] = ContextVar("spc_divergence_bound", default=None)


def divergence_bound(X_train: np.ndarray) -> float:
    """The bound on |x − r| past which a closed loop has diverged: ``DIVERGENCE_FACTOR × (1 + max |X_train|)``."""
    X = np.asarray(X_train, dtype=float)
    largest = float(np.max(np.abs(X[np.isfinite(X)]), initial=0.0))
    return DIVERGENCE_FACTOR * (1.0 + largest)


@contextmanager
def watching_divergence(bound: float) -> Iterator[float]:
    """Within the block, closed loops (:func:`run_closed_loop`) and plugin plants stop a run whose state left
    ``bound`` (or is not finite) instead of stepping it on: the run's later inputs and states are NaN.

    Evaluate watches its controllers this way; a stage outside such a block keeps every check as it is.
    """
    token = _DIVERGENCE_BOUND.set(float(bound))
    try:
        yield float(bound)
    finally:
        _DIVERGENCE_BOUND.reset(token)


def active_divergence_bound() -> float | None:
    """The bound of the enclosing :func:`watching_divergence` block, or None outside one."""
    return _DIVERGENCE_BOUND.get()


def beyond_bound(X: np.ndarray, bound: float | None) -> np.ndarray:
    """Which rows of states X (R, n) (or (R, T, n): any step) are not finite or, with a bound, exceed it in some
    component: (R,) bool."""
    X = np.asarray(X, dtype=float)
    axes = tuple(range(1, X.ndim))
    bad = ~np.all(np.isfinite(X), axis=axes)
    if bound is not None:
        with np.errstate(invalid="ignore"):
            bad |= np.any(np.abs(X) > bound, axis=axes)
    return bad


def box_qp_active_set(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, at_lo: np.ndarray, at_hi: np.ndarray, iterations: int
):
    """Exact minimizer of ``½ uᵀHu + gᵀu`` s.t. ``lo ≤ u ≤ hi`` by a primal-dual active-set method.

    Starting from the guess (at_lo, at_hi) of the bounds that bind, each iteration fixes those
    inputs at their bounds, solves the reduced KKT system ``H_ff u_f = −(g_f + H_fa u_a)`` for the
    rest, then releases bounds whose multiplier has the wrong sign and fixes free inputs that left
    their box. When nothing changes the point satisfies the KKT conditions of the convex QP, so it
    is the optimum exactly (no solver tolerance).

    Parameters
    ----------
    H : (d, d) positive definite; g, lo, hi : (d,); at_lo, at_hi : (d,) bool, the starting guess.
    iterations : the most iterations to try.

    Returns
    -------
    (u (d,), at_lo, at_hi) at the optimum, or None if the active set did not settle (or H_ff was not
    positive definite to rounding). The loop is compiled (:func:`spc_cli.kernels.box_qp_active_set`; the
    reduced systems by Cholesky): 2.1× faster than its NumPy loop on the quadrotor's binding QPs (d = 150;
    ``make bench``).
    """
    settled, u, at_lo, at_hi = kernels.box_qp_active_set(
        kernels.f64(H),
        kernels.f64(g),
        kernels.f64(lo),
        kernels.f64(hi),
        np.ascontiguousarray(at_lo, dtype=np.bool_),
        np.ascontiguousarray(at_hi, dtype=np.bool_),
        int(iterations),
    )
    return (u, at_lo, at_hi) if settled else None


@dataclass(frozen=True)
class MPCSolution:
    """One QP solve.

    Attributes
    ----------
    U : (N, m) planned inputs; X : (N+1, n) planned states (X[0] = x0).
    status : Clarabel status name, or ``Unconstrained`` when the fast path gave the optimum;
    iterations : interior-point iterations; solve_time_s : Clarabel's own solve time;
    solver_wall_s : wall time of the Clarabel call measured around it (0 on the fast path).
    """

    U: np.ndarray
    X: np.ndarray
    status: str
    iterations: int
    solve_time_s: float
    solver_wall_s: float = 0.0

    @property
    def fast_path(self) -> bool:
        return self.status == UNCONSTRAINED


class LinearMPC:
    """Finite-horizon LQ-MPC with input bounds, one persistent Clarabel solver.

    Parameters
    ----------
    A : (n, n), B : (n, m) prediction model.
    cost : Q, R, P (P is the terminal weight on x_N).
    horizon : N.
    with_bounds : include the input-bound rows (bounds are given per solve).
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        cost: QuadraticCost,
        horizon: int,
        with_bounds: bool = True,
        fast_path: bool = False,
        active_set: bool = False,
    ):
        n, m = B.shape
        if A.shape != (n, n):
            raise ShapeError(f"MPC: A {A.shape} does not match B {B.shape}")
        self.A, self.B, self.cost, self.horizon, self.with_bounds = A, B, cost, horizon, with_bounds
        self.n, self.m = n, m
        # Fast path: the QP is convex and its cost equals the finite-horizon LQ cost, so when the
        # unconstrained LQ minimizer satisfies the input bounds it is the QP optimum (KKT with zero
        # multipliers): exact, not an approximation. That minimizer is affine in (x0, preview),
        # U = Gx0 x0 + Gw w, so two gain matrices computed once serve every step.
        if active_set and not fast_path:
            raise ShapeError("MPC: the exact active-set step starts from the fast path's plan; enable fast_path")
        self.active_set = active_set
        self._last_active: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # per closed-loop run
        self._fast = self._unconstrained_gains() if fast_path else None
        N = horizon
        nu, nx = N * m, N * n
        # objective: 2 blkdiag(R x N, Q x (N-1), P), upper triangle in CSC
        blocks = [cost.R] * N + [cost.Q] * (N - 1) + [cost.P]
        self._P = sp.triu(2.0 * sp.block_diag(blocks, format="csc"), format="csc")
        # dynamics rows k = 0..N-1:  x_{k+1} - A x_k - B u_k = w_k   (x_0 enters b)
        Au = sp.kron(sp.eye(N), -B)
        Ax = sp.eye(nx) - sp.kron(sp.eye(N, k=-1), A)
        A_eq = sp.hstack([Au, Ax])
        cones = [clarabel.ZeroConeT(nx)]
        rows = [A_eq]
        if with_bounds:
            # u_k <= u_hi,k  and  -u_k <= -u_lo,k
            Iu = sp.hstack([sp.eye(nu), sp.csc_matrix((nu, nx))])
            rows += [Iu, -Iu]
            cones.append(clarabel.NonnegativeConeT(2 * nu))
        self._A = sp.vstack(rows, format="csc")
        self._nx, self._nu = nx, nu
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # required for update()
        settings.input_sparse_dropzeros = False
        settings.tol_gap_abs = 1e-9
        settings.tol_gap_rel = 1e-9
        settings.tol_feas = 1e-9
        self._settings = settings
        b0 = np.zeros(self._A.shape[0])
        if with_bounds:
            b0[nx:] = 1.0
        self._solver = clarabel.DefaultSolver(self._P, np.zeros(nu + nx), self._A, b0, cones, settings)

    def _unconstrained_gains(self):
        H, Gx, Phi, Ew, Qbar = dense_lq_matrices(self.A, self.B, self.cost, self.horizon)
        n = self.n
        # the cost's linear term in U is 2 Gx^T Qbar (Phi x0 + Ew w); U* = -H^{-1} times it
        chol = scipy.linalg.cho_factor(H)
        lin = 2.0 * Gx.T @ Qbar
        gain_x0 = -scipy.linalg.cho_solve(chol, lin @ Phi)
        gain_w = -scipy.linalg.cho_solve(chol, lin @ Ew)
        self._H = H  # for the exact active-set step when a bound binds
        # states x_1..x_N of the plan: Phi x0 + Gx U + Ew w
        return gain_x0, gain_w, Phi[n:], Gx[n:], Ew[n:]

    def active_set_plan(self, u_unconstrained: np.ndarray, lower, upper, run: int | None = None):
        """The exact bounded optimum from the unconstrained one (fast path only), or None.

        The QP's cost in U is ``½ Uᵀ H U + gᵀ U`` with ``g = −H U_unc``, so the unconstrained plan
        gives everything the active-set method needs. ``run`` names a closed-loop run: its last
        active set, shifted by one step, is the starting guess (the receding horizon moves the
        binding bounds one step earlier); otherwise the guess is the bounds the unconstrained plan
        violates. Returns U (N, m), or None when the method did not settle (then Clarabel solves).
        """
        N, m = self.horizon, self.m
        u = np.asarray(u_unconstrained, dtype=float).ravel()
        lo = np.broadcast_to(lower, (N, m)).ravel()
        hi = np.broadcast_to(upper, (N, m)).ravel()
        guess = self._last_active.get(run) if run is not None else None
        if guess is None:
            at_lo, at_hi = u < lo, u > hi
        else:
            at_lo = np.concatenate([guess[0][m:], np.zeros(m, dtype=bool)])
            at_hi = np.concatenate([guess[1][m:], np.zeros(m, dtype=bool)])
        found = box_qp_active_set(self._H, -self._H @ u, lo, hi, at_lo, at_hi, ACTIVE_SET_ITERATIONS)
        if found is None:
            if run is not None:
                self._last_active.pop(run, None)
            return None
        if run is not None:
            self._last_active[run] = (found[1], found[2])
        return found[0].reshape(N, m)

    def rhs(
        self, x0: np.ndarray, w_preview: np.ndarray | None, u_lower: np.ndarray | None, u_upper: np.ndarray | None
    ) -> np.ndarray:
        """Right-hand side b for one solve (shapes: x0 (n,), w (N, n), bounds (N, m) or (m,))."""
        N, n, m = self.horizon, self.n, self.m
        w = np.zeros((N, n)) if w_preview is None else np.asarray(w_preview, dtype=float)
        if w.shape != (N, n):
            raise ShapeError(f"MPC: disturbance preview must be ({N}, {n}), got {w.shape}")
        beq = w.copy()
        beq[0] += self.A @ x0
        parts = [beq.ravel()]
        if self.with_bounds:
            if u_lower is None or u_upper is None:
                raise ShapeError("MPC built with input bounds needs u_lower and u_upper")
            lo = np.broadcast_to(u_lower, (N, m)).ravel()
            hi = np.broadcast_to(u_upper, (N, m)).ravel()
            parts += [hi, -lo]
        return np.concatenate(parts)

    def solve(
        self,
        x0: np.ndarray,
        w_preview: np.ndarray | None = None,
        u_lower: np.ndarray | None = None,
        u_upper: np.ndarray | None = None,
    ) -> MPCSolution:
        """Solve the QP from x0: the exact fast path where it applies, Clarabel otherwise.

        Raises SolverError unless Clarabel reports Solved.
        """
        x0 = np.asarray(x0, dtype=float)
        exact = self._exact_plan(x0, w_preview, u_lower, u_upper) if self._fast is not None else None
        return exact if exact is not None else self.solve_qp(x0, w_preview, u_lower, u_upper)

    def _exact_plan(self, x0, w_preview, u_lower, u_upper) -> MPCSolution | None:
        """The unconstrained plan if it satisfies the bounds; with ``active_set``, else the exact
        bounded plan; None where neither applies (Clarabel solves)."""
        if self._fast is None:
            return None
        gain_x0, gain_w, Phi, Gx, Ew = self._fast
        w = None if w_preview is None else np.asarray(w_preview, dtype=float).ravel()
        u = gain_x0 @ x0 if w is None else gain_x0 @ x0 + gain_w @ w
        U, status = u.reshape(self.horizon, self.m), UNCONSTRAINED
        if self.with_bounds and not (np.all(U >= u_lower) and np.all(U <= u_upper)):
            U, status = (self.active_set_plan(u, u_lower, u_upper) if self.active_set else None), ACTIVE_SET
            if U is None:
                return None
        xs = Phi @ x0 + Gx @ U.ravel() + (0.0 if w is None else Ew @ w)
        X = np.vstack([x0, xs.reshape(self.horizon, self.n)])
        return MPCSolution(U=U, X=X, status=status, iterations=0, solve_time_s=0.0)

    def solve_qp(
        self,
        x0: np.ndarray,
        w_preview: np.ndarray | None = None,
        u_lower: np.ndarray | None = None,
        u_upper: np.ndarray | None = None,
    ) -> MPCSolution:
        """The QP by Clarabel (no fast path); raises SolverError unless Clarabel reports Solved."""
        x0 = np.asarray(x0, dtype=float)
        b = self.rhs(x0, w_preview, u_lower, u_upper)
        self._solver.update(b=b)
        started = time.perf_counter()
        sol = self._solver.solve()
        wall = time.perf_counter() - started
        status = str(sol.status)
        if sol.status != clarabel.SolverStatus.Solved:
            raise SolverError(f"MPC QP not solved: status {status}", status=status)
        z = np.asarray(sol.x)
        U = z[: self._nu].reshape(self.horizon, self.m)
        X = np.vstack([x0, z[self._nu :].reshape(self.horizon, self.n)])
        return MPCSolution(
            U=U,
            X=X,
            status=status,
            iterations=int(sol.iterations),
            solve_time_s=float(sol.solve_time),
            solver_wall_s=wall,
        )


@dataclass
class ClosedLoopResult:
    """A batch of receding-horizon runs on the plant.

    Attributes
    ----------
    X : (R, T+1, n) plant states; U : (R, T, m) applied inputs.
    statuses : status name -> count (``Unconstrained`` = exact fast path); solve_time_s : total Clarabel time.
    """

    X: np.ndarray
    U: np.ndarray
    statuses: dict[str, int] = field(default_factory=dict)
    solve_time_s: float = 0.0
    failures: list[dict] = field(default_factory=list)


def first_inputs(
    mpc: LinearMPC,
    X0: np.ndarray,
    previews: np.ndarray | None,
    lower: np.ndarray,
    upper: np.ndarray,
    statuses: dict[str, int],
    failures: list[dict] | None = None,
    skip: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Solve one QP per row of X0 (R, n) and return the first inputs (R, m).

    ``previews`` is (N, n) shared, (R, N, n) per run, or None; ``lower``/``upper`` are (N, m)
    shared or (R, N, m). With the fast path, all runs are answered by one batched product and
    only the runs whose unconstrained plan leaves the bounds go to Clarabel.

    A QP that is not solved raises SolverError, unless ``failures`` is a list: then the run's
    row is NaN and ``{"run", "status"}`` is appended (the caller applies its fallback).
    ``skip`` (R,) bool: runs that are stopped (their state diverged); no QP, NaN rows, no status counted.
    """
    R = X0.shape[0]
    N, m = mpc.horizon, mpc.m
    stopped = np.zeros(R, dtype=bool) if skip is None else np.asarray(skip, dtype=bool)
    if stopped.any():
        # a stopped run's state (huge or NaN) must reach neither the batched product nor a solver
        X0 = np.where(stopped[:, None], 0.0, X0)
        if previews is not None and previews.ndim == 3 and previews.shape[0] == R > 1:
            previews = np.where(stopped[:, None, None], 0.0, previews)

    def per_run(arr, r):
        if arr is None or arr.ndim < 3:
            return arr
        return arr[r] if arr.shape[0] > 1 else arr[0]  # a leading axis of 1 is shared by every run

    U0 = np.empty((R, m))
    U0[stopped] = np.nan
    todo: list[int] = [int(r) for r in np.flatnonzero(~stopped)]
    if mpc._fast is not None:
        gain_x0, gain_w, *_ = mpc._fast
        plans = X0 @ gain_x0.T
        if previews is not None:
            flat = previews.reshape(previews.shape[0], -1) if previews.ndim == 3 else previews.reshape(1, -1)
            plans = plans + flat @ gain_w.T
        plans = plans.reshape(R, N, m)
        if mpc.with_bounds:
            feasible = np.all((plans >= lower) & (plans <= upper), axis=(1, 2)) & ~stopped
        else:
            feasible = ~stopped
        U0[feasible] = plans[feasible, 0]
        statuses[UNCONSTRAINED] = statuses.get(UNCONSTRAINED, 0) + int(feasible.sum())
        todo = []
        for r in map(
            int, np.flatnonzero(~feasible & ~stopped)
        ):  # a bound binds: the exact active-set step if enabled, else Clarabel
            plan = (
                mpc.active_set_plan(plans[r], per_run(lower, r), per_run(upper, r), run=int(r))
                if mpc.active_set
                else None
            )
            if plan is None:
                todo.append(int(r))
                continue
            U0[r] = plan[0]
            statuses[ACTIVE_SET] = statuses.get(ACTIVE_SET, 0) + 1
    solve_time = 0.0
    for r in todo:  # the fast path was tried above: straight to Clarabel
        try:
            sol = mpc.solve_qp(X0[r], per_run(previews, r), per_run(lower, r), per_run(upper, r))
        except SolverError as exc:
            if failures is None:
                raise SolverError(f"run {r}: {exc}", status=exc.status) from None
            failures.append({"run": int(r), "status": exc.status})
            statuses[exc.status] = statuses.get(exc.status, 0) + 1
            U0[r] = np.nan
            continue
        statuses[sol.status] = statuses.get(sol.status, 0) + 1
        solve_time += sol.solve_time_s
        U0[r] = sol.U[0]
    return U0, solve_time


def _how_far(X_model: np.ndarray, skip: np.ndarray | None, bound: float | None) -> str:
    """Inside the divergence watch, how far out the runs were when a QP failed (a destabilized plant often
    breaks the QP before it reaches the bound); '' outside it."""
    if bound is None or skip is None or skip.all():
        return ""
    largest = float(np.max(np.abs(X_model[~skip])))
    return (
        f" (|x - r| up to {largest:.3g} then; the divergence bound is {bound:.3g} = {DIVERGENCE_FACTOR:.0e} x "
        "(1 + the training data's largest |state|))"
    )


def run_closed_loop(
    simulate: Callable,
    mpc: LinearMPC,
    problem: Callable[[int, np.ndarray], tuple],
    to_input: Callable[[int, np.ndarray], np.ndarray] | None = None,
    on_failure: str = "abort",
) -> ClosedLoopResult:
    """Receding horizon for a batch of runs: at each step solve every run's QP, apply the first inputs.

    Parameters
    ----------
    simulate : ``policy -> (X (R, T+1, n), U (R, T, m))``, the plant run with a feedback policy.
    mpc : the controller.
    problem : ``(t, X (R, n)) -> (X_model (R, n), previews, lower, upper)``: the QPs' initial states
        in model coordinates, the disturbance previews ((N, n), (R, N, n) or None) and the input bounds
        ((N, m) or (R, N, m)) at step t.
    to_input : ``(t, U0 (R, m)) -> plant inputs (R, m)``; identity when None.
    on_failure : ``abort`` raises at the first QP that is not solved; ``hold-last-input`` applies
        the run's previous plant input instead (at t = 0: the input of a zero plan) and records
        ``{"run", "step", "status"}`` in ``failures``.

    Inside :func:`watching_divergence`, a run whose error ``X_model`` leaves the bound (or is not finite) is
    stopped: from that step on it gets no QP and a NaN input, which the plant turns into NaN states (the
    caller reads the step off the states). Outside, every run is solved at every step.

    Raises
    ------
    SolverError with the time step when a QP is not solved and the policy is ``abort``.
    """
    statuses: dict[str, int] = {}
    total = [0.0]
    failures: list[dict] = []
    last: dict[str, np.ndarray] = {}
    hold = on_failure == "hold-last-input"
    bound = active_divergence_bound()
    stopped: dict[str, np.ndarray] = {}

    def policy(t: int, X: np.ndarray) -> np.ndarray:
        X_model, previews, lo, hi = problem(t, X)
        skip = None
        if bound is not None:  # inside the divergence watch: a run that left the bound stays stopped
            skip = beyond_bound(X_model, bound) | stopped.get("runs", False)
            stopped["runs"] = skip
        step_failures: list[dict] | None = [] if hold else None
        try:
            U0, solve_time = first_inputs(mpc, X_model, previews, lo, hi, statuses, step_failures, skip=skip)
        except SolverError as exc:
            raise SolverError(f"{exc} at time step {t}{_how_far(X_model, skip, bound)}", exc.status, t) from None
        total[0] += solve_time
        failed = np.isnan(U0).any(axis=1) if skip is None else np.isnan(U0).any(axis=1) & ~skip
        if failed.any():
            U0[failed] = 0.0
        if skip is not None and skip.any():
            U0[skip] = 0.0  # a finite input through to_input (its observer, its feedforward), NaN after
        U = U0 if to_input is None else to_input(t, U0)
        if skip is not None and skip.any():
            U = np.array(U, dtype=float)
            U[skip] = np.nan
        if failed.any():
            if "u" in last:  # hold the previous plant input of the failed runs
                U[failed] = last["u"][failed]
            failures.extend({**f, "step": t} for f in step_failures or ())
        last["u"] = np.array(U, dtype=float)
        return U

    X, U = simulate(policy)
    return ClosedLoopResult(X=X, U=U, statuses=statuses, solve_time_s=total[0], failures=failures)
