"""The linear benchmark's closed loop against a direct loop, and the closed-loop metrics on hand-made runs.

The direct loop solves the MPC's QP with Clarabel at every step from the plant's state, applies the first
input, and steps ``x+ = A x + B u + w`` by hand: the benchmark's receding horizon, its preview (W̄ over
the flight, zero past it) and its bounds must give the same flight.
"""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import SolverError
from spc_cli.lq import QuadraticCost
from spc_cli.mpc import ACTIVE_SET, UNCONSTRAINED, LinearMPC
from spc_cli.systems.linear import AR1Disturbance, LinearBenchmark, LinearPlant
from spc_cli.systems.quadrotor import WindCondition

A_TRUE = np.array([[1.02, 0.10, 0.0], [0.0, 0.97, 0.12], [0.04, 0.0, 0.94]])


B_TRUE = np.array([[0.0, 0.06], [0.10, 0.0], [0.02, 0.10]])


COST = QuadraticCost(np.diag([1.0, 0.5, 2.0]), np.diag([0.3, 0.2]), 3.0 * np.eye(3))


T, N = 12, 4


def benchmark(n_closed_loop=3, bounds=0.4, **options) -> LinearBenchmark:
    plant = LinearPlant(A_TRUE, B_TRUE, AR1Disturbance(np.array([0.05, -0.02, 0.0]), 0.05, 0.5), x0_std=1.0)
    return LinearBenchmark(
        plant=plant,
        cost=COST,
        horizon=T,
        excitation_std=0.1,
        n_deploy=4,
        mpc_horizon=N,
        n_closed_loop=n_closed_loop,
        u_bounds=None if bounds is None else (-bounds * np.ones(2), bounds * np.ones(2)),
        **{"fast_path": False, "dob_window": 3, **options},
    )


def direct_loop(theta, x0, W, mode, w_bar, bounds=0.4, window=3):
    """The receding horizon written out: ``preview`` plans with W̄ (zero past the flight), ``dob`` with the mean
    of the last ``window`` one-step residuals of the model held over the horizon, ``none`` with nothing."""
    A, B = theta[:9].reshape(3, 3), theta[9:].reshape(3, 2)
    mpc = LinearMPC(A, B, COST, N, with_bounds=bounds is not None)
    lo, hi = (None, None) if bounds is None else (-bounds * np.ones(2), bounds * np.ones(2))
    padded = np.vstack([w_bar, np.zeros((N, 3))])
    x, X, U, residuals = x0.copy(), [x0.copy()], [], []
    for t in range(T):
        if mode == "preview":
            preview = padded[t : t + N]
        elif mode == "dob":
            if t > 0:
                residuals.append(X[t] - A @ X[t - 1] - B @ U[t - 1])
            estimate = np.mean(residuals[-window:], axis=0) if residuals else np.zeros(3)
            preview = np.tile(estimate, (N, 1))
        else:
            preview = None
        u = mpc.solve_qp(x, preview, lo, hi).U[0]
        x = A_TRUE @ x + B_TRUE @ u + W[t]
        X.append(x)
        U.append(u)
    return np.array(X), np.array(U)


def scenario_batch(task, seed=0):
    rng = np.random.default_rng(seed)
    theta = np.concatenate([A_TRUE.ravel(), B_TRUE.ravel()]) + 0.02 * rng.normal(size=15)  # a wrong model
    x0 = 2.0 * rng.normal(size=(3, 3))
    W = task.plant.sample_disturbances(rng, 3, T)
    return theta, x0, W, W.mean(axis=0)


@pytest.mark.parametrize("mode", ["none", "preview", "dob"])
@pytest.mark.parametrize("bounds", [0.4, None], ids=["bounded", "unbounded"])
def test_the_closed_loop_is_the_receding_horizon_of_the_qp_on_the_plant(mode, bounds):
    task = benchmark(bounds=bounds)
    theta, x0, W, w_bar = scenario_batch(task)
    batch = task.closed_loop(theta, [(x0[r], W[r]) for r in range(3)], mode=mode, w_bar=w_bar)
    binds = any(np.any(np.isclose(np.abs(f.U), 0.4)) for f in batch.flights)
    assert binds == (bounds is not None)  # a bound binds somewhere, and only when there is one
    for r, flight in enumerate(batch.flights):
        X, U = direct_loop(theta, x0[r], W[r], mode, w_bar, bounds)
        np.testing.assert_allclose(flight.X, X, atol=1e-6)
        np.testing.assert_allclose(flight.U, U, atol=1e-6)
        np.testing.assert_array_equal(flight.E, flight.X)  # regulation: the error is the state
    assert len(batch.flights) == 3 and batch.failures == []


def test_the_nominal_condition_is_the_only_one_a_linear_benchmark_has():
    task = benchmark()
    theta, x0, W, _ = scenario_batch(task)
    plain = task.closed_loop(theta, [(x0[0], W[0])])
    nominal = task.closed_loop(theta, [(x0[0], W[0])], condition=WindCondition("nominal"))
    np.testing.assert_array_equal(nominal.flights[0].X, plain.flights[0].X)
    with pytest.raises(ValueError, match="^linear benchmarks have no wind conditions$"):  # refused, not ignored
        task.closed_loop(theta, [(x0[0], W[0])], condition=WindCondition("wind-2", wind_scale=2.0))


def test_the_statuses_say_which_path_solved_each_qp():
    theta, x0, W, w_bar = scenario_batch(benchmark())
    cases = [(x0[r], W[r]) for r in range(3)]
    clarabel = benchmark().closed_loop(theta, cases).statuses
    exact = benchmark(fast_path=True, exact_active_set=True).closed_loop(theta, cases).statuses
    fast = benchmark(fast_path=True).closed_loop(theta, cases).statuses
    assert set(clarabel) == {"Solved"} and sum(clarabel.values()) == 3 * T
    assert set(exact) == {UNCONSTRAINED, ACTIVE_SET} and sum(exact.values()) == 3 * T
    assert set(fast) == {UNCONSTRAINED, "Solved"} and fast[UNCONSTRAINED] == exact[UNCONSTRAINED]


def test_the_failure_policy_reaches_the_closed_loop(monkeypatch):
    theta, x0, W, w_bar = scenario_batch(benchmark())
    solve_qp = LinearMPC.solve_qp
    calls = [0]

    def failing_at_the_fifth(self, *args):
        calls[0] += 1
        if calls[0] == 5:
            raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")
        return solve_qp(self, *args)

    monkeypatch.setattr(LinearMPC, "solve_qp", failing_at_the_fifth)
    held = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, [(x0[r], W[r]) for r in range(3)])
    assert held.failures == [{"run": 1, "status": "MaxIterations", "step": 1}]
    np.testing.assert_array_equal(held.flights[1].U[1], held.flights[1].U[0])  # the last input held
    calls[0] = 0
    with pytest.raises(SolverError, match="at time step 1"):
        benchmark().closed_loop(theta, [(x0[r], W[r]) for r in range(3)])


def test_the_closed_loop_cases_are_the_first_scenarios_up_to_the_configured_count():
    rng = np.random.default_rng(1)
    x0, W = rng.normal(size=(5, 3)), rng.normal(size=(5, T, 3))
    for wanted, got in ((2, 2), (9, 5)):
        cases = benchmark(n_closed_loop=wanted).closed_loop_cases(None, (x0, W))
        assert len(cases) == got
        for r, (x, w) in enumerate(cases):
            np.testing.assert_array_equal(x, x0[r])
            np.testing.assert_array_equal(w, W[r])
