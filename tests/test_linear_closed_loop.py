"""The linear benchmark's closed loop against a direct loop, and the closed-loop metrics on hand-made runs.

The direct loop solves the MPC's QP with Clarabel at every step from the plant's state, applies the first
input, and steps ``x+ = A x + B u + w`` by hand: the benchmark's receding horizon, its preview (W̄ over
the flight, zero past it) and its bounds must give the same flight.
"""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.lq import QuadraticCost
from spc_cli.metrics import closed_loop_metrics
from spc_cli.mpc import LinearMPC
from spc_cli.systems.linear import AR1Disturbance, LinearBenchmark, LinearPlant
from spc_cli.systems.quadrotor import WindCondition

A_TRUE = np.array([[1.02, 0.10, 0.0], [0.0, 0.97, 0.12], [0.04, 0.0, 0.94]])
B_TRUE = np.array([[0.0, 0.06], [0.10, 0.0], [0.02, 0.10]])
COST = QuadraticCost(np.diag([1.0, 0.5, 2.0]), np.diag([0.3, 0.2]), 3.0 * np.eye(3))
T, N = 12, 4


def benchmark(n_closed_loop=3, bounds=0.4) -> LinearBenchmark:
    plant = LinearPlant(A_TRUE, B_TRUE, AR1Disturbance(np.array([0.05, -0.02, 0.0]), 0.05, 0.5), x0_std=1.0)
    return LinearBenchmark(
        plant=plant,
        cost=COST,
        horizon=T,
        excitation_std=0.1,
        n_deploy=4,
        mpc_horizon=N,
        n_closed_loop=n_closed_loop,
        u_bounds=(-bounds * np.ones(2), bounds * np.ones(2)),
        fast_path=False,
    )


def direct_loop(theta, x0, W, preview, bounds=0.4):
    A, B = theta[:9].reshape(3, 3), theta[9:].reshape(3, 2)
    mpc = LinearMPC(A, B, COST, N)
    x, X, U = x0.copy(), [x0.copy()], []
    padded = None if preview is None else np.vstack([preview, np.zeros((N, 3))])
    for t in range(T):
        plan = mpc.solve_qp(x, None if padded is None else padded[t : t + N], -bounds * np.ones(2), bounds * np.ones(2))
        u = plan.U[0]
        x = A_TRUE @ x + B_TRUE @ u + W[t]
        X.append(x)
        U.append(u)
    return np.array(X), np.array(U)


@pytest.mark.parametrize("mode", ["none", "preview"])
def test_the_closed_loop_is_the_receding_horizon_of_the_qp_on_the_plant(mode):
    task = benchmark()
    rng = np.random.default_rng(0)
    theta = np.concatenate([A_TRUE.ravel(), B_TRUE.ravel()]) + 0.02 * rng.normal(size=15)  # a wrong model
    x0 = 2.0 * rng.normal(size=(3, 3))
    W = task.plant.sample_disturbances(rng, 3, T)
    w_bar = W.mean(axis=0)
    batch = task.closed_loop(theta, [(x0[r], W[r]) for r in range(3)], mode=mode, w_bar=w_bar)
    assert any(np.any(np.isclose(np.abs(f.U), 0.4)) for f in batch.flights)  # a bound binds somewhere
    for r, flight in enumerate(batch.flights):
        X, U = direct_loop(theta, x0[r], W[r], w_bar if mode == "preview" else None)
        np.testing.assert_allclose(flight.X, X, atol=1e-6)
        np.testing.assert_allclose(flight.U, U, atol=1e-6)
        np.testing.assert_array_equal(flight.E, flight.X)  # regulation: the error is the state
    # the nominal condition is the only one a linear benchmark has; any other is refused, not ignored
    nominal = task.closed_loop(theta, [(x0[0], W[0])], mode=mode, w_bar=w_bar, condition=WindCondition("nominal"))
    np.testing.assert_allclose(nominal.flights[0].X, batch.flights[0].X, atol=1e-12)
    with pytest.raises(ValueError, match="^linear benchmarks have no wind conditions$"):
        task.closed_loop(theta, [(x0[0], W[0])], condition=WindCondition("wind-2", wind_scale=2.0))


def test_the_closed_loop_cases_are_the_first_scenarios_up_to_the_configured_count():
    rng = np.random.default_rng(1)
    x0, W = rng.normal(size=(5, 3)), rng.normal(size=(5, T, 3))
    for wanted, got in ((2, 2), (9, 5)):
        cases = benchmark(n_closed_loop=wanted).closed_loop_cases(None, (x0, W))
        assert len(cases) == got
        for r, (x, w) in enumerate(cases):
            np.testing.assert_array_equal(x, x0[r])
            np.testing.assert_array_equal(w, W[r])


def test_the_closed_loop_metrics_on_hand_made_runs():
    # two runs, two steps, three states of which 0 and 2 are tracked; errors chosen by hand
    R = np.zeros((2, 3, 3))
    R[..., 0] = 1.0
    X = R.copy()
    X[0, 1] += [3.0, 7.0, 4.0]  # tracked error (3, 4): squared norm 25
    X[1, 2] += [0.0, -1.0, 0.0]  # untracked only: 0
    U = np.zeros((2, 2, 2))
    U[0, 0] = [1.0, 2.0]  # run 0: Σ‖u‖² = 5
    U[1, 1] = [-3.0, 0.0]  # run 1: 9
    cost = QuadraticCost(np.eye(3), np.eye(2), np.eye(3))
    m = closed_loop_metrics(X, U, R, cost, tracked=(0, 2))
    assert m["rmse"] == pytest.approx(np.sqrt(25.0 / 6.0), rel=1e-12)  # mean over 2 runs × 3 samples
    assert m["control_effort"] == pytest.approx((5.0 + 9.0) / 2.0, rel=1e-12)
    # eq. (2) on the error x − r (all states), averaged over runs: run 0: 74 + 5; run 1: 1 (terminal) + 9
    assert m["cl_cost"] == pytest.approx(((74.0 + 5.0) + (1.0 + 9.0)) / 2.0, rel=1e-12)
    everything = closed_loop_metrics(X, U, R, cost)
    assert everything["rmse"] == pytest.approx(np.sqrt((74.0 + 1.0) / 6.0), rel=1e-12)
