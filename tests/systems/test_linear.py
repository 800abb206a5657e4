"""The linear kind (spc_cli/systems/linear.py) from its config to its task: the AR(1) disturbance, the initial
states, the settings that reach the task and the plant, the checks that need the system, collect and V, the
closed loop against a direct loop (its statuses, solve time, failure policy and fallback, a diverged run),
DiffCtrl's windows, the disturbance observer, and the full model's parameter names."""

from __future__ import annotations

import copy
import math
import warnings

import control
import numpy as np
import pytest

from spc_cli.config import parse_config
from spc_cli.errors import ConfigError, ShapeError, SolverError
from spc_cli.lq import QuadraticCost
from spc_cli.metrics import deployment_cost
from spc_cli.mpc import ACTIVE_SET, UNCONSTRAINED, LinearMPC, divergence_bound, watching_divergence
from spc_cli.stages.evaluate import _condition_metrics
from spc_cli.systems import build_task, full_linear_model
from spc_cli.systems.linear import AR1Disturbance, LinearBenchmark, LinearPlant, ResidualObserver
from spc_cli.systems.quadrotor import WindCondition

# ---- The linear kind from its config to its task: the AR(1) disturbance by its definition, the initial states'
# spread, the settings that reach the task and the plant, the task's labels and truth, and the checks' messages.


def test_the_ar1_disturbance_is_its_recursion_started_stationary():
    process = AR1Disturbance(mean=np.array([0.3, -0.1]), std=0.2, correlation=0.7)
    W = process.sample(np.random.default_rng(5), 3, 6)
    eps = np.random.default_rng(5).standard_normal((3, 6, 2)) * 0.2  # the same draws
    e = np.empty_like(eps)
    e[:, 0] = eps[:, 0]  # stationary from the start: the first deviation has the stationary std
    for t in range(1, 6):
        e[:, t] = 0.7 * e[:, t - 1] + np.sqrt(1 - 0.7**2) * eps[:, t]
    np.testing.assert_allclose(W, process.mean + e, rtol=1e-14, atol=1e-15)
    # and in law: stationary std and lag-1 correlation over many draws
    many = process.sample(np.random.default_rng(6), 4000, 3) - process.mean
    assert np.std(many[:, 2]) == pytest.approx(0.2, rel=0.05)
    assert np.corrcoef(many[:, 1, 0], many[:, 2, 0])[0, 1] == pytest.approx(0.7, abs=0.03)


def test_initial_states_have_the_configured_spread():
    plant = LinearPlant(np.eye(2), np.ones((2, 1)), AR1Disturbance(np.zeros(2), 0.0, 0.0), x0_std=0.3)
    x0 = plant.sample_initial_states(np.random.default_rng(0), 5000)
    assert np.std(x0) == pytest.approx(0.3, rel=0.03) and abs(np.mean(x0)) < 0.02


def test_every_setting_reaches_the_task_and_the_plant(raw):
    raw["system"]["actuator_lag"] = 0.3
    raw["system"]["x0_std"] = 0.7
    raw["evaluate"]["closed_loop"].update(fast_path=True, exact_active_set=True, on_solver_failure="hold-last-input")
    raw["evaluate"]["dob_window"] = 4
    task = build_task(parse_config(raw, "s.yaml"))
    assert task.plant.actuator_lag == 0.3 and task.plant.x0_std == 0.7
    assert task.fast_path and task.exact_active_set and task.on_solver_failure == "hold-last-input"
    assert task.dob_window == 4
    raw["evaluate"]["closed_loop"].update(fast_path=False, exact_active_set=False, on_solver_failure="abort")
    task = build_task(parse_config(raw, "s.yaml"))
    assert not task.fast_path and not task.exact_active_set and task.on_solver_failure == "abort"
    np.testing.assert_array_equal(task.plant.disturbance.mean, [0.03, -0.02])
    assert task.plant.disturbance.std == 0.05 and task.plant.disturbance.correlation == 0.8


def test_integer_matrices_in_the_config_are_float_dynamics(raw):
    raw["system"]["A"] = [[1, 1], [0, 1]]
    raw["system"]["B"] = [[0], [1]]
    task = build_task(parse_config(raw, "s.yaml"))
    assert task.plant.A.dtype == np.float64 and task.plant.B.dtype == np.float64
    assert task.theta_true.dtype == np.float64


