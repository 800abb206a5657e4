"""Receding-horizon MPC as a sparse QP solved by Clarabel.

The QP over ``z = [u_0 … u_{N-1}, x_1 … x_N]`` is

.. math:: \\min_z \\tfrac12 z^T P z
          \\;\\text{s.t.}\\; x_{k+1} = A x_k + B u_k + w_k,\\; u_{lo,k} ≤ u_k ≤ u_{hi,k},

with ``P = 2 blkdiag(R…R, Q…Q, P_N)``, i.e. the cost of eq. (2)
without the constant ``x_0^T Q x_0``. Only the right-hand side ``b``
changes between steps (initial state, disturbance preview, input bounds), so
one solver is built with presolve off and updated with ``solver.update(b=…)``.
Every status is checked; the solution is read only when it is Solved.

With ``fast_path`` a step is solved by the cascade of :mod:`spc_cli.box_qp` (the one DiffCtrl's QPs use): a step
whose unconstrained LQ plan satisfies the bounds takes it (the QP's exact optimum); with ``active_set`` as well, a
step where a bound binds is solved exactly by the active-set method, and goes to Clarabel only if that does not
settle. A closed loop's warm start (each run's last active set) is the loop's own (:class:`WarmStarts`), not the
solver's: a :class:`LinearMPC` holds only its problem data.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import NamedTuple

import clarabel
import numpy as np
import scipy.linalg
import scipy.sparse as sp

from .box_qp import ACTIVE_SET, UNCONSTRAINED, BoxQPResult, solve_box_qp
from .errors import ShapeError, SolverError
from .lq import QuadraticCost, dense_lq_matrices

__all__ = [
    "MPCSolution",
    "LinearMPC",
    "WarmStarts",
    "ClosedLoopResult",
    "DIVERGENCE_FACTOR",
    "divergence_bound",
    "active_divergence_bound",
    "beyond_bound",
    "watching_divergence",
    "first_inputs",
    "run_closed_loop",
    "UNCONSTRAINED",
    "ACTIVE_SET",
    "QP_SOLVER",
]

#: the QP solver behind every bounded MPC step, as recorded in each evaluation's metrics.json
QP_SOLVER = f"clarabel {clarabel.__version__}"

# UNCONSTRAINED (a step answered by the exact unconstrained fast path) and ACTIVE_SET (answered exactly by the
# active-set method, no Clarabel call) are the statuses of spc_cli.box_qp, which every closed loop counts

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


@dataclass(frozen=True)
class MPCSolution:
    """One QP solve.

    Attributes
    ----------
    U : (N, m) planned inputs; X : (N+1, n) planned states (X[0] = x0).
    status : Clarabel status name, ``Unconstrained`` when the fast path gave the optimum, or ``ActiveSet`` when
        the exact active-set step did;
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


class _FastPath(NamedTuple):
    """The fast path's data, computed once per MPC: the unconstrained plan ``U = gain_x0 x0 + gain_w w``
    (gain_x0 (N m, n), gain_w (N m, N n)), its states ``x_1..x_N = Phi x0 + Gx U + Ew w`` (Phi (N n, n),
    Gx (N n, N m), Ew (N n, N n)) and the QP's Hessian H (N m, N m) in U."""

    gain_x0: np.ndarray
    gain_w: np.ndarray
    Phi: np.ndarray
    Gx: np.ndarray
    Ew: np.ndarray
    H: np.ndarray


