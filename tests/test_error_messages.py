"""The core's refusals say what is wrong in one line (shapes, an indefinite Riccati step, an
unsolved QP), the full model names its parameters by entry, and the DARE weight is python-control's."""

from __future__ import annotations

import control
import numpy as np
import pytest

from spc_cli.errors import NumericalError, ShapeError, SolverError
from spc_cli.lq import QuadraticCost, costate, dare_terminal_weight, lq_cost, riccati_factor, rollout, solve_affine_lq
from spc_cli.mpc import LinearMPC
from spc_cli.surrogates import ScenarioSet
from spc_cli.systems import full_linear_model

A = np.array([[1.0, 0.1], [0.0, 0.9]])
B = np.array([[0.0], [0.1]])
COST = QuadraticCost(np.eye(2), np.eye(1), np.eye(2))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: lq_cost(np.zeros((3, 2)), np.zeros((1, 2, 1)), COST), r"^cost needs X \(N, T\+1, n\) and U"),
        (lambda: lq_cost(np.zeros((2, 3, 2)), np.zeros((1, 2, 1)), COST), r"got \(2, 3, 2\), \(1, 2, 1\)$"),
        (lambda: costate(A, np.zeros((3, 2)), COST), r"^costate needs X \(N, T\+1, n\) and A \(n, n\)"),
        (lambda: riccati_factor(np.eye(3), B, COST, 4), r"^A must be \(2, 2\) to match B \(2, 1\), got \(3, 3\)$"),
        (lambda: rollout(A, np.zeros((2, 2)), np.zeros((1, 2)), np.zeros((1, 3, 1))), r"^rollout needs A \(2, 2\)"),
        (lambda: rollout(A, B, np.zeros((1, 2)), np.zeros((1, 3, 1)), np.zeros((1, 3))), r"^disturbances must be"),
        (lambda: rollout(A, B, np.zeros((1, 2)), np.zeros((1, 3, 1)), np.zeros((3, 2, 1))), r"^disturbances must be"),
        (
            lambda: solve_affine_lq(riccati_factor(A, B, COST, 3), np.zeros((1, 2)), w=np.zeros((4, 2))),
            r"^disturbance must be \(T=3, n=2\)",
        ),  # fmt: skip
        (
            lambda: solve_affine_lq(riccati_factor(A, B, COST, 3), np.zeros((1, 3))),
            r"^initial states must be \(N, n=2\)",
        ),
        (
            lambda: solve_affine_lq(riccati_factor(A, B, COST, 3), np.zeros((1, 2)), r=np.zeros((1, 2, 1))),
            r"^linear input term must be \(N=1, T=3, m=1\)",
        ),  # fmt: skip
        (lambda: LinearMPC(np.eye(3), B, COST, 4), r"^MPC: A \(3, 3\) does not match B \(2, 1\)$"),
        (lambda: LinearMPC(A, B, COST, 4, fast_path=False, active_set=True), "^MPC: the exact active-set step starts"),
        (lambda: ScenarioSet(x0=np.zeros((2, 3)), W=np.zeros((2, 4, 2))), r"^scenarios need x0 \(N, n\) and W"),
    ],
)
def test_a_wrong_shape_is_refused_in_one_line_naming_it(call, message):
    with pytest.raises(ShapeError, match=message):
        call()


def test_an_indefinite_riccati_step_is_named():
    indefinite = QuadraticCost(np.eye(2), -np.eye(1), np.eye(2))
    with pytest.raises(NumericalError, match=r"^Riccati step t=0: R \+ B'SB is not positive definite$"):
        riccati_factor(A, B, indefinite, 1)  # one step: the failure is at t = 0


def test_an_unsolved_qp_names_its_status():
    infeasible = LinearMPC(A, B, COST, 3)
    with pytest.raises(SolverError, match="^MPC QP not solved: status ") as error:
        infeasible.solve_qp(np.zeros(2), None, np.ones((3, 1)), -np.ones((3, 1)))  # lower above upper
    assert error.value.status != "Solved"


def test_the_full_model_names_each_entry_by_row_and_column():
    names = full_linear_model(2, 3).names
    assert names == ("A[0,0]", "A[0,1]", "A[1,0]", "A[1,1]", "B[0,0]", "B[0,1]", "B[0,2]", "B[1,0]", "B[1,1]", "B[1,2]")


def test_the_dare_weight_is_python_controls_solution():
    P, _, _ = control.dare(A, B, np.eye(2), np.eye(1))
    np.testing.assert_allclose(dare_terminal_weight(A, B, np.eye(2), np.eye(1)), P, rtol=1e-10)