def test_the_task_labels_every_state_and_input_and_keeps_a_given_truth():
    plant = LinearPlant(np.eye(3), np.ones((3, 2)), AR1Disturbance(np.zeros(3), 0.1, 0.0), x0_std=1.0)
    common = dict(plant=plant, cost=None, horizon=5, excitation_std=0.1, n_deploy=2, mpc_horizon=2, n_closed_loop=1,
                  u_bounds=None)  # fmt: skip
    task = LinearBenchmark(**common)
    assert task.state_names == ("x0", "x1", "x2") and task.input_names == ("u0", "u1")
    assert task.tracked == (0, 1, 2) and task.disturbance_rows == (0, 1, 2)
    np.testing.assert_array_equal(task.theta_true, plant.theta_true)
    np.testing.assert_array_equal(task.policy_theta, plant.theta_true)
    given = np.arange(15.0)
    assert LinearBenchmark(**common, truth=given).theta_true is given


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.update(A=[[1.0, 0.1]]), 'system.A: got "1 x 2 matrix"; expected a 1 x 1 matrix'),
        (lambda s: s.update(A=[[1.0, 0.1], [0.0]]), "system.A: got [[1.0, 0.1], [0.0]]; expected rows of equal length"),
        (lambda s: s.update(B=[[0.0], [0.1], [0.2]]), 'system.B: got "3 x 1 matrix"; expected a 2 x any matrix'),
        (
            lambda s: s["disturbance"].update(mean=[0.0]),
            "system.disturbance.mean: got [0.0]; expected a list of length n = 2",
        ),
    ],
    ids=["A-not-square", "A-ragged", "B-rows", "disturbance-length"],
)
def test_each_check_names_the_file_the_field_the_value_and_the_fix(raw, edit, message):
    edited = copy.deepcopy(raw)
    edit(edited["system"])
    with pytest.raises(ConfigError) as error:
        parse_config(edited, "s.yaml")
    assert str(error.value) == f"s.yaml: {message}"


# ---- The linear kind's checks that need the system: the DARE of (A, B) only when P is 'dare', and the
# closed loop's per-input bounds; each refusal names the file, the field, the value and the fix.


def test_an_unstabilizable_system_is_refused_only_when_p_is_the_dare(raw):
    raw["system"]["A"] = [[1.2, 0.0], [0.0, 0.9]]
    raw["system"]["B"] = [[0.0], [0.1]]  # the unstable first state has no input
    with pytest.raises(ConfigError) as error:
        parse_config(raw, "s.yaml")
    assert str(error.value).startswith(
        's.yaml: cost.P: got "dare"; expected a stabilizable (system.A, system.B) for the DARE ('
    )
    raw["cost"]["P"] = [[1.0, 0.0], [0.0, 1.0]]  # a given terminal weight: no DARE to solve
    parse_config(raw, "s.yaml")


@pytest.mark.parametrize(
    ("u_max", "accepted"),
    [([0.5], True), ([2.0, 1.0], False), ([0.0], False), ([-1.0], False)],
    ids=["one-positive", "too-many", "zero", "negative"],
)
def test_a_list_of_input_bounds_is_one_positive_number_per_input(raw, u_max, accepted):
    raw["evaluate"]["closed_loop"]["u_max"] = u_max
    if accepted:
        task = build_task(parse_config(raw, "s.yaml"))
        np.testing.assert_array_equal(task.u_bounds[1], [0.5])
        return
    with pytest.raises(ConfigError) as error:
        parse_config(raw, "s.yaml")
    assert str(error.value) == (
        f"s.yaml: evaluate.closed_loop.u_max: got {u_max}; expected a positive number or a list of 1 positive numbers"
    )


# ---- The full model names its parameters by entry.


def test_the_full_model_names_each_entry_by_row_and_column():
    names = full_linear_model(2, 3).names
    assert names == ("A[0,0]", "A[0,1]", "A[1,0]", "A[1,1]", "B[0,0]", "B[0,1]", "B[0,2]", "B[1,0]", "B[1,1]", "B[1,2]")


# ---- The linear benchmark's data and deployment metric from their definitions: collect flies the LQR of its
# policy θ (python-control's gain, computed here) plus white excitation of the configured std; V plans with
# the controller's own weights when it has them; a wrongly shaped open-loop run is refused by name.


