"""The exact active-set path with per-run bounds, a failed QP counted under its status, and Theorem 5's
bound for Adam: one NaN per trace row."""

from __future__ import annotations

import numpy as np

from spc_cli.errors import SolverError
from spc_cli.mpc import ACTIVE_SET, LinearMPC, first_inputs
from spc_cli.theory import gradient_mapping_bound
from tests.test_first_inputs import COST, A, B, N, one_by_one


def test_the_exact_active_set_path_uses_each_runs_own_bounds():
    rng = np.random.default_rng(0)
    X0 = 3.0 * rng.normal(size=(2, 2))
    lower = np.stack([-0.2 * np.ones((N, 1)), -0.5 * np.ones((N, 1))])
    upper = np.stack([0.3 * np.ones((N, 1)), 0.1 * np.ones((N, 1))])
    statuses = {}
    U0, _ = first_inputs(LinearMPC(A, B, COST, N, fast_path=True, active_set=True), X0, None, lower, upper, statuses)
    np.testing.assert_allclose(U0, one_by_one(X0, None, lower, upper), atol=1e-6)
    assert statuses.get(ACTIVE_SET, 0) >= 1


def test_a_failed_qp_is_counted_under_its_status(monkeypatch):
    def fail(self, *args):
        raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")

    monkeypatch.setattr(LinearMPC, "solve_qp", fail)
    statuses, failures = {}, []
    X0 = np.array([[3.0, 0.0], [2.0, 1.0]])
    U0, _ = first_inputs(LinearMPC(A, B, COST, N), X0, None, -0.1 * np.ones((N, 1)), 0.1 * np.ones((N, 1)),
                         statuses, failures)  # fmt: skip
    assert statuses == {"MaxIterations": 2} and np.all(np.isnan(U0))
    assert failures == [{"run": 0, "status": "MaxIterations"}, {"run": 1, "status": "MaxIterations"}]


def test_adams_bound_is_nan_on_every_row():
    bound, min_gm_sq = gradient_mapping_bound(np.array([3.0, 2.0, 1.0]), np.array([1.0, 0.5, 0.2]), 0.1, "adam")
    assert bound.shape == min_gm_sq.shape == (3,) and np.all(np.isnan(bound))
