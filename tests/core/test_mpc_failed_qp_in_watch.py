"""A QP that fails inside the divergence watch (``spc_cli.mpc.run_closed_loop`` under ``watching_divergence``): the
error names the time step and how far out the runs still flown were then, against the bound, and keeps the QP's
status; a run already stopped is not counted in "how far"."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import SolverError
from spc_cli.lq import QuadraticCost
from spc_cli.mpc import DIVERGENCE_FACTOR, LinearMPC, run_closed_loop, watching_divergence

A, B = np.array([[1.2, 0.1], [0.0, 0.9]]), np.array([[0.0], [1.0]])
COST = QuadraticCost(np.eye(2), 0.1 * np.eye(1), np.eye(2))
HORIZON = 4
BOUND = 100.0
FAILING_STEP = 2


def _fly(x0: np.ndarray, steps: int):
    """The plant x⁺ = A x + B u flown with the closed loop's policy (states (R, steps+1, 2), inputs (R, steps, 1))."""

    def simulate(policy):
        X = np.empty((x0.shape[0], steps + 1, 2))
        U = np.empty((x0.shape[0], steps, 1))
        X[:, 0] = x0
        for t in range(steps):
            U[:, t] = policy(t, X[:, t])
            X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T
        return X, U

    return simulate


def test_a_qp_failing_inside_the_watch_says_the_step_and_how_far_out_the_flown_runs_were(monkeypatch):
    seen: dict[int, np.ndarray] = {}
    solve = LinearMPC.solve_qp

    def fail_at_one_step(self, x0, *args, **kwargs):
        if len(seen) == FAILING_STEP + 1:  # the problem of step FAILING_STEP was posed
            raise SolverError("MPC QP not solved: status NumericalError", status="NumericalError")
        return solve(self, x0, *args, **kwargs)

    def problem(t, X):
        seen.setdefault(t, X.copy())
        return X, None, lo, hi

    monkeypatch.setattr(LinearMPC, "solve_qp", fail_at_one_step)
    mpc = LinearMPC(A, B, COST, HORIZON, with_bounds=True)
    lo, hi = -1e3 * np.ones((HORIZON, 1)), 1e3 * np.ones((HORIZON, 1))
    # run 1 starts beyond the bound (stopped from step 0); runs 0 and 2 are flown
    x0 = np.array([[1.0, -0.5], [5.0 * BOUND, 0.0], [-2.0, 3.0]])
    with watching_divergence(BOUND), pytest.raises(SolverError) as error:
        run_closed_loop(_fly(x0, 6), mpc, problem)
    flown = seen[FAILING_STEP][[0, 2]]
    assert np.isfinite(flown).all() and np.abs(flown).max() < BOUND  # the stopped run alone is beyond it
    assert str(error.value) == (
        f"run 0: MPC QP not solved: status NumericalError at time step {FAILING_STEP} "
        f"(|x - r| up to {np.abs(flown).max():.3g} then; the divergence bound is {BOUND:.3g} = "
        f"{DIVERGENCE_FACTOR:.0e} x (1 + the training data's largest |state|))"
    )
    assert error.value.status == "NumericalError" and error.value.step == FAILING_STEP


def test_the_same_failure_outside_the_watch_names_the_step_only(monkeypatch):
    def fail(self, *args, **kwargs):
        raise SolverError("MPC QP not solved: status NumericalError", status="NumericalError")

    monkeypatch.setattr(LinearMPC, "solve_qp", fail)
    mpc = LinearMPC(A, B, COST, HORIZON, with_bounds=True)
    lo, hi = -np.ones((HORIZON, 1)), np.ones((HORIZON, 1))
    with pytest.raises(SolverError) as error:
        run_closed_loop(_fly(np.array([[1.0, -0.5]]), 3), mpc, lambda t, X: (X, None, lo, hi))
    assert str(error.value) == "run 0: MPC QP not solved: status NumericalError at time step 0"