A_TRUE = np.array([[1.02, 0.10, 0.0], [0.0, 0.97, 0.12], [0.04, 0.0, 0.94]])
B_TRUE = np.array([[0.0, 0.06], [0.10, 0.0], [0.02, 0.10]])
COST = QuadraticCost(np.diag([1.0, 0.5, 2.0]), np.diag([0.3, 0.2]), 3.0 * np.eye(3))
T, N = 12, 4


def benchmark(n_closed_loop=3, bounds=0.4, **options) -> LinearBenchmark:
    plant = LinearPlant(A_TRUE, B_TRUE, AR1Disturbance(np.array([0.05, -0.02, 0.0]), 0.05, 0.5), x0_std=1.0)
    return LinearBenchmark(
        plant=plant,
        cost=COST,
        horizon=T,
        excitation_std=0.1,
        n_deploy=4,
        mpc_horizon=N,
        n_closed_loop=n_closed_loop,
        u_bounds=None if bounds is None else (-bounds * np.ones(2), bounds * np.ones(2)),
        **{"fast_path": False, "dob_window": 3, **options},
    )


def excitation_of(task, X, U, theta):
    A = theta[:9].reshape(3, 3)
    B = theta[9:].reshape(3, 2)
    K, _, _ = control.dlqr(A, B, task.cost.Q, task.cost.R)
    return U + X[:, :-1] @ np.asarray(K).T  # u = −K x + e


def test_collect_flies_the_policy_lqr_plus_white_excitation_of_the_configured_std():
    task = benchmark()
    truth = np.concatenate([A_TRUE.ravel(), B_TRUE.ravel()])
    X, U, R = task.collect(np.random.default_rng(0), 200)
    e = excitation_of(task, X, U, truth)  # the default policy: the plant's own θ
    assert np.std(e) == pytest.approx(0.1, rel=0.05) and abs(np.mean(e)) < 0.005
    assert np.all(R == 0.0)
    other = truth * 0.9
    X2, U2, _ = task.collect(np.random.default_rng(0), 200, policy_theta=other)
    np.testing.assert_allclose(excitation_of(task, X2, U2, other), e, atol=1e-10)  # the same draws, its own LQR
    assert np.abs(excitation_of(task, X2, U2, truth) - e).max() > 1e-3


def test_v_plans_with_the_controllers_weights_when_given():
    task = benchmark()
    rng = np.random.default_rng(1)
    x0, W = rng.normal(size=(5, 3)), 0.05 * rng.normal(size=(5, 12, 3))
    w_bar = W.mean(axis=0)
    theta = np.concatenate([A_TRUE.ravel(), B_TRUE.ravel()])
    own = QuadraticCost(5.0 * task.cost.Q, 0.1 * task.cost.R, task.cost.P)
    plain = task.deployment_cost(theta, w_bar, (x0, W))
    mine = task.deployment_cost(theta, w_bar, (x0, W), controller_cost=own)
    assert mine == pytest.approx(
        deployment_cost(task.plant, task.model, theta, task.cost, w_bar, x0, W, own), rel=1e-12
    )
    assert plain == pytest.approx(deployment_cost(task.plant, task.model, theta, task.cost, w_bar, x0, W), rel=1e-12)
    assert abs(mine - plain) > 1e-3 * plain  # other weights, other plans, another V under the task's weights


def test_a_wrongly_shaped_open_loop_run_is_refused_by_name():
    plant = benchmark().plant
    with pytest.raises(
        ShapeError, match=r"^apply_inputs needs x0 \(N=2, n=3\) and U \(N, T=4, m=2\); got \(2, 3\), \(2, 4, 3\)$"
    ):
        plant.apply_inputs(np.zeros((2, 3)), np.zeros((2, 4, 3)), np.zeros((2, 4, 3)))


# ---- The linear benchmark's closed loop against a direct loop, and the closed-loop metrics on hand-made runs.
#
# The direct loop solves the MPC's QP with Clarabel at every step from the plant's state, applies the first
# input, and steps ``x+ = A x + B u + w`` by hand: the benchmark's receding horizon, its preview (W̄ over
# the flight, zero past it) and its bounds must give the same flight.


