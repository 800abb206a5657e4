"""The box QP's answers to the last bit: the compiled active-set loop (``spc_cli.kernels.box_qp_active_set``) does
the textbook arithmetic in its order, and an interior-point answer that is not polished
(``spc_cli.box_qp.solve_box_qp``) reports active the bounds it is within ``ACTIVE_TOL`` of, strictly."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from spc_cli import kernels
from spc_cli.box_qp import ACTIVE_TOL, box_qp_active_set, solve_box_qp
from tests.support.reference_implementations import python_box_qp_active_set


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
    assert result.status == "Solved" and result.exact is False and result.solution is not None
    np.testing.assert_array_equal(result.u, answer)
    np.testing.assert_array_equal(result.at_lo, [False, True, False, False, False, False])
    np.testing.assert_array_equal(result.at_hi, [True, False, False, False, False, False])


def test_the_compiled_active_set_loop_does_the_textbook_arithmetic_in_its_order_bit_for_bit():
    """Its loops run independent entries innermost (so that they vectorize); every entry must still be the sum of
    the row-by-row textbook loops, term for term in order: a reordered sum moves last bits, and a number whose
    bits depend on how a loop was written does not reproduce."""
    rng = np.random.default_rng(3)
    settled = 0
    for trial in range(60):
        d = int(rng.choice([1, 2, 5, 12, 24]))
        M = rng.standard_normal((d, d))
        H = M @ M.T / d + np.eye(d) * rng.uniform(1e-9, 1.0)
        if trial % 3 == 0:
            H = H + 1e-3 * rng.standard_normal((d, d))  # not exactly symmetric: H[i, j] and H[j, i] both read
        if trial % 11 == 0:
            H = -H  # not positive definite: the loop gives up
        g = rng.standard_normal(d) * rng.uniform(0.1, 10.0)
        lo, hi = -rng.uniform(0.1, 2.0, d), rng.uniform(0.1, 2.0, d)
        problem = (H, g, lo, hi, rng.random(d) < 0.3, rng.random(d) < 0.3, int(rng.choice([1, 3, 4 * d])))
        ok, u, at_lo, at_hi = kernels.box_qp_active_set(*problem)
        ok_ref, u_ref, at_lo_ref, at_hi_ref = python_box_qp_active_set(*problem)
        assert ok == ok_ref, trial
        np.testing.assert_array_equal(u, u_ref, err_msg=f"trial {trial}")
        np.testing.assert_array_equal(at_lo, at_lo_ref)
        np.testing.assert_array_equal(at_hi, at_hi_ref)
        settled += ok
    assert 20 < settled < 60  # settled, truncated and indefinite problems all among them


def test_a_polished_interior_point_answer_is_the_exact_optimum_under_the_interior_points_status():
    rng = np.random.default_rng(5)
    M = rng.standard_normal((6, 6))
    H, g = M @ M.T + 0.5 * np.eye(6), 4.0 * rng.standard_normal(6)
    lo, hi = -np.full(6, 0.5), np.full(6, 0.5)
    unconstrained = -np.linalg.solve(H, g)
    exact = box_qp_active_set(H, g, lo, hi, unconstrained < lo, unconstrained > hi, 100)
    assert exact is not None and (exact[1] | exact[2]).sum() >= 2  # two bounds or more bind at the optimum
    near = exact[0] + 1e-9 * rng.standard_normal(6)  # an interior-point answer: the optimum to its tolerance
    result = solve_box_qp(
        unconstrained,
        lo,
        hi,
        lambda: (H, g),
        lambda: SimpleNamespace(U=near.reshape(-1, 1), status="Solved"),
        active_set=False,
        polish=True,
    )
    assert result.status == "Solved" and result.exact is True and result.solution.U is not None
    np.testing.assert_array_equal(result.u, exact[0])  # the KKT point of the same active set, to the last bit
    np.testing.assert_array_equal(result.at_lo, exact[1])
    np.testing.assert_array_equal(result.at_hi, exact[2])
