"""The box QP (spc_cli/box_qp.py): DiffCtrl's exact solution and the one cascade the MPC and DiffCtrl share,
against Clarabel and a known answer, the compiled active-set method against its NumPy loop, and the closed
loop's warm starts."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli import box_qp
from spc_cli.box_qp import UNCONSTRAINED, box_qp_active_set, solve_box_qp
from spc_cli.diffctrl import box_qp_solution
from spc_cli.errors import NumericalError, ShapeError
from spc_cli.lq import QuadraticCost, riccati_factor, solve_affine_lq
from spc_cli.mpc import ACTIVE_SET, LinearMPC, WarmStarts, first_inputs
from spc_cli.systems import AR1Disturbance, LinearPlant

# ---- DiffCtrl's exact box-QP solution (``box_qp_solution``) against Clarabel, on every path it takes.
#
# The paths: the unconstrained Riccati plan when it is feasible; the active-set method from the bounds
# that plan violates; and, when that does not settle, Clarabel's active set polished by the same method.
# Each is checked against Clarabel's own solution of the same QP (an independent interior-point solver),
# with bounds that bind on one side only, and without a disturbance preview.


HORIZON = 6  # the horizon, different from the number of inputs (2) so a swapped shape shows


def clarabel_plan(A, B, cost, x0, w, lower, upper):
    return LinearMPC(A, B, cost, HORIZON).solve_qp(x0, w, lower, upper).U


def unconstrained_plan(A, B, cost, x0, w):
    U, _ = solve_affine_lq(riccati_factor(A, B, cost, HORIZON), x0[None, :], w=w)
    return U[0]


@pytest.fixture
def problem(small_problem):
    A, B, cost, scenarios = small_problem
    return A, B, cost, 3 * scenarios.x0[0], scenarios.W[0, :HORIZON]


def test_a_feasible_unconstrained_plan_is_returned_with_no_bound_active(problem):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    wide = np.abs(free).max() + 1.0
    for lower, upper in [(None, None), (-wide * np.ones((HORIZON, 2)), wide * np.ones((HORIZON, 2)))]:
        U, active = box_qp_solution(A, B, cost, x0, w, lower, upper)
        np.testing.assert_allclose(U, free, rtol=1e-12, atol=1e-12)
        assert active.shape == (HORIZON, 2) and active.dtype == bool and not active.any()


def test_the_horizon_comes_from_the_bounds_without_a_preview(problem):
    A, B, cost, x0, _ = problem
    free = unconstrained_plan(A, B, cost, x0, None)
    lower, upper = np.full((HORIZON, 2), np.quantile(free, 0.3)), np.full((HORIZON, 2), free.max() + 10.0)
    U, active = box_qp_solution(A, B, cost, x0, None, lower, upper)
    assert U.shape == (HORIZON, 2) and active.shape == (HORIZON, 2)
    assert active.any() and not active.all()
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, None, lower, upper), atol=1e-6)


def test_a_bound_binding_on_one_side_only_gives_clarabels_optimum(problem):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    # the upper bound cuts the largest inputs; the lower bound is far below every input
    lower = np.full((HORIZON, 2), free.min() - 5.0)
    upper = np.full((HORIZON, 2), np.quantile(free, 0.7))
    U, active = box_qp_solution(A, B, cost, x0, w, lower, upper)
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, w, lower, upper), atol=1e-6)
    assert np.all(U <= upper + 1e-12) and np.all(U > lower + 1.0)
    assert active.any() and not active.all()
    np.testing.assert_allclose(U[active], upper[active], atol=1e-12)  # active means at a bound, here the upper
    # and the mirror image: only the lower bound binds
    lower, upper = np.full((HORIZON, 2), np.quantile(free, 0.3)), np.full((HORIZON, 2), free.max() + 5.0)
    U, active = box_qp_solution(A, B, cost, x0, w, lower, upper)
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, w, lower, upper), atol=1e-6)
    assert active.any() and np.all(U < upper - 1.0)
    np.testing.assert_allclose(U[active], lower[active], atol=1e-12)


@pytest.mark.parametrize("pass_solver", [False, True])
def test_the_clarabel_fallback_reaches_the_same_exact_optimum(problem, monkeypatch, pass_solver):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    lower, upper = np.full((HORIZON, 2), -0.4 * np.abs(free).max()), np.full((HORIZON, 2), 0.3 * np.abs(free).max())
    direct, direct_active = box_qp_solution(A, B, cost, x0, w, lower, upper)
    assert direct_active.any() and not direct_active.all()
    monkeypatch.setattr(box_qp, "ACTIVE_SET_ITERATIONS", 0)  # the fast start never settles
    solver = LinearMPC(A, B, cost, HORIZON, with_bounds=True) if pass_solver else None
    U, active = box_qp_solution(A, B, cost, x0, w, lower, upper, mpc=solver)
    np.testing.assert_allclose(U, direct, atol=1e-12)
    np.testing.assert_array_equal(active, direct_active)
    np.testing.assert_allclose(U, clarabel_plan(A, B, cost, x0, w, lower, upper), atol=1e-6)


def test_an_active_set_that_never_settles_is_an_error_not_a_plan(problem, monkeypatch):
    A, B, cost, x0, w = problem
    free = unconstrained_plan(A, B, cost, x0, w)
    bound = 0.3 * np.abs(free).max() * np.ones((HORIZON, 2))
    monkeypatch.setattr(box_qp, "box_qp_active_set", lambda *args, **kwargs: None)
    with pytest.raises(NumericalError, match="no exact KKT point"):
        box_qp_solution(A, B, cost, x0, w, -bound, bound)


def test_one_bound_without_the_other_is_refused(problem):
    A, B, cost, x0, w = problem
    with pytest.raises(ShapeError, match="both bounds"):
        box_qp_solution(A, B, cost, x0, w, -np.ones((HORIZON, 2)), None)
    with pytest.raises(ShapeError, match="both bounds"):
        box_qp_solution(A, B, cost, x0, w, None, np.ones((HORIZON, 2)))
    with pytest.raises(ShapeError, match="horizon"):
        box_qp_solution(A, B, cost, x0, None, None, None)


def test_the_compiled_active_set_method_equals_its_numpy_loop_on_random_box_qps():
    # the compiled loop (Cholesky solves) against the NumPy one it replaced (LU solves): the same active sets, the
    # same optimum to rounding, and both None where the method does not settle
    from spc_cli.box_qp import box_qp_active_set
    from tests.support.reference_implementations import numpy_box_qp_active_set

    rng = np.random.default_rng(11)
    settled = 0
    for d in (3, 12, 40):
        for _ in range(20):
            M = rng.normal(size=(d, d))
            H = M @ M.T + 0.1 * np.eye(d)
            u_unc = 2.0 * rng.normal(size=d)
            g, lo, hi = -H @ u_unc, -np.ones(d), np.ones(d)
            ours = box_qp_active_set(H, g, lo, hi, u_unc < lo, u_unc > hi, 25)
            theirs = numpy_box_qp_active_set(H, g, lo, hi, u_unc < lo, u_unc > hi, 25)
            assert (ours is None) == (theirs is None)
            if ours is None:
                continue
            settled += 1
            np.testing.assert_array_equal(ours[1], theirs[1])
            np.testing.assert_array_equal(ours[2], theirs[2])
            np.testing.assert_allclose(ours[0], theirs[0], rtol=0, atol=1e-10)
    assert settled >= 50  # the comparison ran on most problems


# ---- The polished solution is the exact KKT point, equal to Clarabel's.


def test_box_qp_polish_is_the_exact_kkt_point(small_problem):
    A, B, cost, sc = small_problem
    lo, hi = -0.5 * np.ones((6, 2)), 0.5 * np.ones((6, 2))  # 8 of 12 inputs at a bound
    U, active = box_qp_solution(A, B, cost, 3 * sc.x0[0], sc.w_bar[:6], lo, hi)
    assert active.any() and not active.all()
    clarabel = LinearMPC(A, B, cost, 6).solve(3 * sc.x0[0], sc.w_bar[:6], lo, hi).U
    np.testing.assert_allclose(U, clarabel, atol=1e-7)
    assert np.all(U >= lo) and np.all(U <= hi)


# ---- The active-set method against a separable closed form, the KKT conditions and Clarabel.


def test_active_set_matches_the_closed_form_of_a_separable_box_qp():
    # diagonal H: the optimum is the unconstrained minimizer clipped to the box, coordinate by coordinate
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 3.0, size=12)
    g = rng.normal(size=12)
    lo, hi = -0.3 * np.ones(12), 0.4 * np.ones(12)
    u, at_lo, at_hi = box_qp_active_set(np.diag(d), g, lo, hi, np.zeros(12, bool), np.zeros(12, bool), 20)
    np.testing.assert_allclose(u, np.clip(-g / d, lo, hi), rtol=1e-14, atol=0)  # a Cholesky solve: to rounding
    np.testing.assert_array_equal(at_lo, -g / d < lo)
    np.testing.assert_array_equal(at_hi, -g / d > hi)


def test_active_set_solution_satisfies_the_kkt_conditions_and_equals_clarabel(small_problem):
    A, B, cost, sc = small_problem
    N = sc.horizon
    qp = LinearMPC(A, B, cost, N)
    fast = LinearMPC(A, B, cost, N, fast_path=True, active_set=True)
    H = fast._fast.H
    tight = 0.05 * np.ones(2)
    for i in range(sc.count):
        sol = fast.solve(3 * sc.x0[i], sc.w_bar, -tight, tight)
        u_unc = fast._fast.gain_x0 @ (3 * sc.x0[i]) + fast._fast.gain_w @ sc.w_bar.ravel()
        grad = H @ (sol.U.ravel() - u_unc)  # ∇ of ½uᵀHu + gᵀu with g = −H u_unc
        u = sol.U.ravel()
        free = (u > -tight[0]) & (u < tight[0])
        assert sol.status == ACTIVE_SET
        if free.any():
            assert np.abs(grad[free]).max() < 1e-9 * max(1.0, np.abs(grad).max())  # stationary where free
        assert np.all(grad[u <= -tight[0]] >= -1e-9) and np.all(grad[u >= tight[0]] <= 1e-9)  # multipliers' signs
        np.testing.assert_allclose(sol.U, qp.solve(3 * sc.x0[i], sc.w_bar, -tight, tight).U, atol=1e-7)


# ---- The one box-QP cascade (``spc_cli.box_qp.solve_box_qp``) that the MPC and DiffCtrl share, on a QP whose answer
# is known in closed form, and the closed loop's warm starts: each loop's own, not the solver's.
#
# The known answer: with A = 0 and diagonal B, Q, R, P the horizon-2 LQ-MPC QP separates by input and step
# (u_0 moves only x_1, weighted by Q; u_1 only x_2, weighted by P), so its box optimum is the unconstrained one
# clipped to the box, coordinate by coordinate.


N = 2
b, q, r, p = np.array([1.0, 0.5, 2.0]), np.array([1.0, 3.0, 0.5]), np.array([0.5, 1.0, 2.0]), np.array([2.0, 1.0, 4.0])
A, B = np.zeros((3, 3)), np.diag(b)
COST = QuadraticCost(np.diag(q), np.diag(r), np.diag(p))
X0 = np.array([0.3, -0.2, 0.1])  # A = 0: the plan does not depend on it
W = np.array([[2.0, -1.5, 0.8], [-1.0, 2.5, -0.6]])  # (N, n) the planned disturbance
LOWER, UPPER = -0.6 * np.ones((N, 3)), 0.5 * np.ones((N, 3))


def known_answer() -> tuple[np.ndarray, np.ndarray]:
    """The unconstrained plan (N, m) in closed form (per coordinate: ``u_k = −c b w_k / (r + c b²)``, c = q for
    k = 0 and p for k = 1) and the box optimum: it clipped to the box."""
    c = np.stack([q, p])
    free = -c * b * W / (r + c * b * b)
    return free, np.clip(free, LOWER, UPPER)


def test_the_known_answer_binds_on_both_sides_and_leaves_some_inputs_free():
    free, answer = known_answer()
    assert np.any(free < LOWER) and np.any(free > UPPER) and np.any((free > LOWER) & (free < UPPER))
    clarabel = LinearMPC(A, B, COST, N).solve_qp(X0, W, LOWER, UPPER)
    np.testing.assert_allclose(clarabel.U, answer, atol=1e-7)  # the interior-point solver agrees


def test_the_mpc_and_diffctrl_give_the_known_answer_and_clarabels_on_every_step_of_the_cascade(monkeypatch):
    free, answer = known_answer()
    clarabel = LinearMPC(A, B, COST, N).solve_qp(X0, W, LOWER, UPPER).U
    active = (answer == LOWER) | (answer == UPPER)
    # the active-set step answers (exactly, to rounding)
    mpc = LinearMPC(A, B, COST, N, fast_path=True, active_set=True).solve(X0, W, LOWER, UPPER)
    U, found = box_qp_solution(A, B, COST, X0, W, LOWER, UPPER)
    assert mpc.status == ACTIVE_SET
    for plan in (mpc.U, U):
        np.testing.assert_allclose(plan, answer, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(plan, clarabel, atol=1e-7)
    np.testing.assert_array_equal(found, active)
    # the active-set step does not settle: Clarabel answers the MPC as it is, and DiffCtrl polished to the exact point
    monkeypatch.setattr(box_qp, "ACTIVE_SET_ITERATIONS", 0)
    fallback = LinearMPC(A, B, COST, N, fast_path=True, active_set=True).solve(X0, W, LOWER, UPPER)
    assert fallback.status == "Solved"
    np.testing.assert_array_equal(fallback.U, clarabel)
    polished, polished_active = box_qp_solution(A, B, COST, X0, W, LOWER, UPPER)
    np.testing.assert_allclose(polished, answer, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(polished_active, active)
    # a wide box: the unconstrained plan is the answer, on both callers
    wide = 10.0 * np.ones((N, 3))
    assert LinearMPC(A, B, COST, N, fast_path=True).solve(X0, W, -wide, wide).status == UNCONSTRAINED
    np.testing.assert_allclose(box_qp_solution(A, B, COST, X0, W, -wide, wide)[0], free, rtol=1e-13, atol=1e-15)


def test_the_cascade_itself_on_a_separable_qp_with_each_step_named():
    rng = np.random.default_rng(4)
    d = rng.uniform(0.5, 3.0, size=8)
    g = rng.normal(size=8)
    lo, hi = -0.3 * np.ones(8), 0.4 * np.ones(8)
    free = -g / d
    calls = []

    def objective():
        calls.append("objective")
        return np.diag(d), g

    class Answer:  # an interior-point answer to its tolerance
        U = np.clip(free, lo, hi) + 1e-8
        status = "Solved"

    answer = Answer()

    exact = solve_box_qp(free, lo, hi, objective, lambda: answer)
    np.testing.assert_allclose(exact.u, np.clip(free, lo, hi), rtol=1e-14, atol=0)
    assert exact.status == ACTIVE_SET and exact.exact and exact.solution is None and calls == ["objective"]
    np.testing.assert_array_equal(exact.at_lo, free < lo)
    np.testing.assert_array_equal(exact.at_hi, free > hi)
    # without the active-set step: the interior-point answer as it is, or polished to the exact point
    raw = solve_box_qp(free, lo, hi, objective, lambda: answer, active_set=False)
    assert raw.status == "Solved" and not raw.exact and raw.solution is answer
    np.testing.assert_array_equal(raw.u, answer.U)
    polished = solve_box_qp(free, lo, hi, objective, lambda: answer, active_set=False, polish=True)
    assert polished.exact and polished.solution is answer
    np.testing.assert_array_equal(polished.u, exact.u)
    # no bound binds: H and g are never asked for
    calls.clear()
    inside = solve_box_qp(np.clip(free, lo, hi), lo, hi, objective, lambda: answer)
    assert inside.status == UNCONSTRAINED and not inside.at_lo.any() and not inside.at_hi.any() and not calls
    with pytest.raises(ShapeError, match="both bounds"):
        solve_box_qp(free, lo, None, objective, lambda: answer)


def test_diffctrl_still_refuses_a_qp_without_an_exact_kkt_point(monkeypatch):
    monkeypatch.setattr(box_qp, "box_qp_active_set", lambda *args, **kwargs: None)
    with pytest.raises(NumericalError, match="no exact KKT point"):
        box_qp_solution(A, B, COST, X0, W, LOWER, UPPER)


# -- the warm starts are the closed loop's, per run -----------------------------------------------------------


def _loop_problem(small_problem):
    A, B, cost, sc = small_problem
    plant = LinearPlant(A, B, AR1Disturbance(np.zeros(3), 0.05, 0.5), x0_std=1.0)
    rng = np.random.default_rng(2)
    X0, W = 3 * plant.sample_initial_states(rng, 3), plant.sample_disturbances(rng, 3, 25)
    return A, B, cost, sc.horizon, X0, W


def _steps(mpc, A, B, X0, W, bound, warm):
    """A closed loop stepped by hand, one step per ``next``: yields (states, inputs, statuses) after each step."""
    X, statuses = X0.copy(), {}
    for t in range(W.shape[1]):
        U0, _ = first_inputs(mpc, X, None, -bound, bound, statuses, warm=warm)
        X = X @ A.T + U0 @ B.T + W[:, t]
        yield X.copy(), U0, dict(statuses)


def _interleaved(first, second) -> tuple[list, list]:
    """Two stepped loops advanced in turn, a step of one then a step of the other: each one's steps."""
    steps = list(zip(first, second, strict=True))
    return [a for a, _ in steps], [b for _, b in steps]