def direct_loop(theta, x0, W, mode, w_bar, bounds=0.4, window=3):
    """The receding horizon written out: ``preview`` plans with W̄ (zero past the flight), ``dob`` with the mean
    of the last ``window`` one-step residuals of the model held over the horizon, ``none`` with nothing."""
    A, B = theta[:9].reshape(3, 3), theta[9:].reshape(3, 2)
    mpc = LinearMPC(A, B, COST, N, with_bounds=bounds is not None)
    lo, hi = (None, None) if bounds is None else (-bounds * np.ones(2), bounds * np.ones(2))
    padded = np.vstack([w_bar, np.zeros((N, 3))])
    x, X, U, residuals = x0.copy(), [x0.copy()], [], []
    for t in range(T):
        if mode == "preview":
            preview = padded[t : t + N]
        elif mode == "dob":
            if t > 0:
                residuals.append(X[t] - A @ X[t - 1] - B @ U[t - 1])
            estimate = np.mean(residuals[-window:], axis=0) if residuals else np.zeros(3)
            preview = np.tile(estimate, (N, 1))
        else:
            preview = None
        u = mpc.solve_qp(x, preview, lo, hi).U[0]
        x = A_TRUE @ x + B_TRUE @ u + W[t]
        X.append(x)
        U.append(u)
    return np.array(X), np.array(U)


def scenario_batch(task, seed=0):
    rng = np.random.default_rng(seed)
    theta = np.concatenate([A_TRUE.ravel(), B_TRUE.ravel()]) + 0.02 * rng.normal(size=15)  # a wrong model
    x0 = 2.0 * rng.normal(size=(3, 3))
    W = task.plant.sample_disturbances(rng, 3, T)
    return theta, x0, W, W.mean(axis=0)


@pytest.mark.parametrize("mode", ["none", "preview", "dob"])
@pytest.mark.parametrize("bounds", [0.4, None], ids=["bounded", "unbounded"])
def test_the_closed_loop_is_the_receding_horizon_of_the_qp_on_the_plant(mode, bounds):
    task = benchmark(bounds=bounds)
    theta, x0, W, w_bar = scenario_batch(task)
    batch = task.closed_loop(theta, [(x0[r], W[r]) for r in range(3)], mode=mode, w_bar=w_bar)
    binds = any(np.any(np.isclose(np.abs(f.U), 0.4)) for f in batch.flights)
    assert binds == (bounds is not None)  # a bound binds somewhere, and only when there is one
    for r, flight in enumerate(batch.flights):
        X, U = direct_loop(theta, x0[r], W[r], mode, w_bar, bounds)
        np.testing.assert_allclose(flight.X, X, atol=1e-6)
        np.testing.assert_allclose(flight.U, U, atol=1e-6)
        np.testing.assert_array_equal(flight.E, flight.X)  # regulation: the error is the state
    assert len(batch.flights) == 3 and batch.failures == []


def test_the_nominal_condition_is_the_only_one_a_linear_benchmark_has():
    task = benchmark()
    theta, x0, W, _ = scenario_batch(task)
    plain = task.closed_loop(theta, [(x0[0], W[0])])
    nominal = task.closed_loop(theta, [(x0[0], W[0])], condition=WindCondition("nominal"))
    np.testing.assert_array_equal(nominal.flights[0].X, plain.flights[0].X)
    with pytest.raises(ValueError, match="^linear benchmarks have no wind conditions$"):  # refused, not ignored
        task.closed_loop(theta, [(x0[0], W[0])], condition=WindCondition("wind-2", wind_scale=2.0))


def test_the_statuses_say_which_path_solved_each_qp():
    theta, x0, W, w_bar = scenario_batch(benchmark())
    cases = [(x0[r], W[r]) for r in range(3)]
    clarabel = benchmark().closed_loop(theta, cases).statuses
    exact = benchmark(fast_path=True, exact_active_set=True).closed_loop(theta, cases).statuses
    fast = benchmark(fast_path=True).closed_loop(theta, cases).statuses
    assert set(clarabel) == {"Solved"} and sum(clarabel.values()) == 3 * T
    assert set(exact) == {UNCONSTRAINED, ACTIVE_SET} and sum(exact.values()) == 3 * T
    assert set(fast) == {UNCONSTRAINED, "Solved"} and fast[UNCONSTRAINED] == exact[UNCONSTRAINED]


