"""The MPC (spc_cli/mpc.py) and the metrics of its runs (spc_cli/metrics.py): Clarabel's QP against known
answers and LQ, the fast path and the exact active-set path, one QP per run (``first_inputs``), the closed loop,
its reported quantities and refusals (its solver quiet), the divergence watch (a QP failing inside it), and the deployment and closed-loop metrics on
hand-made runs and a diverging plant."""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest

from spc_cli import box_qp
from spc_cli.errors import DataError, ShapeError, SolverError
from spc_cli.lq import QuadraticCost, riccati_factor, rollout, solve_affine_lq
from spc_cli.metrics import closed_loop_metrics, deployment_cost
from spc_cli.mpc import (
    ACTIVE_SET,
    DIVERGENCE_FACTOR,
    UNCONSTRAINED,
    LinearMPC,
    beyond_bound,
    first_inputs,
    run_closed_loop,
    watching_divergence,
)
from spc_cli.systems import AR1Disturbance, LinearPlant, full_linear_model
from spc_cli.systems.plugin import PluginPlant
from tests.support.plugins.cubic import CubicSpringOscillator

# ---- The MPC: QPs against known answers and LQ, its paths, the closed loop, the divergence watch


def test_known_answer_scalar_qp():
    # one step: min r u^2 + p (a x0 + b u + w)^2  ->  u = -b p (a x0 + w) / (r + b^2 p)
    a, b, r, p, x0, w = 1.2, 0.5, 0.3, 2.0, 1.0, 0.1
    cost = QuadraticCost(np.array([[1.0]]), np.array([[r]]), np.array([[p]]))
    mpc = LinearMPC(np.array([[a]]), np.array([[b]]), cost, 1)
    u = -b * p * (a * x0 + w) / (r + b * b * p)
    sol = mpc.solve(np.array([x0]), np.array([[w]]), np.array([-10.0]), np.array([10.0]))
    np.testing.assert_allclose(sol.U[0, 0], u, atol=1e-8)
    # a 1-D convex problem with an active bound: the answer is the clipped one
    sol = mpc.solve(np.array([x0]), np.array([[w]]), np.array([-0.2]), np.array([0.2]))
    np.testing.assert_allclose(sol.U[0, 0], -0.2, atol=1e-8)


def test_unconstrained_mpc_equals_lq(small_problem):
    A, B, cost, sc = small_problem
    N = sc.horizon
    U_lq, X_lq = solve_affine_lq(riccati_factor(A, B, cost, N), sc.x0, w=sc.w_bar)
    for with_bounds in (False, True):
        mpc = LinearMPC(A, B, cost, N, with_bounds=with_bounds)
        for i in range(sc.count):
            big = 1e6 * np.ones(B.shape[1])
            sol = mpc.solve(sc.x0[i], sc.w_bar, -big, big)
            np.testing.assert_allclose(sol.U, U_lq[i], atol=1e-7)
            np.testing.assert_allclose(sol.X, X_lq[i], atol=1e-7)


def test_bounded_closed_loop_is_feasible_and_respects_bounds(small_problem):
    A, B, cost, sc = small_problem
    plant = LinearPlant(A, B, AR1Disturbance(np.zeros(3), 0.05, 0.5), x0_std=1.0)
    mpc = LinearMPC(A, B, cost, 5)
    lo, hi = -0.3 * np.ones(2), 0.3 * np.ones(2)
    W = 0.05 * np.random.default_rng(0).normal(size=(20, 3))
    x0 = 3 * sc.x0[0]
    res = run_closed_loop(lambda policy: plant.simulate(x0[None], policy, W[None]), mpc, lambda t, x: (x, None, lo, hi))
    res.X, res.U = res.X[0], res.U[0]  # a batch of one run
    assert res.U.shape == (20, 2)
    assert np.all(res.U <= hi + 1e-7) and np.all(res.U >= lo - 1e-7)
    assert np.isclose(np.abs(res.U), 0.3, atol=1e-6).any()  # the bounds were active
    assert res.statuses == {"Solved": 20}


def test_infeasible_qp_raises_with_status(small_problem):
    A, B, cost, _ = small_problem
    mpc = LinearMPC(A, B, cost, 3)
    with pytest.raises(SolverError) as info:
        mpc.solve(np.ones(3), None, np.ones(2), -np.ones(2))
    assert "Infeasible" in info.value.status


