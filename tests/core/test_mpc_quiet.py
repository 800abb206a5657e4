"""The MPC's interior-point solves print nothing (``spc_cli.mpc.LinearMPC``): Clarabel is built quiet, so a closed
loop of thousands of QPs leaves a stage's own progress and summary lines alone on the terminal."""

from __future__ import annotations

import numpy as np

from spc_cli.lq import QuadraticCost
from spc_cli.mpc import LinearMPC

A, B = np.array([[1.1, 0.1], [0.0, 0.9]]), np.array([[0.0], [1.0]])
COST = QuadraticCost(np.eye(2), 0.1 * np.eye(1), np.eye(2))
HORIZON = 4


def test_a_clarabel_solve_writes_nothing_to_stdout_or_stderr(capfd):
    mpc = LinearMPC(A, B, COST, HORIZON, with_bounds=True)  # every step by Clarabel
    lo, hi = -0.2 * np.ones((HORIZON, 1)), 0.2 * np.ones((HORIZON, 1))
    capfd.readouterr()  # whatever building it printed is the next assertion's
    sol = mpc.solve_qp(np.array([3.0, -1.0]), None, lo, hi)  # the bounds bind: a real interior-point solve
    assert sol.status == "Solved" and sol.iterations > 0
    out, err = capfd.readouterr()
    assert out == "" and err == ""
