"""The closed loop's warm starts of the exact active-set step (``spc_cli.mpc.WarmStarts``): the next step's guess
is the last active set shifted one step, a Clarabel answer forgets it, a step that binds nothing keeps it; and the
bounded plan's refusal without the fast path."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.box_qp import ACTIVE_SET, UNCONSTRAINED, BoxQPResult
from spc_cli.errors import ShapeError
from spc_cli.lq import QuadraticCost
from spc_cli.mpc import LinearMPC, WarmStarts

N, M = 3, 2  # horizon steps, inputs per step: guesses of N M = 6 bounds


def answer(status: str, at_lo: list[bool], at_hi: list[bool]) -> BoxQPResult:
    return BoxQPResult(
        u=np.zeros(N * M), at_lo=np.array(at_lo), at_hi=np.array(at_hi), status=status, exact=True
    )  # fmt: skip


AT_LO = [True, False, False, True, True, False]
AT_HI = [False, True, False, False, False, True]


def test_the_next_guess_is_the_last_active_set_shifted_one_step_the_new_last_step_free():
    warm = WarmStarts()
    assert warm.guess(0, M) is None  # no step yet: the bounds the unconstrained plan violates
    warm.record(0, answer(ACTIVE_SET, AT_LO, AT_HI))
    at_lo, at_hi = warm.guess(0, M)
    assert at_lo.dtype == np.bool_ and at_hi.dtype == np.bool_  # a set of bounds, as box_qp takes it
    np.testing.assert_array_equal(at_lo, AT_LO[M:] + [False] * M)
    np.testing.assert_array_equal(at_hi, AT_HI[M:] + [False] * M)


def test_a_clarabel_answer_forgets_its_runs_set_and_a_step_that_binds_nothing_keeps_it():
    warm = WarmStarts()
    for run in (0, 1, 2):
        warm.record(run, answer(ACTIVE_SET, AT_LO, AT_HI))
    kept = warm.guess(0, M)
    warm.record(0, answer(UNCONSTRAINED, [False] * 6, [False] * 6))
    warm.record(1, answer("Solved", [False] * 6, [True] * 6))  # Clarabel's status
    for got, expected in zip(warm.guess(0, M), kept, strict=True):
        np.testing.assert_array_equal(got, expected)
    assert warm.guess(1, M) is None
    assert warm.guess(2, M) is not None  # the other runs' sets are their own


def test_a_bounded_plan_without_the_fast_path_is_refused_naming_it():
    cost = QuadraticCost(np.eye(1), np.eye(1), np.eye(1))
    mpc = LinearMPC(np.eye(1), np.eye(1), cost, 2, fast_path=False)
    with pytest.raises(ShapeError, match="needs the fast path; enable fast_path"):
        mpc.bounded_plan(np.zeros(2), np.zeros(1), None, -np.ones(1), np.ones(1))