def test_fast_path_equals_the_qp_and_falls_back_when_bounds_bind(small_problem):
    A, B, cost, sc = small_problem
    N = sc.horizon
    qp = LinearMPC(A, B, cost, N)
    fast = LinearMPC(A, B, cost, N, fast_path=True)
    wide, tight = 1e3 * np.ones(2), 0.05 * np.ones(2)
    for i in range(sc.count):
        a = qp.solve(sc.x0[i], sc.w_bar, -wide, wide)
        b = fast.solve(sc.x0[i], sc.w_bar, -wide, wide)
        assert b.fast_path and not a.fast_path
        np.testing.assert_allclose(b.U, a.U, atol=1e-7)
        c = fast.solve(sc.x0[i], sc.w_bar, -tight, tight)  # bounds bind: the QP answers
        assert not c.fast_path and c.status == "Solved"
        np.testing.assert_allclose(c.U, qp.solve(sc.x0[i], sc.w_bar, -tight, tight).U, atol=1e-9)
        exact = LinearMPC(A, B, cost, N, fast_path=True, active_set=True).solve(sc.x0[i], sc.w_bar, -tight, tight)
        assert exact.status == ACTIVE_SET  # opt-in: the exact active-set step answers instead
        np.testing.assert_allclose(exact.U, c.U, atol=1e-7)
        assert np.all(exact.U >= -tight) and np.all(exact.U <= tight)


def test_closed_loop_with_active_set_steps_equals_clarabel_and_falls_back(small_problem, monkeypatch):
    A, B, cost, sc = small_problem
    plant = LinearPlant(A, B, AR1Disturbance(np.zeros(3), 0.05, 0.5), x0_std=1.0)
    W = plant.sample_disturbances(np.random.default_rng(1), sc.count, 30)
    bound = 0.3 * np.ones((sc.horizon, 2))

    def fly(fast_path):
        mpc = LinearMPC(A, B, cost, sc.horizon, fast_path=fast_path, active_set=fast_path)
        res = run_closed_loop(
            lambda policy: plant.simulate(3 * sc.x0, policy, W), mpc, lambda t, X: (X, None, -bound, bound)
        )
        return res

    exact, clarabel = fly(True), fly(False)
    assert exact.statuses.get(ACTIVE_SET, 0) > 0 and "Solved" not in exact.statuses
    np.testing.assert_allclose(exact.X, clarabel.X, atol=1e-6)
    # an active-set step that does not settle goes to Clarabel
    monkeypatch.setattr(box_qp, "ACTIVE_SET_ITERATIONS", 0)
    fallback = fly(True)
    assert fallback.statuses.get("Solved", 0) == exact.statuses[ACTIVE_SET]
    assert fallback.statuses[UNCONSTRAINED] == exact.statuses[UNCONSTRAINED]


# ---- The fast path against the QP under one-sided and asymmetric bounds.


@pytest.mark.parametrize(
    ("lower", "upper"),
    [(-0.05, 0.6), (-0.6, 0.05), (-1e3, 0.05), (-0.05, 1e3)],
    ids=["asymmetric-low", "asymmetric-high", "upper-only", "lower-only"],
)
def test_the_fast_path_respects_one_sided_and_asymmetric_bounds(lower, upper):
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    cost = QuadraticCost(np.diag([10.0, 1.0]), np.array([[0.01]]), np.diag([10.0, 1.0]))
    fast = LinearMPC(A, B, cost, 15, with_bounds=True, fast_path=True)
    qp = LinearMPC(A, B, cost, 15, with_bounds=True, fast_path=False)
    lo, hi = np.full((15, 1), lower), np.full((15, 1), upper)
    for x0 in (np.array([1.0, 0.0]), np.array([-1.0, 0.0]), np.array([0.01, 0.0])):
        sol = fast.solve(x0, None, lo, hi)
        assert np.all(sol.U >= lower - 1e-9) and np.all(sol.U <= upper + 1e-9)
        reference = qp.solve(x0, None, lo, hi)
        np.testing.assert_allclose(sol.U, reference.U, atol=1e-5)
        binds = bool(np.any(np.isclose(reference.U, lower, atol=1e-6) | np.isclose(reference.U, upper, atol=1e-6)))
        # the status says whether a bound was active: the unconstrained plan only where none binds
        assert (sol.status == UNCONSTRAINED) == (not binds), (x0, sol.status)


# ---- The MPC's reported quantities and refusals, against truth.


A = np.array([[1.0, 0.1], [0.0, 0.95]])
B = np.array([[0.0], [0.1]])
COST = QuadraticCost(np.eye(2), 0.5 * np.eye(1), 2 * np.eye(2))