class LinearMPC:
    """Finite-horizon LQ-MPC with input bounds, one persistent Clarabel solver.

    Parameters
    ----------
    A : (n, n), B : (n, m) prediction model.
    cost : Q, R, P (P is the terminal weight on x_N).
    horizon : N.
    with_bounds : include the input-bound rows (bounds are given per solve).
    fast_path : solve by the box-QP cascade of :mod:`spc_cli.box_qp` from the unconstrained LQ plan
        (:meth:`bounded_plan`), Clarabel only where the cascade sends it; else Clarabel for every QP.
    active_set : the cascade's exact active-set method answers a step where a bound binds (needs fast_path).

    The solver holds its problem data only (Clarabel's right-hand side is rewritten by every solve): a closed
    loop's warm starts are the loop's own (:class:`WarmStarts`).

    Raises
    ------
    ShapeError when A does not match B, or active_set is asked for without fast_path.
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

    def _unconstrained_gains(self) -> _FastPath:
        H, Gx, Phi, Ew, Qbar = dense_lq_matrices(self.A, self.B, self.cost, self.horizon)
        n = self.n
        # the cost's linear term in U is 2 Gx^T Qbar (Phi x0 + Ew w); U* = -H^{-1} times it
        chol = scipy.linalg.cho_factor(H)
        lin = 2.0 * Gx.T @ Qbar
        gain_x0 = -scipy.linalg.cho_solve(chol, lin @ Phi)
        gain_w = -scipy.linalg.cho_solve(chol, lin @ Ew)
        # states x_1..x_N of the plan: Phi x0 + Gx U + Ew w; H for the exact active-set step when a bound binds
        return _FastPath(gain_x0, gain_w, Phi[n:], Gx[n:], Ew[n:], H)

    def bounded_plan(
        self,
        u_unconstrained: np.ndarray,
        x0: np.ndarray,
        w_preview: np.ndarray | None,
        u_lower: np.ndarray | None,
        u_upper: np.ndarray | None,
        guess: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> BoxQPResult[MPCSolution]:
        """The step's QP by the cascade of :func:`spc_cli.box_qp.solve_box_qp` from its unconstrained plan.

        The QP's cost in U is ``½ Uᵀ H U + gᵀ U`` with ``g = −H U_unc``, so the unconstrained plan gives
        everything the active-set method needs (tried with ``active_set`` only); Clarabel (:meth:`solve_qp`)
        answers where it does not settle.

        Parameters
        ----------
        u_unconstrained : (N, m) or (N m,) the unconstrained plan of the step (the fast path's gains).
        x0 : (n,); w_preview : (N, n) or None; u_lower, u_upper : (N, m) or (m,): the step (for Clarabel).
        guess : (at_lo, at_hi) (N m,) bool, where the active-set method starts (a closed loop's warm start,
            :class:`WarmStarts`); None: the bounds the unconstrained plan violates.

        Raises
        ------
        ShapeError without the fast path, or without bounds for an MPC built with them; SolverError from Clarabel.
        """
        if self._fast is None:
            raise ShapeError("MPC: a bounded plan from the unconstrained one needs the fast path; enable fast_path")
        N, m = self.horizon, self.m
        u = np.asarray(u_unconstrained, dtype=float).ravel()
        lo = hi = None
        if self.with_bounds:
            if u_lower is None or u_upper is None:
                raise ShapeError("MPC built with input bounds needs u_lower and u_upper")
            lo = np.broadcast_to(u_lower, (N, m)).ravel()
            hi = np.broadcast_to(u_upper, (N, m)).ravel()
        H = self._fast.H
        return solve_box_qp(
            u,
            lo,
            hi,
            lambda: (H, -H @ u),
            lambda: self.solve_qp(x0, w_preview, u_lower, u_upper),
            active_set=self.active_set,
            guess=guess,
        )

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
        """Solve the QP from x0: with the fast path by the cascade of :meth:`bounded_plan` (the unconstrained
        plan, the active-set method, Clarabel), else by Clarabel.

        Raises SolverError unless Clarabel reports Solved.
        """
        x0 = np.asarray(x0, dtype=float)
        if self._fast is None:
            return self.solve_qp(x0, w_preview, u_lower, u_upper)
        gain_x0, gain_w, Phi, Gx, Ew, _ = self._fast
        w = None if w_preview is None else np.asarray(w_preview, dtype=float).ravel()
        u = gain_x0 @ x0 if w is None else gain_x0 @ x0 + gain_w @ w
        result = self.bounded_plan(u, x0, w_preview, u_lower, u_upper)
        if result.solution is not None:  # Clarabel's
            return result.solution
        U = result.u.reshape(self.horizon, self.m)
        xs = Phi @ x0 + Gx @ U.ravel() + (0.0 if w is None else Ew @ w)
        X = np.vstack([x0, xs.reshape(self.horizon, self.n)])
        return MPCSolution(U=U, X=X, status=result.status, iterations=0, solve_time_s=0.0)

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


class WarmStarts:
    """A closed loop's warm starts: for each of its runs, the active set its last exact active-set step ended
    with. Owned by the loop (:func:`run_closed_loop` makes one per loop and passes it to :func:`first_inputs`
    at every step), so the solver holds only its problem data and two loops never share a guess.

    The next step's guess is that set shifted by one step (the receding horizon moves the binding bounds one
    step earlier, and the new last step starts free). A step that binds and goes to Clarabel forgets the run's
    set; a step that binds nothing leaves it as it is.
    """

    def __init__(self) -> None:
        self._last: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def guess(self, run: int, m: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(at_lo, at_hi) (N m,) bool where run ``run``'s active-set method starts (m inputs per step), or None
        (then it starts from the bounds its unconstrained plan violates)."""
        last = self._last.get(run)
        if last is None:
            return None
        return (
            np.concatenate([last[0][m:], np.zeros(m, dtype=bool)]),
            np.concatenate([last[1][m:], np.zeros(m, dtype=bool)]),
        )

    def record(self, run: int, result: BoxQPResult) -> None:
        """Keep the active set of run ``run``'s step: an exact active-set answer's, forgotten when Clarabel
        answered, unchanged when no bound bound."""
        if result.status == ACTIVE_SET:
            self._last[run] = (result.at_lo, result.at_hi)
        elif result.status != UNCONSTRAINED:
            self.forget(run)

    def forget(self, run: int) -> None:
        """Drop run ``run``'s active set (its Clarabel solve answered or failed)."""
        self._last.pop(run, None)