def test_the_failure_policy_reaches_the_closed_loop(monkeypatch):
    theta, x0, W, w_bar = scenario_batch(benchmark())
    solve_qp = LinearMPC.solve_qp
    calls = [0]

    def failing_at_the_fifth(self, *args):
        calls[0] += 1
        if calls[0] == 5:
            raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")
        return solve_qp(self, *args)

    monkeypatch.setattr(LinearMPC, "solve_qp", failing_at_the_fifth)
    held = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, [(x0[r], W[r]) for r in range(3)])
    assert held.failures == [{"run": 1, "status": "MaxIterations", "step": 1}]
    np.testing.assert_array_equal(held.flights[1].U[1], held.flights[1].U[0])  # the last input held
    calls[0] = 0
    with pytest.raises(SolverError, match="at time step 1"):
        benchmark().closed_loop(theta, [(x0[r], W[r]) for r in range(3)])


def test_the_closed_loop_cases_are_the_first_scenarios_up_to_the_configured_count():
    rng = np.random.default_rng(1)
    x0, W = rng.normal(size=(5, 3)), rng.normal(size=(5, T, 3))
    for wanted, got in ((2, 2), (9, 5)):
        cases = benchmark(n_closed_loop=wanted).closed_loop_cases(None, (x0, W))
        assert len(cases) == got
        for r, (x, w) in enumerate(cases):
            np.testing.assert_array_equal(x, x0[r])
            np.testing.assert_array_equal(w, W[r])


# ---- What a closed loop reports besides its flights: Clarabel's solve time summed over every QP, a failure's status
# and step, and the fallback input of exactly the runs that failed.


def test_the_reported_solve_time_is_the_sum_over_every_qp(monkeypatch):
    theta, x0, W, _ = scenario_batch(benchmark())
    cases = [(x0[r], W[r]) for r in range(3)]
    times = []
    solve_qp = LinearMPC.solve_qp

    def recording(self, *args):
        solution = solve_qp(self, *args)
        times.append(solution.solve_time_s)
        return solution

    monkeypatch.setattr(LinearMPC, "solve_qp", recording)
    batch = benchmark().closed_loop(theta, cases)
    assert len(times) == 3 * 12 and batch.solve_time_s == pytest.approx(sum(times), rel=1e-12)
    assert benchmark(bounds=None, fast_path=True).closed_loop(theta, cases).solve_time_s == 0.0  # no QP solved


def failing(monkeypatch, at_call):
    solve_qp = LinearMPC.solve_qp
    calls = [0]

    def maybe_failing(self, *args):
        calls[0] += 1
        if calls[0] == at_call:
            raise SolverError("MPC QP not solved: status MaxIterations", status="MaxIterations")
        return solve_qp(self, *args)

    monkeypatch.setattr(LinearMPC, "solve_qp", maybe_failing)


def test_a_failure_names_its_status_and_step_and_only_its_run_falls_back(monkeypatch):
    theta, x0, W, _ = scenario_batch(benchmark())
    cases = [(x0[r], W[r]) for r in range(3)]
    clean = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    failing(monkeypatch, 5)  # step 1, run 1
    with pytest.raises(SolverError) as error:
        benchmark().closed_loop(theta, cases)
    assert (error.value.status, error.value.step) == ("MaxIterations", 1)
    failing(monkeypatch, 5)
    held = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    for r in (0, 2):  # the runs that did not fail fly as without the failure
        np.testing.assert_allclose(held.flights[r].U, clean.flights[r].U, atol=1e-12)
    failing(monkeypatch, 2)  # step 0, run 1: no last input yet, the zero plan's input (0)
    first = benchmark(on_solver_failure="hold-last-input").closed_loop(theta, cases)
    np.testing.assert_array_equal(first.flights[1].U[0], np.zeros(2))
    assert first.failures == [{"run": 1, "status": "MaxIterations", "step": 0}]


# ---- On a solver failure only the failed run falls back to its last input: the other runs of the batch fly
# exactly as without the failure (inputs inside their bounds, so a held input would show).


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


# ---- A state that becomes inf in the closed loop is a diverged result, not an exception.