def test_the_fast_paths_planned_states_without_a_preview_are_the_models_rollout():
    mpc = LinearMPC(A, B, COST, 6, with_bounds=True, fast_path=True, active_set=True)
    x0 = np.array([1.0, -0.5])
    for bound, status in ((10.0, UNCONSTRAINED), (0.15, ACTIVE_SET)):
        sol = mpc.solve(x0, None, -bound * np.ones((6, 1)), bound * np.ones((6, 1)))
        assert sol.status == status
        np.testing.assert_allclose(sol.X, rollout(A, B, x0[None], sol.U[None])[0], atol=1e-12)
        np.testing.assert_allclose(sol.U, mpc.solve_qp(x0, None, -bound, bound).U, atol=1e-6)


def test_clarabels_reported_times_and_iterations_are_measured():
    mpc = LinearMPC(A, B, COST, 6)
    before = time.perf_counter()
    sol = mpc.solve_qp(np.array([1.0, -0.5]), None, -0.15 * np.ones((6, 1)), 0.15 * np.ones((6, 1)))
    around = time.perf_counter() - before
    assert isinstance(sol.iterations, int) and sol.iterations >= 1
    assert 0.0 < sol.solver_wall_s <= around and sol.solve_time_s > 0.0  # (Clarabel's own clock is its own)


def test_a_clarabel_solve_writes_nothing_to_stdout_or_stderr(capfd):
    mpc = LinearMPC(A, B, COST, 4, with_bounds=True)  # every step by Clarabel, built quiet
    lo, hi = -0.2 * np.ones((4, 1)), 0.2 * np.ones((4, 1))
    capfd.readouterr()  # whatever building it printed is the next assertion's
    sol = mpc.solve_qp(np.array([3.0, -1.0]), None, lo, hi)  # the bounds bind: a real interior-point solve
    assert sol.status == "Solved" and sol.iterations > 0
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_a_bounded_solve_refuses_a_missing_bound_and_a_wrong_preview():
    mpc = LinearMPC(A, B, COST, 6)
    x0 = np.array([1.0, -0.5])
    for lower, upper in [(-np.ones((6, 1)), None), (None, np.ones((6, 1)))]:
        with pytest.raises(ShapeError, match="^MPC built with input bounds needs u_lower and u_upper$"):
            mpc.solve_qp(x0, None, lower, upper)
    with pytest.raises(ShapeError, match=r"^MPC: disturbance preview must be \(6, 2\), got \(5, 2\)$"):
        mpc.solve_qp(x0, np.zeros((5, 2)), -np.ones((6, 1)), np.ones((6, 1)))


# ---- An unsolved QP names its status.


A_UNSOLVED = np.array([[1.0, 0.1], [0.0, 0.9]])


COST_UNSOLVED = QuadraticCost(np.eye(2), np.eye(1), np.eye(2))


def test_an_unsolved_qp_names_its_status():
    infeasible = LinearMPC(A_UNSOLVED, B, COST_UNSOLVED, 3)
    with pytest.raises(SolverError, match="^MPC QP not solved: status ") as error:
        infeasible.solve_qp(np.zeros(2), None, np.ones((3, 1)), -np.ones((3, 1)))  # lower above upper
    assert error.value.status != "Solved"


# ---- ``first_inputs``: one QP per run, each run with its own or a shared preview and bounds, on every path
# (Clarabel, the fast path, the fast path without bounds: the LQR's plan), against one solve per run.


N = 6


def one_by_one(X0, previews, lower, upper, with_bounds=True):
    reference = LinearMPC(A, B, COST, N, with_bounds=with_bounds)

    def pick(arr, r):
        return arr if arr is None or arr.ndim < 3 else arr[r if arr.shape[0] > 1 else 0]

    return np.array([reference.solve_qp(X0[r], pick(previews, r), pick(lower, r), pick(upper, r)).U[0]
                     for r in range(X0.shape[0])])  # fmt: skip


