"""The quadrotor's closed loop where its input bounds bind on both sides: far from the reference the tilt
commands saturate, and the flight still equals the loop written out (tests/test_quadrotor_treatments.py),
with the exact active-set path reporting the steps it solved."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spc_cli.mpc import ACTIVE_SET
from tests.test_quadrotor_treatments import task, w_bar, written_out_loop  # noqa: F401 (fixtures)


def far_start(tracking):
    return tracking.r[0] + np.array([1.5, -1.2, 0.6, 0.8, -0.8, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("mode", ["none", "preview"])
def test_saturated_flights_equal_the_written_out_loop(task, w_bar, mode):  # noqa: F811
    x0 = far_start(task)
    flight = task.closed_loop(task.theta_nominal, [x0], mode=mode, w_bar=w_bar).flights[0]
    at_lower = np.isclose(flight.U, task.u_lower, atol=1e-9).any(axis=0)
    at_upper = np.isclose(flight.U, task.u_upper, atol=1e-9).any(axis=0)
    assert at_lower[:2].any() and at_upper[:2].any()  # the tilt bounds bind, on both sides
    if mode == "none":
        X, U = written_out_none(task, x0)
    else:
        X, U = written_out_loop(task, task.theta_nominal, x0, mode, w_bar)
    np.testing.assert_allclose(flight.X, X, atol=1e-6)
    np.testing.assert_allclose(flight.U, U, atol=1e-6)


def written_out_none(tracking, x0):
    """Mode none: the nominal feedforward and reference, the model's reference term as the preview."""
    from spc_cli.mpc import LinearMPC

    A, B = tracking.model.matrices(tracking.theta_nominal)
    N, T = tracking.mpc_horizon, tracking.horizon
    drift = tracking.model.drift(A, B, T + N)
    mpc = LinearMPC(A, B, tracking.cost, N, with_bounds=True, fast_path=False)
    x, X, U = x0[None], [x0], []
    for t in range(T):
        lo, hi = tracking.u_lower - tracking.u_ff[t : t + N], tracking.u_upper - tracking.u_ff[t : t + N]
        plan = mpc.solve_qp(x[0] - tracking.r[t], drift[t : t + N], lo, hi)
        u = np.clip(tracking.u_ff[t] + plan.U[0], tracking.u_lower, tracking.u_upper)
        x = tracking.plant.step(x, u[None], t * tracking.plant.params.dt_s)
        X.append(x[0])
        U.append(u)
    return np.array(X), np.array(U)


def test_the_exact_active_set_path_solves_the_saturated_steps(task):  # noqa: F811
    exact = dataclasses.replace(task, fast_path=True, exact_active_set=True)
    batch = exact.closed_loop(task.theta_nominal, [far_start(task)])
    assert batch.statuses.get(ACTIVE_SET, 0) > 0 and "Solved" not in batch.statuses
    slow = task.closed_loop(task.theta_nominal, [far_start(task)])  # the smoke config: fast path, no active set
    np.testing.assert_allclose(batch.flights[0].X, slow.flights[0].X, atol=1e-6)


def test_collect_starts_level_at_the_references_first_attitude(task):  # noqa: F811
    X, _, _ = task.collect(np.random.default_rng(3), 8)
    assert np.all(task.initial_std[6:] == 0.0)
    np.testing.assert_array_equal(X[:, 0, 6:], np.broadcast_to(task.r[0, 6:], (8, 2)))
