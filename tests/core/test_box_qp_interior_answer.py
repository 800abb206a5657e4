"""The box QP's interior-point answer when it is not polished (``spc_cli.box_qp.solve_box_qp``): the bounds it
reports active are those the answer is within ``ACTIVE_TOL`` of, strictly, at each input's own bound."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from spc_cli.box_qp import ACTIVE_TOL, solve_box_qp


def _unreachable():
    raise AssertionError("an unpolished interior-point answer without the active-set method needs no H or g")


def test_an_unpolished_interior_point_answer_reports_the_bounds_within_the_tolerance_strictly():
    lo = np.array([-1.0, -1.0, 0.0, -1.0, -2.0, -1.0])
    hi = np.array([1.0, 1.0, 1.0, 1.0, 3.0, 0.0])
    answer = np.array(
        [
            1.0 - 0.5 * ACTIVE_TOL,  # within the tolerance of its upper bound
            -1.0 + 0.5 * ACTIVE_TOL,  # within the tolerance of its lower bound (-1: v + lo would be about -2)
            ACTIVE_TOL,  # exactly the tolerance from its lower bound 0: not within it (strictly)
            0.25,  # inside
            3.0 - 2.0 * ACTIVE_TOL,  # twice the tolerance from its upper bound
            -ACTIVE_TOL,  # exactly the tolerance from its upper bound 0: not within it
        ]
    )
    unconstrained = np.array([2.0, -3.0, 0.5, 0.25, 0.0, 0.0])  # beyond two bounds: the interior-point solve answers
    assert abs(answer[2] - lo[2]) == ACTIVE_TOL == abs(answer[5] - hi[5])  # the edge cases are exact in floating point
    result = solve_box_qp(
        unconstrained,
        lo,
        hi,
        _unreachable,
        lambda: SimpleNamespace(U=answer.reshape(-1, 1), status="Solved"),
        active_set=False,
        polish=False,
    )
    assert result.status == "Solved" and not result.exact and result.solution is not None
    np.testing.assert_array_equal(result.u, answer)
    np.testing.assert_array_equal(result.at_lo, [False, True, False, False, False, False])
    np.testing.assert_array_equal(result.at_hi, [True, False, False, False, False, False])
