"""The quadrotor's closed loop under each disturbance treatment against the loop written out step by step,
and the settings that reach it: the wind condition, the QP path, the solver-failure policy.

The written-out loop: at each step the wind estimate over the window t..t+N (``preview``: W̄'s wind rows,
held at its last row past the flight; ``dob``: the mean of the last ``dob_window`` one-step residuals of the
model, minus its reference term), the references shifted to cancel it, the QP solved by Clarabel, the first
input applied to the plant for one step.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.errors import SolverError
from spc_cli.mpc import ACTIVE_SET, UNCONSTRAINED, LinearMPC
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import Wind, WindCondition
from tests.support.common import ROOT


@pytest.fixture(scope="module")
def task():
    return build_task(load_config(ROOT / "configs" / "smoke-quadrotor.yaml"))


@pytest.fixture(scope="module")
def w_bar(task):
    X, U, R = task.collect(np.random.default_rng(4), 3)
    E, dU = task.model_coordinates(X, U, R)
    return (E[:, 1:] - task.model.predict(task.theta_nominal, E, dU)).mean(axis=0)


def written_out_loop(task, theta, x0, mode, w_bar):
    A, B = task.model.matrices(theta)
    N, T = task.mpc_horizon, task.horizon
    drift = task.model.drift(A, B, T + N)
    mpc = LinearMPC(A, B, task.cost, N, with_bounds=True, fast_path=False)
    padded = np.zeros((task.r.shape[0], 8))
    if mode != "dob":
        rows = list(task.disturbance_rows_of(mode))
        padded[:T, rows] = w_bar[:, rows]
        padded[T:, rows] = w_bar[T - 1, rows]  # past the flight: the last row held
    x, X, U, residuals, previous = x0[None], [x0], [], [], None
    for t in range(T):
        e = x - task.r[t]
        if mode == "dob":
            if previous is not None:
                e_prev, du_prev = previous
                residuals.append(e - e_prev @ A.T - du_prev @ B.T - drift[t - 1])
            estimate = np.mean(residuals[-task.dob_window :], axis=0) if residuals else np.zeros((1, 8))
            window = np.repeat(estimate[:, None], N + 1, axis=1)
        else:
            window = padded[None, t : t + N + 1]
        r_w, u_ff_w, preview = task.shifted_references(A, B, window, t)
        plan = mpc.solve_qp(x[0] - r_w[0, 0], preview[0], task.u_lower - u_ff_w[0], task.u_upper - u_ff_w[0])
        u = np.clip(u_ff_w[0, 0] + plan.U[0], task.u_lower, task.u_upper)
        previous = (e, (u - task.u_ff[t])[None])
        x = task.plant.step(x, u[None], t * task.plant.params.dt_s)
        X.append(x[0])
        U.append(u)
    return np.array(X), np.array(U)


@pytest.mark.parametrize("mode", ["preview", "preview-full", "dob"])
def test_each_treatment_is_its_loop_written_out(task, w_bar, mode):
    theta = task.theta_nominal
    x0 = task.r[0] + np.array([0.05, -0.04, 0.02, 0.0, 0.01, 0.0, 0.0, 0.0])
    flight = task.closed_loop(theta, [x0], mode=mode, w_bar=w_bar).flights[0]
    X, U = written_out_loop(task, theta, x0, mode, w_bar)
    np.testing.assert_allclose(flight.X, X, atol=1e-6)
    np.testing.assert_allclose(flight.U, U, atol=1e-6)


def test_a_wind_condition_flies_its_wind(task):
    x0 = task.r[0].copy()
    doubled = dataclasses.replace(
        task,
        plant=dataclasses.replace(
            task.plant, wind=Wind(*(2.0 * f if k < 2 else f for k, f in enumerate(task.plant.wind.fields())))
        ),
    )
    under = task.closed_loop(task.theta_nominal, [x0], condition=WindCondition("wind-2", wind_scale=2.0))
    expected = doubled.closed_loop(task.theta_nominal, [x0])
    np.testing.assert_allclose(under.flights[0].X, expected.flights[0].X, atol=1e-12)
    nominal = task.closed_loop(task.theta_nominal, [x0])
    assert np.abs(nominal.flights[0].X - under.flights[0].X).max() > 1e-3


def test_the_statuses_say_which_path_solved_each_qp(task):
    x0 = [task.r[0], task.r[0] + 0.05]
    clarabel = dataclasses.replace(task, fast_path=False).closed_loop(task.theta_nominal, x0).statuses
    exact = dataclasses.replace(task, fast_path=True, exact_active_set=True).closed_loop(task.theta_nominal, x0)
    assert set(clarabel) == {"Solved"} and sum(clarabel.values()) == 2 * task.horizon
    assert set(exact.statuses) <= {UNCONSTRAINED, ACTIVE_SET} and sum(exact.statuses.values()) == 2 * task.horizon


def test_the_failure_policy_reaches_the_closed_loop(task, monkeypatch):
    solve_qp = LinearMPC.solve_qp
    calls = [0]

    def failing_at_the_third(self, *args):
        calls[0] += 1
        if calls[0] == 3:
            raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")
        return solve_qp(self, *args)

    monkeypatch.setattr(LinearMPC, "solve_qp", failing_at_the_third)
    slow = dataclasses.replace(task, fast_path=False)
    held = dataclasses.replace(slow, on_solver_failure="hold-last-input").closed_loop(task.theta_nominal, [task.r[0]])
    assert held.failures == [{"run": 0, "status": "MaxIterations", "step": 2}]
    np.testing.assert_array_equal(held.flights[0].U[2], held.flights[0].U[1])
    calls[0] = 0
    with pytest.raises(SolverError, match="at time step 2"):
        slow.closed_loop(task.theta_nominal, [task.r[0]])