@pytest.mark.parametrize("fast", [False, True])
def test_each_run_solves_its_own_qp_with_per_run_or_shared_data(fast):
    rng = np.random.default_rng(0)
    X0 = 3.0 * rng.normal(size=(2, 2))
    previews = 0.05 * rng.normal(size=(2, N, 2))
    per_run_lo = np.stack([-0.2 * np.ones((N, 1)), -0.5 * np.ones((N, 1))])
    per_run_hi = np.stack([0.3 * np.ones((N, 1)), 0.1 * np.ones((N, 1))])
    shared_lo, shared_hi = per_run_lo[:1], per_run_hi[:1]  # a leading axis of 1: every run's
    mpc = LinearMPC(A, B, COST, N, fast_path=fast)
    for lo, hi, prev in [(per_run_lo, per_run_hi, previews), (shared_lo, shared_hi, previews[:1]),
                         (shared_lo[0], shared_hi[0], previews[0])]:  # fmt: skip
        U0, _ = first_inputs(mpc, X0, prev, lo, hi, {})
        np.testing.assert_allclose(U0, one_by_one(X0, prev, lo, hi), atol=1e-6)
    assert not np.allclose(*one_by_one(X0, previews, per_run_lo, per_run_hi))  # the two runs differ


def test_the_fast_path_without_bounds_is_the_unconstrained_plan():
    rng = np.random.default_rng(1)
    X0 = 3.0 * rng.normal(size=(3, 2))
    previews = 0.05 * rng.normal(size=(3, N, 2))
    statuses = {}
    U0, solve_time = first_inputs(LinearMPC(A, B, COST, N, with_bounds=False, fast_path=True), X0, previews,
                                  None, None, statuses)  # fmt: skip
    np.testing.assert_allclose(U0, one_by_one(X0, previews, None, None, with_bounds=False), atol=1e-6)
    assert statuses == {UNCONSTRAINED: 3} and solve_time == 0.0


# ---- The exact active-set path with per-run bounds, and a failed QP counted under its status.


def test_the_exact_active_set_path_uses_each_runs_own_bounds():
    rng = np.random.default_rng(0)
    X0 = 3.0 * rng.normal(size=(2, 2))
    lower = np.stack([-0.2 * np.ones((N, 1)), -0.5 * np.ones((N, 1))])
    upper = np.stack([0.3 * np.ones((N, 1)), 0.1 * np.ones((N, 1))])
    statuses = {}
    U0, _ = first_inputs(LinearMPC(A, B, COST, N, fast_path=True, active_set=True), X0, None, lower, upper, statuses)
    np.testing.assert_allclose(U0, one_by_one(X0, None, lower, upper), atol=1e-6)
    assert statuses.get(ACTIVE_SET, 0) >= 1


def test_a_failed_qp_is_counted_under_its_status(monkeypatch):
    def fail(self, *args):
        raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")

    monkeypatch.setattr(LinearMPC, "solve_qp", fail)
    statuses, failures = {}, []
    X0 = np.array([[3.0, 0.0], [2.0, 1.0]])
    U0, _ = first_inputs(LinearMPC(A, B, COST, N), X0, None, -0.1 * np.ones((N, 1)), 0.1 * np.ones((N, 1)),
                         statuses, failures)  # fmt: skip
    assert statuses == {"MaxIterations": 2} and np.all(np.isnan(U0))
    assert failures == [{"run": 0, "status": "MaxIterations"}, {"run": 1, "status": "MaxIterations"}]


# ---- The divergence watch (tests/support/plugins/cubic.py: a plant whose Euler step overflows once pushed past its
# spring's softening): a run that leaves the bound is stopped there, and first_inputs skips it.


def cubic_mpc(input_sign: float, horizon: int = 10) -> LinearMPC:
    plugin = CubicSpringOscillator(cubic_softening_n_m3=5.0)
    A, B = plugin.matrices(plugin.nominal_theta * np.array([1.0, 1.0, input_sign]))
    cost = QuadraticCost(np.diag([10.0, 1.0]), np.array([[0.1]]), np.diag([10.0, 1.0]))
    return LinearMPC(A, B, cost, horizon, with_bounds=True, fast_path=True, active_set=True)


def cubic_closed_loop(input_sign: float, runs: int = 3, steps: int = 60):
    plugin = CubicSpringOscillator(cubic_softening_n_m3=5.0, x0_std=0.5)
    plant = PluginPlant(plugin)
    rng = np.random.default_rng(0)
    x0 = plant.sample_initial_states(rng, runs)
    W = plant.sample_disturbances(rng, runs, steps)
    lo, hi = (np.broadcast_to(b, (10, 1)) for b in plugin.input_bounds)
    return run_closed_loop(
        lambda policy: plant.simulate(x0, policy, W), cubic_mpc(input_sign), lambda t, X: (X, None, lo, hi)
    )


