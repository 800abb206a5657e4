"""The MPC's first inputs of a batch of runs (``spc_cli.mpc.first_inputs``) where some runs are stopped (their state
diverged): without input bounds too, a stopped run gets a NaN row and no QP status, and every other run its
unconstrained plan's first input; a stopped run's state and preview reach no product: a run stopped at a state or a
preview so large (or infinite) that the fast path's batched product would overflow (or meet inf − inf) gets its NaN
row, with no floating-point warning, and every other run its plan, as if flown alone."""

from __future__ import annotations

import warnings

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


#: finite, but any gain above 1 times it overflows
HUGE = 1e308


def _mpc() -> LinearMPC:
    return LinearMPC(A, B, COST, HORIZON, with_bounds=True, fast_path=True, active_set=True)


def _bounds():
    return -10.0 * np.ones((HORIZON, 1)), 10.0 * np.ones((HORIZON, 1))


def test_a_stopped_runs_huge_state_reaches_no_product():
    # stopped where it left every bound: a huge state, and infinite ones (inf − inf in a product: NaN, a warning)
    X0 = np.array([[0.5, -0.2], [HUGE, HUGE], [-0.3, 0.4], [np.inf, -np.inf], [np.inf, np.inf]])
    skip = np.array([False, True, False, True, True])
    lo, hi = _bounds()
    statuses: dict[str, int] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow in the batched product would be a RuntimeWarning
        U0, _ = first_inputs(_mpc(), X0, None, lo, hi, statuses, skip=skip)
    assert np.isnan(U0[[1, 3, 4]]).all() and statuses == {UNCONSTRAINED: 2}
    alone = np.array([first_inputs(_mpc(), X0[[r]], None, lo, hi, {})[0][0] for r in (0, 2)])
    np.testing.assert_allclose(U0[[0, 2]], alone, rtol=1e-12, atol=1e-15)  # one batch against one run: rounding


def test_a_stopped_runs_huge_preview_reaches_no_product():
    X0 = np.array([[0.5, -0.2], [0.1, 0.1], [-0.3, 0.4]])
    previews = np.zeros((3, HORIZON, 2))
    previews[0] = 0.01
    previews[1] = HUGE  # the stopped run's own preview
    previews[1, :, 1] = -np.inf
    previews[2] = -0.02
    skip = np.array([False, True, False])
    lo, hi = _bounds()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        U0, _ = first_inputs(_mpc(), X0, previews, lo, hi, {}, skip=skip)
    assert np.isnan(U0[1]).all()
    alone = np.array([first_inputs(_mpc(), X0[[r]], previews[[r]], lo, hi, {})[0][0] for r in (0, 2)])
    np.testing.assert_allclose(U0[[0, 2]], alone, rtol=1e-12, atol=1e-15)  # one batch against one run: rounding


def test_with_two_runs_too_the_stopped_ones_preview_reaches_no_product():
    # two runs: per-run previews (2, N, n) are the runs' own, as with more (one run's (1, N, n) may be shared)
    X0 = np.array([[0.5, -0.2], [0.1, 0.1]])
    previews = np.zeros((2, HORIZON, 2))
    previews[0] = 0.01
    previews[1, :, 0], previews[1, :, 1] = np.inf, -np.inf
    lo, hi = _bounds()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        U0, _ = first_inputs(_mpc(), X0, previews, lo, hi, {}, skip=np.array([False, True]))
    assert np.isnan(U0[1]).all() and np.isfinite(U0[0]).all()
    alone = first_inputs(_mpc(), X0[[0]], previews[[0]], lo, hi, {})[0][0]
    np.testing.assert_allclose(U0[0], alone, rtol=1e-12, atol=1e-15)
