"""The MPC's bounded plan from its unconstrained one (``spc_cli.mpc.LinearMPC.bounded_plan``) at its edges: an MPC
without input bounds answers with the unconstrained plan itself, and one with bounds refuses a step that gives only
one of them."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.box_qp import UNCONSTRAINED
from spc_cli.errors import ShapeError
from spc_cli.lq import QuadraticCost
from spc_cli.mpc import LinearMPC

A, B = np.array([[1.1, 0.1], [0.0, 0.9]]), np.array([[0.0], [1.0]])
COST = QuadraticCost(np.eye(2), 0.1 * np.eye(1), np.eye(2))
HORIZON = 4


def test_without_input_bounds_the_bounded_plan_is_the_unconstrained_plan():
    mpc = LinearMPC(A, B, COST, HORIZON, with_bounds=False, fast_path=True)
    plan = np.linspace(-5.0, 5.0, HORIZON)  # any plan: nothing bounds it
    result = mpc.bounded_plan(plan, np.zeros(2), None, None, None)
    assert result.status == UNCONSTRAINED and result.exact
    np.testing.assert_array_equal(result.u, plan)
    assert not result.at_lo.any() and not result.at_hi.any()


@pytest.mark.parametrize("missing", ["u_lower", "u_upper"])
def test_with_input_bounds_a_step_that_gives_only_one_bound_is_refused(missing):
    mpc = LinearMPC(A, B, COST, HORIZON, with_bounds=True, fast_path=True)
    bounds = {"u_lower": -np.ones(1), "u_upper": np.ones(1), missing: None}
    with pytest.raises(ShapeError, match="needs u_lower and u_upper"):
        mpc.bounded_plan(np.zeros(HORIZON), np.zeros(2), None, bounds["u_lower"], bounds["u_upper"])
