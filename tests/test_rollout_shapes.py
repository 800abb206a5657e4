"""rollout takes one (T, m) input sequence for every initial state, as its docstring says, and the same
states as an (N, T, m) batch of it; eq. (2)'s cost refuses 2-D states whose sizes happen to fit."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import ShapeError
from spc_cli.lq import QuadraticCost, lq_cost, rollout

A = np.array([[1.0, 0.1], [0.0, 0.9]])
B = np.array([[0.0], [0.1]])


def test_one_input_sequence_serves_every_initial_state():
    x0 = np.array([[1.0, 0.0], [0.0, -1.0]])
    U = np.array([[0.5], [-0.2], [0.1]])
    shared = rollout(A, B, x0, U)
    batched = rollout(A, B, x0, np.stack([U, U]))
    np.testing.assert_array_equal(shared, batched)
    assert shared.shape == (2, 4, 2)


def test_the_cost_refuses_two_dimensional_states():
    cost = QuadraticCost(np.eye(2), np.eye(1), np.eye(2))
    with pytest.raises(ShapeError, match=r"^cost needs X \(N, T\+1, n\) and U \(N, T, m\)"):
        lq_cost(np.zeros((1, 3)), np.zeros((1, 2, 1)), cost)