def test_two_interleaved_closed_loops_on_one_solver_equal_each_loop_alone(small_problem, monkeypatch):
    A, B, cost, N, X0, W = _loop_problem(small_problem)
    bound = 0.3 * np.ones((N, 2))
    # few iterations: a run's guess decides whether its step settles, so a guess from another loop would show
    monkeypatch.setattr(box_qp, "ACTIVE_SET_ITERATIONS", 2)

    def mpc():
        return LinearMPC(A, B, cost, N, fast_path=True, active_set=True)

    other = (-X0[::-1], W[::-1])  # another loop: its runs start elsewhere (run 0 of each loop is not the same run)
    alone = [
        list(_steps(mpc(), A, B, X0, W, bound, WarmStarts())),
        list(_steps(mpc(), A, B, *other, bound, WarmStarts())),
    ]
    shared = mpc()  # one solver for both loops, each loop with its own warm starts
    together = _interleaved(
        _steps(shared, A, B, X0, W, bound, WarmStarts()), _steps(shared, A, B, *other, bound, WarmStarts())
    )
    for loop in (0, 1):
        for (Xa, Ua, sa), (Xb, Ub, sb) in zip(alone[loop], together[loop], strict=True):
            np.testing.assert_array_equal(Xa, Xb)
            np.testing.assert_array_equal(Ua, Ub)
            assert sa == sb
    assert alone[0][-1][2].get(ACTIVE_SET, 0) > 0 and alone[0][-1][2].get("Solved", 0) > 0  # both paths ran
    # the check can fail: one warm start shared by both loops (what the solver's own state was) changes the steps
    common = WarmStarts()
    mixed = _interleaved(_steps(mpc(), A, B, X0, W, bound, common), _steps(mpc(), A, B, *other, bound, common))
    assert any(m[2] != a[2] for m, a in zip(mixed[0] + mixed[1], alone[0] + alone[1], strict=True))


