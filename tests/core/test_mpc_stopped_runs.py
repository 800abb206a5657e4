"""The MPC's first inputs of a batch of runs (``spc_cli.mpc.first_inputs``) where some runs are stopped (their state
diverged): without input bounds too, a stopped run gets a NaN row and no QP status, and every other run its
unconstrained plan's first input."""

from __future__ import annotations

import numpy as np

from spc_cli.box_qp import UNCONSTRAINED
from spc_cli.lq import QuadraticCost
from spc_cli.mpc import LinearMPC, first_inputs

A, B = np.array([[1.1, 0.1], [0.0, 0.9]]), np.array([[0.0], [1.0]])
COST = QuadraticCost(np.eye(2), 0.1 * np.eye(1), np.eye(2))
HORIZON = 4


def test_without_input_bounds_a_stopped_run_gets_a_nan_row_and_no_status():
    mpc = LinearMPC(A, B, COST, HORIZON, with_bounds=False, fast_path=True)
    X0 = np.array([[1.0, -0.5], [0.3, 0.2], [-2.0, 1.0]])
    skip = np.array([False, True, False])
    statuses: dict[str, int] = {}
    U0, _ = first_inputs(mpc, X0, None, None, None, statuses, skip=skip)
    assert np.isnan(U0[1]).all() and np.isfinite(U0[[0, 2]]).all()
    alone = [first_inputs(mpc, X0[[r]], None, None, None, {})[0][0] for r in (0, 2)]
    np.testing.assert_array_equal(U0[[0, 2]], np.array(alone))
    assert statuses == {UNCONSTRAINED: 2}
