"""The box-constrained QP of the LQ-MPC, solved exactly by one cascade for the MPC and for DiffCtrl.

The QP over the stacked inputs ``u = [u_0 … u_{N-1}]`` (d = N m) is

.. math:: \\min_u \\tfrac12 u^T H u + g^T u \\;\\text{s.t.}\\; lo ≤ u ≤ hi,

with H positive definite: convex, with one optimum. :func:`solve_box_qp` answers it in three steps, each
tried only when the one before does not apply:

1. the unconstrained minimizer ``−H⁻¹ g`` when it satisfies the bounds: the optimum exactly (KKT with zero
   multipliers). The caller supplies it (the MPC from its precomputed gains, DiffCtrl from a Riccati solve);
2. the primal-dual active-set method (:func:`box_qp_active_set`) from a guess of the binding bounds (those the
   unconstrained plan violates, or a closed loop's warm start): exact when it settles;
3. the caller's interior-point solve (Clarabel, :meth:`spc_cli.mpc.LinearMPC.solve_qp`): its answer as it is
   (the MPC), or ``polish``\\ ed by the active-set method from the bounds it is within :data:`ACTIVE_TOL` of to
   the exact KKT point (DiffCtrl, whose gradients hold the active set).

H and g are asked for (``objective``) only when a bound binds, so a feasible plan costs no dense matrices.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np

from . import kernels
from .errors import ShapeError

__all__ = [
    "UNCONSTRAINED",
    "ACTIVE_SET",
    "ACTIVE_SET_ITERATIONS",
    "ACTIVE_TOL",
    "InteriorPointAnswer",
    "BoxQPResult",
    "box_qp_active_set",
    "solve_box_qp",
]

#: status of a QP answered by the unconstrained plan (no bound binds)
UNCONSTRAINED = "Unconstrained"
#: status of a QP answered exactly by the active-set method (bounds active, no interior-point call)
ACTIVE_SET = "ActiveSet"
#: iterations the active-set method may take from its first guess before the QP goes to the interior-point solve
ACTIVE_SET_ITERATIONS = 25
#: an interior-point solution within this of a bound starts that bound as active when it is polished
ACTIVE_TOL = 1e-6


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
    reduced systems by Cholesky, bit for bit the textbook order); ``make bench`` times it against its NumPy loop
    on the quadrotor's binding QPs (d = 150).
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


class InteriorPointAnswer(Protocol):
    """What the cascade reads of an interior-point solve (an :class:`spc_cli.mpc.MPCSolution`): the plan U
    (N, m) (or (d,)) and its status name."""

    @property
    def U(self) -> np.ndarray: ...

    @property
    def status(self) -> str: ...


S = TypeVar("S", bound=InteriorPointAnswer)


@dataclass(frozen=True)
class BoxQPResult(Generic[S]):
    """One box QP's answer by :func:`solve_box_qp`.

    Attributes
    ----------
    u : (d,) the plan.
    at_lo, at_hi : (d,) bool, the bounds active at u (none on the unconstrained plan; for an interior-point
        answer that is not polished, the bounds it is within :data:`ACTIVE_TOL` of).
    status : :data:`UNCONSTRAINED`, :data:`ACTIVE_SET`, or the interior-point solve's status.
    exact : u is the QP's exact KKT point (every step but an interior-point answer that is not polished,
        or one whose polish did not settle: then u is the interior-point answer, to its tolerance).
    solution : the interior-point solve's own answer when it was called, else None.
    """

    u: np.ndarray
    at_lo: np.ndarray
    at_hi: np.ndarray
    status: str
    exact: bool
    solution: S | None = None


def solve_box_qp(
    unconstrained: np.ndarray,
    lo: np.ndarray | None,
    hi: np.ndarray | None,
    objective: Callable[[], tuple[np.ndarray, np.ndarray]],
    interior_point: Callable[[], S],
    *,
    active_set: bool = True,
    guess: tuple[np.ndarray, np.ndarray] | None = None,
    polish: bool = False,
) -> BoxQPResult[S]:
    """The box QP's optimum by the cascade of the module docstring: unconstrained plan, active set, interior point.

    Parameters
    ----------
    unconstrained : (d,) the unconstrained minimizer ``−H⁻¹ g``.
    lo, hi : (d,) the bounds, or both None (no bounds: the unconstrained plan is the answer).
    objective : ``() -> (H (d, d), g (d,))``, called at most once and only when a bound binds.
    interior_point : ``() -> answer`` with ``answer.U`` (d entries) and ``answer.status``: the QP by an
        interior-point solver, called only when the active-set method does not settle (its errors propagate).
    active_set : try the active-set method (step 2) before the interior-point solve.
    guess : (at_lo, at_hi) (d,) bool, where the active-set method starts; None: the bounds ``unconstrained``
        violates.
    polish : run the active-set method from the interior-point answer's near-active bounds (at most 4 d
        iterations) to the exact KKT point.

    Returns
    -------
    :class:`BoxQPResult`.

    Raises
    ------
    ShapeError when one bound is given without the other.
    """
    if (lo is None) != (hi is None):
        raise ShapeError("box QP: give both bounds (lo and hi) or neither; one is None")
    u = unconstrained
    if lo is None or hi is None or (np.all(u >= lo) and np.all(u <= hi)):
        none = np.zeros(u.shape, dtype=bool)
        return BoxQPResult(u=u, at_lo=none, at_hi=none, status=UNCONSTRAINED, exact=True)
    cached: list[tuple[np.ndarray, np.ndarray]] = []

    def H_g() -> tuple[np.ndarray, np.ndarray]:
        if not cached:
            cached.append(objective())
        return cached[0]

    if active_set:
        at_lo, at_hi = (u < lo, u > hi) if guess is None else guess
        found = box_qp_active_set(*H_g(), lo, hi, at_lo, at_hi, ACTIVE_SET_ITERATIONS)
        if found is not None:
            return BoxQPResult(u=found[0], at_lo=found[1], at_hi=found[2], status=ACTIVE_SET, exact=True)
    answer = interior_point()
    v = np.asarray(answer.U).ravel()
    at_lo = np.abs(v - lo) < ACTIVE_TOL
    at_hi = (np.abs(v - hi) < ACTIVE_TOL) & ~at_lo
    if polish:
        found = box_qp_active_set(*H_g(), lo, hi, at_lo, at_hi, 4 * v.size)
        if found is not None:
            return BoxQPResult(found[0], found[1], found[2], answer.status, exact=True, solution=answer)
    return BoxQPResult(u=v, at_lo=at_lo, at_hi=at_hi, status=answer.status, exact=False, solution=answer)
