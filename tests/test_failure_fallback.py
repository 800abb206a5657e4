"""On a solver failure only the failed run falls back to its last input: the other runs of the batch fly
exactly as without the failure (inputs inside their bounds, so a held input would show)."""

from __future__ import annotations

import numpy as np

from tests.test_closed_loop_bookkeeping import failing
from tests.test_linear_closed_loop import benchmark, scenario_batch


def test_only_the_failed_run_holds_its_input(monkeypatch):
    theta, x0, W, _ = scenario_batch(benchmark())
    cases = [(0.05 * x0[r], 0.2 * W[r]) for r in range(3)]  # small starts and noise: no input at its bound
    clean = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    assert all(np.abs(f.U).max() < 0.39 for f in clean.flights)
    failing(monkeypatch, 5)  # step 1, run 1
    held = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    assert held.failures == [{"run": 1, "status": "MaxIterations", "step": 1}]
    np.testing.assert_array_equal(held.flights[1].U[1], held.flights[1].U[0])
    assert np.abs(held.flights[1].U[1] - clean.flights[1].U[1]).max() > 1e-6  # holding changed run 1
    for r in (0, 2):
        np.testing.assert_allclose(held.flights[r].U, clean.flights[r].U, rtol=0, atol=1e-12)