def test_a_plant_driven_to_overflow_is_stopped_inside_the_watch_and_an_error_outside():
    with pytest.raises(DataError, match="returned NaN or Inf at step"):
        cubic_closed_loop(-1.0)  # outside evaluate's watch: as before, the plugin's Inf is an error
    bound = 1e6
    with watching_divergence(bound):
        res = cubic_closed_loop(-1.0)
    assert beyond_bound(res.X, bound).all()  # every run left the bound ...
    for x in res.X:
        out = beyond_bound(x, bound)
        first = int(np.argmax(out))
        assert np.all(np.isfinite(x[:first])) and np.all(np.abs(x[:first]) <= bound)
        assert np.all(np.isnan(x[first + 1 :]))  # ... and was not stepped after it
    with watching_divergence(bound):
        good = cubic_closed_loop(+1.0)
    assert not beyond_bound(good.X, bound).any() and np.abs(good.X).max() < 1.0


def test_first_inputs_skips_stopped_runs():
    mpc = cubic_mpc(+1.0)
    X0 = np.array([[0.1, 0.0], [np.nan, 1e300], [-0.2, 0.1]])
    lo, hi = -5.0 * np.ones((10, 1)), 5.0 * np.ones((10, 1))
    statuses: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        U0, _ = first_inputs(mpc, X0, None, lo, hi, statuses, skip=np.array([False, True, False]))
    assert np.isnan(U0[1]).all() and np.all(np.isfinite(U0[[0, 2]]))
    assert sum(statuses.values()) == 2 and statuses[UNCONSTRAINED] == 2
    same, _ = first_inputs(mpc, X0[[0, 2]], None, lo, hi, {})
    np.testing.assert_array_equal(U0[[0, 2]], same)


def test_a_failed_qp_inside_the_divergence_watch_says_how_far_out_the_runs_were():
    from spc_cli.mpc import DIVERGENCE_FACTOR, _how_far

    X = np.array([[0.5, -3.0], [40.0, 1.0], [2.0, 2.0]])
    skip = np.array([False, True, False])  # the second run has left the bound already: not counted
    assert _how_far(X, skip, 1e3) == (
        f" (|x - r| up to 3 then; the divergence bound is 1e+03 = {DIVERGENCE_FACTOR:.0e} x (1 + the training data's "
        "largest |state|))"
    )
    assert _how_far(X, skip, None) == "" and _how_far(X, None, 1e3) == "" and _how_far(X, np.ones(3, bool), 1e3) == ""


# a QP failing inside the watch: the error names the step and how far out the runs still flown were, against the
# bound, with the QP's status (a stopped run not counted); outside the watch, the step only
A_WATCH, B_WATCH = np.array([[1.2, 0.1], [0.0, 0.9]]), np.array([[0.0], [1.0]])
COST_WATCH = QuadraticCost(np.eye(2), 0.1 * np.eye(1), np.eye(2))
HORIZON_WATCH = 4
BOUND = 100.0
FAILING_STEP = 2


def _fly(x0: np.ndarray, steps: int):
    """The plant x⁺ = A x + B u flown with the closed loop's policy (states (R, steps+1, 2), inputs (R, steps, 1))."""

    def simulate(policy):
        X = np.empty((x0.shape[0], steps + 1, 2))
        U = np.empty((x0.shape[0], steps, 1))
        X[:, 0] = x0
        for t in range(steps):
            U[:, t] = policy(t, X[:, t])
            X[:, t + 1] = X[:, t] @ A_WATCH.T + U[:, t] @ B_WATCH.T
        return X, U

    return simulate


def test_a_qp_failing_inside_the_watch_says_the_step_and_how_far_out_the_flown_runs_were(monkeypatch):
    seen: dict[int, np.ndarray] = {}
    solve = LinearMPC.solve_qp

    def fail_at_one_step(self, x0, *args, **kwargs):
        if len(seen) == FAILING_STEP + 1:  # the problem of step FAILING_STEP was posed
            raise SolverError("MPC QP not solved: status NumericalError", status="NumericalError")
        return solve(self, x0, *args, **kwargs)

    def problem(t, X):
        seen.setdefault(t, X.copy())
        return X, None, lo, hi

    monkeypatch.setattr(LinearMPC, "solve_qp", fail_at_one_step)
    mpc = LinearMPC(A_WATCH, B_WATCH, COST_WATCH, HORIZON_WATCH, with_bounds=True)
    lo, hi = -1e3 * np.ones((HORIZON_WATCH, 1)), 1e3 * np.ones((HORIZON_WATCH, 1))
    # run 1 starts beyond the bound (stopped from step 0); runs 0 and 2 are flown
    x0 = np.array([[1.0, -0.5], [5.0 * BOUND, 0.0], [-2.0, 3.0]])
    with watching_divergence(BOUND), pytest.raises(SolverError) as error:
        run_closed_loop(_fly(x0, 6), mpc, problem)
    flown = seen[FAILING_STEP][[0, 2]]
    assert np.isfinite(flown).all() and np.abs(flown).max() < BOUND  # the stopped run alone is beyond it
    assert str(error.value) == (
        f"run 0: MPC QP not solved: status NumericalError at time step {FAILING_STEP} "
        f"(|x - r| up to {np.abs(flown).max():.3g} then; the divergence bound is {BOUND:.3g} = "
        f"{DIVERGENCE_FACTOR:.0e} x (1 + the training data's largest |state|))"
    )
    assert error.value.status == "NumericalError" and error.value.step == FAILING_STEP