@pytest.mark.parametrize("jump", [np.inf, 1e30])
def test_a_state_that_becomes_inf_in_the_closed_loop_gives_diverged_not_an_exception(jump):
    """The linear benchmark's closed loop: one run's state jumps to inf (or far past the bound) at step 4."""
    task = benchmark(n_closed_loop=3, bounds=0.4, fast_path=True)
    rng = np.random.default_rng(3)
    cases = [(rng.standard_normal(3), 0.05 * rng.standard_normal((12, 3))) for _ in range(3)]
    cases[1][1][3] = jump
    theta = np.concatenate([task.plant.A.ravel(), task.plant.B.ravel()])
    bound = divergence_bound(np.ones((2, 5, 3)))
    with warnings.catch_warnings():
        # not one RuntimeWarning on the way (but the linear plant's own step of an inf state: inf · 0 in A x)
        warnings.simplefilter("error" if np.isfinite(jump) else "ignore")
        with watching_divergence(bound):
            batch = task.closed_loop(theta, cases)
        result = _condition_metrics(batch, task, bound)
    assert result["status"] == "diverged" and result["diverged_runs"] == 1 and result["diverged_step"] == 4
    assert result["rmse"] == math.inf and result["cl_cost"] == math.inf
    assert np.all(np.isfinite(batch.flights[0].X)) and np.all(np.isfinite(batch.flights[2].X))
    assert np.all(np.isnan(batch.flights[1].X[5:]))
    ok = _condition_metrics(task.closed_loop(theta, [cases[0], cases[2]]), task, bound)
    assert ok["status"] == "ok" and math.isfinite(ok["rmse"]) and ok["diverged_step"] is None


# ---- The linear benchmark's DiffCtrl windows per treatment.


def test_the_linear_diffctrl_windows_carry_w_bar_exactly_when_the_treatment_previews():
    task = benchmark()
    rng = np.random.default_rng(7)
    E, W = rng.normal(size=(4, 13, 3)), rng.normal(size=(4, 12, 3))
    w_bar = W.mean(axis=0)
    for treatment in ("preview", "preview-full"):
        windows = task.diffctrl_windows(E, W, w_bar, 5, treatment)
        np.testing.assert_array_equal(windows.preview, np.broadcast_to(w_bar, W.shape))
        np.testing.assert_array_equal(windows.x0, E[:, 0])
        np.testing.assert_array_equal(windows.W, W)
    assert task.diffctrl_windows(E, W, w_bar, 5, "none").preview is None


# ---- The offset-free disturbance observer against truth.


A = np.array([[1.0, 0.1], [0.0, 0.95]])
B = np.array([[0.0], [0.1]])


def run_observer(drift, window=3, T=12, runs=4, seed=0, disturbance=None):
    """A linear error system e_t = A e_{t−1} + B δu_{t−1} + drift_{t−1} + d_t and the observer's estimates."""
    rng = np.random.default_rng(seed)
    d = disturbance if disturbance is not None else np.tile([0.03, -0.02], (T, 1))
    observer = ResidualObserver(A, B, window, runs, 2, drift=drift)
    e = rng.normal(size=(runs, 2))
    estimates = []
    for t in range(T):
        estimates.append(observer.update(t, e))
        du = rng.normal(size=(runs, 1))
        observer.applied(du)
        e = e @ A.T + du @ B.T + (0.0 if drift is None else drift[t]) + d[t]
    return np.array(estimates), d


@pytest.mark.parametrize("with_drift", [False, True])
def test_the_observer_returns_a_constant_disturbance_exactly(with_drift):
    drift = np.random.default_rng(9).normal(size=(12, 2)) if with_drift else None
    estimates, d = run_observer(drift)
    np.testing.assert_array_equal(estimates[0], np.zeros((4, 2)))  # zero before the first step
    np.testing.assert_allclose(estimates[1:], np.broadcast_to(d[0], (11, 4, 2)), atol=1e-12)


def test_the_observer_averages_the_last_window_residuals():
    T, window = 12, 3
    d = np.zeros((T, 2))
    d[6:] = [0.3, 0.0]  # a step in the disturbance between t = 6 and t = 7
    estimates, _ = run_observer(None, window=window, T=T, disturbance=d)
    for t in range(1, T):
        seen = d[max(0, t - window) : t, 0]  # the disturbances the last `window` residuals contain
        np.testing.assert_allclose(estimates[t][:, 0], seen.mean(), atol=1e-12)


# ---- The residual observer recovers a constant disturbance.


def test_residual_observer_recovers_a_constant_disturbance(small_problem):
    A, B, _, _ = small_problem
    d = np.array([0.05, -0.02, 0.01])
    obs = ResidualObserver(A, B, window=5, runs=1, n=3)
    x = np.zeros((1, 3))
    rng = np.random.default_rng(0)
    for t in range(12):
        estimate = obs.update(t, x)
        u = rng.normal(size=(1, 2))
        obs.applied(u)
        x = x @ A.T + u @ B.T + d
    np.testing.assert_allclose(estimate[0], d, atol=1e-12)