def _per_run(arr: np.ndarray | None, r: int) -> np.ndarray | None:
    """Run r's slice of per-run data (a leading run axis: 3 dimensions); shared data as they are."""
    if arr is None or arr.ndim < 3:
        return arr
    return arr[r] if arr.shape[0] > 1 else arr[0]  # a leading axis of 1 is shared by every run


def _unconstrained_plans(
    mpc: LinearMPC, fast: _FastPath, X0, previews, lower, upper, stopped
) -> tuple[np.ndarray, np.ndarray]:
    """The fast path's plans of every run by one batched product, (R, N, m), and which runs they answer (R,)
    bool: within the bounds and not stopped."""
    R, N, m = X0.shape[0], mpc.horizon, mpc.m
    gain_x0, gain_w = fast.gain_x0, fast.gain_w
    plans = X0 @ gain_x0.T
    if previews is not None:
        flat = previews.reshape(previews.shape[0], -1) if previews.ndim == 3 else previews.reshape(1, -1)
        plans = plans + flat @ gain_w.T
    plans = plans.reshape(R, N, m)
    if mpc.with_bounds:
        feasible = np.all((plans >= lower) & (plans <= upper), axis=(1, 2)) & ~stopped
    else:
        feasible = ~stopped
    return plans, feasible


def first_inputs(
    mpc: LinearMPC,
    X0: np.ndarray,
    previews: np.ndarray | None,
    lower: np.ndarray,
    upper: np.ndarray,
    statuses: dict[str, int],
    failures: list[dict] | None = None,
    skip: np.ndarray | None = None,
    warm: WarmStarts | None = None,
) -> tuple[np.ndarray, float]:
    """Solve one QP per row of X0 (R, n) and return the first inputs (R, m) and Clarabel's total solve time.

    ``previews`` is (N, n) shared, (R, N, n) per run, or None; ``lower``/``upper`` are (N, m)
    shared or (R, N, m). With the fast path, all runs are answered by one batched product and
    only the runs whose unconstrained plan leaves the bounds go on through the cascade
    (:meth:`LinearMPC.bounded_plan`: the exact active-set step where enabled, Clarabel where it does not
    settle); without it every run goes to Clarabel. ``warm``: the closed loop's warm starts of the active-set
    step, run r of X0 being its run r (None: none, every guess from the violated bounds).

    A QP that is not solved raises SolverError, unless ``failures`` is a list: then the run's
    row is NaN and ``{"run", "status"}`` is appended (the caller applies its fallback).
    ``skip`` (R,) bool: runs that are stopped (their state diverged); no QP, NaN rows, no status counted.
    """
    R, m = X0.shape[0], mpc.m
    stopped = np.zeros(R, dtype=bool) if skip is None else np.asarray(skip, dtype=bool)
    if stopped.any():
        # a stopped run's state (huge or NaN) must reach neither the batched product nor a solver
        X0 = np.where(stopped[:, None], 0.0, X0)
        if previews is not None and previews.ndim == 3 and previews.shape[0] == R > 1:
            previews = np.where(stopped[:, None, None], 0.0, previews)
    warm = WarmStarts() if warm is None else warm
    U0 = np.empty((R, m))
    U0[stopped] = np.nan
    todo = ~stopped
    if mpc._fast is not None:
        plans, feasible = _unconstrained_plans(mpc, mpc._fast, X0, previews, lower, upper, stopped)
        U0[feasible] = plans[feasible, 0]
        statuses[UNCONSTRAINED] = statuses.get(UNCONSTRAINED, 0) + int(feasible.sum())
        todo = ~feasible & ~stopped  # a bound binds
    exact: dict[str, int] = {}  # the steps answered without Clarabel, counted before Clarabel's (as they ran)
    clarabel: list[tuple[int, MPCSolution | SolverError]] = []
    for r in map(int, np.flatnonzero(todo)):
        step = (X0[r], _per_run(previews, r), _per_run(lower, r), _per_run(upper, r))
        try:
            if mpc._fast is None:
                sol = mpc.solve_qp(*step)
            else:
                result = mpc.bounded_plan(plans[r], *step, guess=warm.guess(r, m))
                warm.record(r, result)
                if result.solution is None:
                    U0[r] = result.u[:m]
                    exact[result.status] = exact.get(result.status, 0) + 1
                    continue
                sol = result.solution
        except SolverError as exc:
            if failures is None:
                raise SolverError(f"run {r}: {exc}", status=exc.status) from None
            warm.forget(r)
            clarabel.append((r, exc))
            U0[r] = np.nan
            continue
        clarabel.append((r, sol))
        U0[r] = sol.U[0]
    for status, count in exact.items():
        statuses[status] = statuses.get(status, 0) + count
    return U0, _count_clarabel(clarabel, statuses, failures)


