"""``first_inputs``: one QP per run, each run with its own or a shared preview and bounds, on every path
(Clarabel, the fast path, the fast path without bounds: the LQR's plan), against one solve per run."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.lq import QuadraticCost
from spc_cli.mpc import UNCONSTRAINED, LinearMPC, first_inputs

A = np.array([[1.0, 0.1], [0.0, 0.95]])
B = np.array([[0.0], [0.1]])
COST = QuadraticCost(np.eye(2), 0.5 * np.eye(1), 2 * np.eye(2))
N = 6


def one_by_one(X0, previews, lower, upper, with_bounds=True):
    reference = LinearMPC(A, B, COST, N, with_bounds=with_bounds)

    def pick(arr, r):
        return arr if arr is None or arr.ndim < 3 else arr[r if arr.shape[0] > 1 else 0]

    return np.array([reference.solve_qp(X0[r], pick(previews, r), pick(lower, r), pick(upper, r)).U[0]
                     for r in range(X0.shape[0])])  # fmt: skip


@pytest.mark.parametrize("fast", [False, True])
def test_each_run_solves_its_own_qp_with_per_run_or_shared_data(fast):
    rng = np.random.default_rng(0)
    X0 = 3.0 * rng.normal(size=(2, 2))
    previews = 0.05 * rng.normal(size=(2, N, 2))
    per_run_lo = np.stack([-0.2 * np.ones((N, 1)), -0.5 * np.ones((N, 1))])
    per_run_hi = np.stack([0.3 * np.ones((N, 1)), 0.1 * np.ones((N, 1))])
    shared_lo, shared_hi = per_run_lo[:1], per_run_hi[:1]  # a leading axis of 1: every run's
    mpc = LinearMPC(A, B, COST, N, fast_path=fast)
    for lo, hi, prev in [(per_run_lo, per_run_hi, previews), (shared_lo, shared_hi, previews[:1]),
                         (shared_lo[0], shared_hi[0], previews[0])]:  # fmt: skip
        U0, _ = first_inputs(mpc, X0, prev, lo, hi, {})
        np.testing.assert_allclose(U0, one_by_one(X0, prev, lo, hi), atol=1e-6)
    assert not np.allclose(*one_by_one(X0, previews, per_run_lo, per_run_hi))  # the two runs differ


def test_the_fast_path_without_bounds_is_the_unconstrained_plan():
    rng = np.random.default_rng(1)
    X0 = 3.0 * rng.normal(size=(3, 2))
    previews = 0.05 * rng.normal(size=(3, N, 2))
    statuses = {}
    U0, solve_time = first_inputs(LinearMPC(A, B, COST, N, with_bounds=False, fast_path=True), X0, previews,
                                  None, None, statuses)  # fmt: skip
    np.testing.assert_allclose(U0, one_by_one(X0, previews, None, None, with_bounds=False), atol=1e-6)
    assert statuses == {UNCONSTRAINED: 3} and solve_time == 0.0