def test_a_second_closed_loop_on_the_same_solver_starts_afresh(small_problem, monkeypatch):
    from spc_cli.mpc import run_closed_loop

    A, B, cost, N, X0, W = _loop_problem(small_problem)
    bound = 0.3 * np.ones((N, 2))
    monkeypatch.setattr(box_qp, "ACTIVE_SET_ITERATIONS", 5)  # few: a stale guess would leave some steps unsettled
    plant = LinearPlant(A, B, AR1Disturbance(np.zeros(3), 0.05, 0.5), x0_std=1.0)
    mpc = LinearMPC(A, B, cost, N, fast_path=True, active_set=True)

    def fly(solver, starts, steps):
        return run_closed_loop(
            lambda policy: plant.simulate(starts, policy, W[:, :steps]), solver, lambda t, X: (X, None, -bound, bound)
        )

    fly(mpc, X0, 3)  # a short loop that ends with bounds binding: its last active sets would be the next guesses
    again = fly(mpc, -X0, W.shape[1])  # the other way round: those guesses would be wrong
    fresh = fly(LinearMPC(A, B, cost, N, fast_path=True, active_set=True), -X0, W.shape[1])
    np.testing.assert_array_equal(again.X, fresh.X)
    assert again.statuses == fresh.statuses and again.statuses.get(ACTIVE_SET, 0) > 0
    assert vars(mpc).keys() == vars(LinearMPC(A, B, cost, N, fast_path=True, active_set=True)).keys()
