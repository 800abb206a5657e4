"""What a closed loop reports besides its flights: Clarabel's solve time summed over every QP, a failure's
status and step, the fallback input of exactly the runs that failed, and the states the quadrotor's RMSE
reads (its position)."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.errors import SolverError
from spc_cli.mpc import LinearMPC
from spc_cli.systems import build_task
from tests.support.common import ROOT
from tests.test_linear_closed_loop import benchmark, scenario_batch


def test_the_reported_solve_time_is_the_sum_over_every_qp(monkeypatch):
    theta, x0, W, _ = scenario_batch(benchmark())
    cases = [(x0[r], W[r]) for r in range(3)]
    times = []
    solve_qp = LinearMPC.solve_qp

    def recording(self, *args):
        solution = solve_qp(self, *args)
        times.append(solution.solve_time_s)
        return solution

    monkeypatch.setattr(LinearMPC, "solve_qp", recording)
    batch = benchmark().closed_loop(theta, cases)
    assert len(times) == 3 * 12 and batch.solve_time_s == pytest.approx(sum(times), rel=1e-12)
    assert benchmark(bounds=None, fast_path=True).closed_loop(theta, cases).solve_time_s == 0.0  # no QP solved


def failing(monkeypatch, at_call):
    solve_qp = LinearMPC.solve_qp
    calls = [0]

    def maybe_failing(self, *args):
        calls[0] += 1
        if calls[0] == at_call:
            raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")
        return solve_qp(self, *args)

    monkeypatch.setattr(LinearMPC, "solve_qp", maybe_failing)


def test_a_failure_names_its_status_and_step_and_only_its_run_falls_back(monkeypatch):
    theta, x0, W, _ = scenario_batch(benchmark())
    cases = [(x0[r], W[r]) for r in range(3)]
    clean = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    failing(monkeypatch, 5)  # step 1, run 1
    with pytest.raises(SolverError) as error:
        benchmark().closed_loop(theta, cases)
    assert (error.value.status, error.value.step) == ("MaxIterations", 1)
    failing(monkeypatch, 5)
    held = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    for r in (0, 2):  # the runs that did not fail fly as without the failure
        np.testing.assert_allclose(held.flights[r].U, clean.flights[r].U, atol=1e-12)
    failing(monkeypatch, 2)  # step 0, run 1: no last input yet, the zero plan's input (0)
    first = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    np.testing.assert_array_equal(first.flights[1].U[0], np.zeros(2))
    assert first.failures == [{"run": 1, "status": "MaxIterations", "step": 0}]


def test_the_quadrotors_rmse_reads_its_position():
    task = build_task(load_config(ROOT / "configs" / "smoke-quadrotor.yaml"))
    assert [task.state_names[i] for i in task.tracked] == ["px", "py", "pz"]