def test_the_same_failure_outside_the_watch_names_the_step_only(monkeypatch):
    def fail(self, *args, **kwargs):
        raise SolverError("MPC QP not solved: status NumericalError", status="NumericalError")

    monkeypatch.setattr(LinearMPC, "solve_qp", fail)
    mpc = LinearMPC(A_WATCH, B_WATCH, COST_WATCH, HORIZON_WATCH, with_bounds=True)
    lo, hi = -np.ones((HORIZON_WATCH, 1)), np.ones((HORIZON_WATCH, 1))
    with pytest.raises(SolverError) as error:
        run_closed_loop(_fly(np.array([[1.0, -0.5]]), 3), mpc, lambda t, X: (X, None, lo, hi))
    assert str(error.value) == "run 0: MPC QP not solved: status NumericalError at time step 0"


# ---- The metrics of a run (spc_cli/metrics.py) on hand-made runs and a diverging plant


def test_the_closed_loop_metrics_on_hand_made_runs():
    # two runs, two steps, three states of which 0 and 2 are tracked; errors chosen by hand
    R = np.zeros((2, 3, 3))
    R[..., 0] = 1.0
    X = R.copy()
    X[0, 1] += [3.0, 7.0, 4.0]  # tracked error (3, 4): squared norm 25
    X[1, 2] += [0.0, -1.0, 0.0]  # untracked only: 0
    U = np.zeros((2, 2, 2))
    U[0, 0] = [1.0, 2.0]  # run 0: Σ‖u‖² = 5
    U[1, 1] = [-3.0, 0.0]  # run 1: 9
    cost = QuadraticCost(np.eye(3), np.eye(2), np.eye(3))
    m = closed_loop_metrics(X, U, R, cost, tracked=(0, 2))
    assert m["rmse"] == pytest.approx(np.sqrt(25.0 / 6.0), rel=1e-12)  # mean over 2 runs × 3 samples
    assert m["control_effort"] == pytest.approx((5.0 + 9.0) / 2.0, rel=1e-12)
    # eq. (2) on the error x − r (all states), averaged over runs: run 0: 74 + 5; run 1: 1 (terminal) + 9
    assert m["cl_cost"] == pytest.approx(((74.0 + 5.0) + (1.0 + 9.0)) / 2.0, rel=1e-12)
    everything = closed_loop_metrics(X, U, R, cost)
    assert everything["rmse"] == pytest.approx(np.sqrt((74.0 + 1.0) / 6.0), rel=1e-12)


def test_deployment_cost_is_inf_where_the_plant_diverges():
    plugin = CubicSpringOscillator(cubic_softening_n_m3=5.0)
    plant = PluginPlant(plugin)
    rng = np.random.default_rng(1)
    x0, W = plant.sample_initial_states(rng, 6), plant.sample_disturbances(rng, 6, 40)
    cost = QuadraticCost(np.diag([10.0, 1.0]), np.array([[0.1]]), np.diag([10.0, 1.0]))
    A, B = plugin.matrices(plugin.nominal_theta)
    model = full_linear_model(2, 1)
    with watching_divergence(1e6):
        good = deployment_cost(plant, model, np.concatenate([A.ravel(), B.ravel()]), cost, np.zeros((40, 2)), x0, W)
        # the model's input of the wrong sign and a large planned push: the open-loop run escapes
        wrong_sign = np.concatenate([A.ravel(), -B.ravel()])
        wrong = deployment_cost(plant, model, wrong_sign, cost, np.full((40, 2), [0.0, -3.0]), x0, W)
    assert math.isfinite(good) and wrong == math.inf