def _count_clarabel(solves: list, statuses: dict[str, int], failures: list[dict] | None) -> float:
    """Count each Clarabel solve (run, solution or SolverError) under its status, in order, append the failures
    to ``failures``, and return the solved ones' total solve time."""
    solve_time = 0.0
    for r, got in solves:
        statuses[got.status] = statuses.get(got.status, 0) + 1
        if isinstance(got, SolverError):
            if failures is not None:
                failures.append({"run": int(r), "status": got.status})
        else:
            solve_time += got.solve_time_s
    return solve_time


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

    The loop keeps its own warm starts of the exact active-set step (:class:`WarmStarts`): run r's last active
    set starts its next step's, and nothing of one loop reaches another flown with the same ``mpc``.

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
    warm = WarmStarts()  # this loop's own: each run's last active set

    def policy(t: int, X: np.ndarray) -> np.ndarray:
        X_model, previews, lo, hi = problem(t, X)
        skip = None
        if bound is not None:  # inside the divergence watch: a run that left the bound stays stopped
            skip = beyond_bound(X_model, bound) | stopped.get("runs", False)
            stopped["runs"] = skip
        step_failures: list[dict] | None = [] if hold else None
        try:
            U0, solve_time = first_inputs(mpc, X_model, previews, lo, hi, statuses, step_failures, skip=skip, warm=warm)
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
