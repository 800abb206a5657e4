"""The method families other than the SPC surrogates' (spc_cli/methods/cw_reg.py, references.py, ceiling.py,
diffctrl.py, onpolicy.py, least_squares.py): the baselines and references (CW-Reg at λ = 0, TPC with and without
the preview, the ceiling argmin_Θ V and what it needs), the candidates beyond the paper (rollout-diffctrl's held-out
judge on common flights, its flight budget, that it never reads the test flights), the on-policy methods (θ_emp
refit on their own flights, the flights they write as artifacts), and each family's settings' refusals."""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.artifacts import sha256_file
from spc_cli.cli import app
from spc_cli.config import load_config, parse_config
from spc_cli.diffctrl import controller_cost
from spc_cli.errors import ConfigError
from spc_cli.methods import MethodInputs, parse_method
from spc_cli.methods.diffctrl import ROLLOUT_DIFFCTRL, RolloutFlights
from spc_cli.methods.step_rule import optimizer_settings
from spc_cli.mpc import divergence_bound
from spc_cli.optim import Box, OptimizerSettings, optimize
from spc_cli.stages.common import RunContext, rng_stream
from spc_cli.stages.evaluate import _closed_loops, _conditions, _EvaluationData
from spc_cli.stages.refine import method_inputs
from spc_cli.surrogates import ScenarioSet, cw_reg_objective, plan_only_objective
from spc_cli.sysid import PredictionLoss, least_squares, residuals
from spc_cli.systems import build_task, full_linear_model
from tests.support.common import ROOT, SMOKE, SMOKE_QUAD, smoke_raw

# ---- Baselines and references: CW-Reg at λ = 0, TPC with and without the preview, the ceiling


def test_cw_reg_with_zero_lambda_stays_at_tpc(small_problem):
    A, B, cost, sc = small_problem
    model = full_linear_model(*B.shape)
    rng = np.random.default_rng(5)
    X = np.empty((6, 11, 3))
    U = rng.normal(size=(6, 10, 2))
    X[:, 0] = rng.normal(size=(6, 3))
    for t in range(10):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + 0.05 * rng.normal(size=(6, 3))
    theta_tpc = least_squares(model, X, U).theta
    pred = PredictionLoss.from_data(model, X, U)
    scenarios = ScenarioSet(x0=X[:, 0], W=sc.W[:, :10].repeat(2, axis=0)[:6])
    scale_ctrl = plan_only_objective(model, theta_tpc, scenarios, cost).value

    def objective(lam):
        return lambda th, _e: cw_reg_objective(model, th, scenarios, cost, pred, lam, pred.value(theta_tpc), scale_ctrl)

    settings = OptimizerSettings(max_iterations=50)
    box = Box.around(theta_tpc, 0.2)
    res = optimize(objective(0.0), theta_tpc, theta_tpc, box, settings, np.random.default_rng(0))
    np.testing.assert_allclose(res.theta, theta_tpc, atol=1e-10)
    moved = optimize(objective(5.0), theta_tpc, theta_tpc, box, settings, np.random.default_rng(0))
    # the control term pulls θ away from θ_TPC, to a point where CW-Reg is lower than at θ_TPC
    assert np.linalg.norm(moved.theta - theta_tpc) > 1e-3 * np.linalg.norm(theta_tpc)
    assert objective(5.0)(moved.theta, None).value < objective(5.0)(theta_tpc, None).value - 1e-6


def test_tpc_plus_preview_differs_from_tpc_only_in_the_preview():
    cfg = load_config(SMOKE_QUAD)
    assert cfg.disturbance_mode("tpc") == "none" and cfg.disturbance_mode("tpc+preview") == "preview"
    task = build_task(cfg)
    theta = task.theta_nominal
    x0 = [task.r[0] + 0.05]
    plain = task.closed_loop(theta, x0, mode="none").flights[0]
    zero = task.closed_loop(theta, x0, mode="preview", w_bar=np.zeros((task.horizon, 8))).flights[0]
    np.testing.assert_allclose(zero.U, plain.U, atol=1e-10)  # a zero preview is exactly TPC's controller
    w_bar = np.zeros((task.horizon, 8))
    w_bar[:, 3] = 0.35 * task.plant.params.dt_s  # the steady wind's velocity increment per step
    shifted = task.closed_loop(theta, x0, mode="preview", w_bar=w_bar).flights[0]
    assert np.abs(shifted.U - plain.U).max() > 1e-3


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda c: c["refine"].update(cw_reg={"lambda": -1.0}), "refine.cw_reg.lambda"),
        (lambda c: c["cost"].update(Q=[1.0, 0.0]), "cost.Q"),
        (lambda c: c["evaluate"].update(methods=["tpc", "magic-spc"]), "evaluate.methods.1"),
        (lambda c: c["evaluate"].update(methods=["tpc", "f-spc+warp"]), "evaluate.methods.1"),
    ],
    ids=["negative-lambda", "diffctrl-indefinite-Q", "unknown-method", "unknown-variant"],
)
def test_bad_baseline_config_names_the_field(edit, field):
    raw = yaml.safe_load(SMOKE.read_text())
    edit(raw)
    with pytest.raises(ConfigError, match=rf"s\.yaml: {field}\b"):
        parse_config(copy.deepcopy(raw), "s.yaml")


def test_bad_baseline_config_through_the_cli_writes_nothing(tmp_path):
    raw = yaml.safe_load(SMOKE.read_text())
    raw["refine"]["cw_reg"] = {"lambda": -0.5}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = CliRunner().invoke(app, ["collect", "--config", str(path), "--workdir", str(tmp_path / "run")])
    assert result.exit_code == 2 and "refine.cw_reg.lambda" in result.stderr
    assert not (tmp_path / "run").exists()


# ---- The ceiling reference (argmin_Θ V).


@pytest.mark.parametrize("lag", [0.0, 0.6])
def test_the_ceiling_gradient_matches_central_differences(lag):
    # V(θ) through the true plant, with and without an actuator lag the model does not know
    raw = smoke_raw()
    raw["system"]["actuator_lag"] = lag
    task = build_task(parse_config(raw))
    X, U, _ = task.collect(np.random.default_rng(0), 6)
    theta = least_squares(task.model, X, U).theta
    rng = np.random.default_rng(1)
    w_bar = 0.02 * rng.normal(size=(task.horizon, 2))
    deploy = task.deployment_scenarios(rng_stream(0, "deploy"))
    for _ in range(3):
        v = rng.normal(size=theta.shape)
        v /= np.linalg.norm(v)
        h = 1e-5
        analytic = task.deployment_objective(theta, w_bar, deploy).gradient @ v
        fd = (
            task.deployment_objective(theta + h * v, w_bar, deploy).value
            - task.deployment_objective(theta - h * v, w_bar, deploy).value
        ) / (2 * h)
        assert abs(analytic - fd) < 1e-6 * abs(fd)
    # and its value is V as evaluate computes it
    np.testing.assert_allclose(
        task.deployment_objective(theta, w_bar, deploy).value, task.deployment_cost(theta, w_bar, deploy), rtol=1e-12
    )


@pytest.fixture
def smoke_reports(smoke_run):
    return pd.read_csv(smoke_run / "reports" / "smoke" / "per_seed.csv")


@pytest.mark.end_to_end
def test_the_ceiling_is_at_or_below_every_method_on_the_smoke_config(smoke_reports):
    V = smoke_reports[smoke_reports.metric == "deployment_cost"].pivot(index="seed", columns="method", values="value")
    methods = [m for m in V.columns if m != "ceiling"]
    assert "oracle" in methods and "f-spc" in methods and "f-spc@lipschitz" in methods
    for m in methods:
        assert np.all(V["ceiling"] <= V[m] * (1 + 1e-9)), m
    gap = smoke_reports[(smoke_reports.metric == "gap_closed") & (smoke_reports.method == "ceiling")]
    np.testing.assert_allclose(gap.value, 1.0)  # the reference closes its own gap


def test_a_ceiling_needs_a_truth(tmp_path):
    raw = yaml.safe_load((ROOT / "configs" / "smoke-quadrotor.yaml").read_text())
    raw["refine"]["methods"].append("ceiling")
    with pytest.raises(ConfigError, match="refine.methods"):
        parse_config(raw, "q.yaml")


def test_v_of_a_tracking_model_plans_with_its_reference_propagation_as_the_ceiling_does():
    # the smoke benchmark (its truth known) with its model taken around a moving reference: a tracking model
    import dataclasses

    from spc_cli.reference_propagation import ReferencePropagation

    task = build_task(parse_config(smoke_raw()))
    X, U, _ = task.collect(np.random.default_rng(0), 6)
    theta = least_squares(task.model, X, U).theta
    steps = np.arange(task.horizon + 1)[:, None]
    reference = ReferencePropagation(
        states=np.hstack([2.0 * np.sin(0.2 * steps), 1.0 * np.cos(0.3 * steps)]),
        inputs=np.full((task.horizon, 1), 0.5),
    )
    tracking = dataclasses.replace(task, model=dataclasses.replace(task.model, propagation=reference))
    w_bar = np.zeros((task.horizon, 2))
    deploy = task.deployment_scenarios(rng_stream(0, "deploy"))
    V = tracking.deployment_cost(theta, w_bar, deploy)
    # the ceiling's objective (its own Riccati solve, with W̄ + d(θ)) is the same V
    assert V == pytest.approx(tracking.deployment_objective(theta, w_bar, deploy).value, rel=1e-12)
    # the term is not negligible here: planning without it gives the regulation model's V, far from it
    assert abs(V - task.deployment_cost(theta, w_bar, deploy)) > 1e-2 * V


# ---- Candidates beyond the paper: rollout-diffctrl's held-out judge, its flight budget and data

runner = CliRunner()


#: the smoke benchmark with rollout-diffctrl alone: a budget of 5 × 2 flights, 2 judge flights: 2 rounds
ROLLOUT_SETS = [
    "--set", "refine.methods=[rollout-diffctrl]", "--set", "refine.lipschitz_ablation=false",
    "--set", "refine.optimizer_by_method={}", "--set", "refine.cw_reg.sweep=[]",
    "--set", "evaluate.methods=[tpc,rollout-diffctrl]", "--set", "refine.onpolicy.updates=5",
    "--set", "refine.rollout_diffctrl.judge_flights=2",
]  # fmt: skip


def test_a_flight_budget_smaller_than_one_round_is_one_line_naming_the_field_and_writes_nothing(tmp_path):
    # the judge of θ_TPC and of one round (3 flights each) and its 2 training flights: 8 > the budget of 5 × 1
    sets = [
        *ROLLOUT_SETS,
        "--set",
        "refine.rollout_diffctrl.judge_flights=3",
        "--set",
        "refine.onpolicy.flights_per_update=1",
    ]
    res = runner.invoke(app, ["run", "--config", str(SMOKE), "--data-root", str(tmp_path / "d"), *sets])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "refine.rollout_diffctrl.judge_flights" in res.stderr and "budget of 5" in res.stderr
    assert not (tmp_path / "d").exists()


@pytest.mark.end_to_end
def test_rollout_diffctrl_never_reads_the_test_flights(tmp_path):
    """The held-out flights are the method's own: corrupting the test split of the collected flights (which only
    evaluate reads) leaves its refined θ and its trace exactly as they were."""
    sets = ROLLOUT_SETS
    results = []
    for corrupt in (False, True):
        run = tmp_path / f"run-{corrupt}"
        for stage in ("collect", "identify", "build-scenarios"):
            res = runner.invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(run), "-q", *sets])
            assert res.exit_code == 0, res.stderr
        if corrupt:
            path = run / "collect" / "trajectories.parquet"
            frame = pd.read_parquet(path)
            test_rows = frame["split"] == "test"
            assert test_rows.any()
            value_columns = [c for c in frame.columns if c[0] in "xu" and c[1:].isdigit()]
            frame.loc[test_rows, value_columns] = 1e6
            frame.to_parquet(path)
            # the collect manifest records the file's hash: restate it, so only the test rows differ
            manifest_path = path.parent / "manifest.json"
            manifest = json.loads(manifest_path.read_text())
            manifest["outputs"]["trajectories.parquet"] = sha256_file(path)
            manifest_path.write_text(json.dumps(manifest))
        res = runner.invoke(app, ["refine", "--config", str(SMOKE), "--workdir", str(run), "-q", "--force", *sets])
        assert res.exit_code == 0, res.stderr
        kept = np.load(run / "refine" / "rollout-diffctrl" / "model.npz")["theta"]
        diag = json.loads((run / "refine" / "rollout-diffctrl" / "manifest.json").read_text())["diagnostics"]
        assert diag["held_out_rounds"] >= 1  # rounds were optimized and judged, not only θ_TPC
        # every judged round's θ enters these: its judge cost and its test against the incumbent
        results.append((kept, diag["held_out_best_round_ratio"], diag["held_out_min_p_value"]))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    assert results[0][1:] == results[1][1:]


# ---- bad input -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("item", "field"),
    [
        ("refine.pc_diffctrl.epsilon=-0.1", "refine.pc_diffctrl.epsilon"),
        ("refine.rollout_diffctrl.trust_radius=0", "refine.rollout_diffctrl.trust_radius"),
        ("refine.rollout_diffctrl.judge_flights=1", "refine.rollout_diffctrl.judge_flights"),
        ("refine.rollout_diffctrl.test_level=0", "refine.rollout_diffctrl.test_level"),
        ("refine.rollout_diffctrl.test_level=1", "refine.rollout_diffctrl.test_level"),
    ],
)
def test_bad_candidate_settings_are_one_line_naming_the_field_and_write_nothing(tmp_path, item, field):
    res = runner.invoke(app, ["run", "--config", str(SMOKE), "--data-root", str(tmp_path / "d"), "--set", item])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert field in res.stderr
    assert not (tmp_path / "d").exists()


# ---- rollout-diffctrl's held-out judge (issue 25): the deployed controller on common flights, a paired test, and a
# start that the rule can keep.


def context(name: str, tmp_path, **system):
    raw = yaml.safe_load((ROOT / "configs" / name).read_text())
    raw["system"].update(system)
    cfg = parse_config(raw)
    return RunContext(config=cfg, config_path=ROOT / "configs" / name, seed=0, workdir=tmp_path, quiet=True)


@pytest.mark.parametrize(
    ("name", "system"), [("smoke.yaml", {}), ("smoke-quadrotor.yaml", {"measurement_noise_std": 0.02})]
)
def test_the_judges_cost_is_evaluates_closed_loop_cost_on_the_same_flights(tmp_path, name, system):
    data_ctx = context(name, tmp_path, **system)
    E, dU = data_ctx.data_task.model_coordinates(*data_ctx.data_task.collect(np.random.default_rng(0), 6))
    theta = least_squares(data_ctx.data_task.model, E, dU).theta
    ctx = dataclasses.replace(data_ctx, theta_tpc=theta)  # the run's context once θ_TPC is known
    task = ctx.task
    scenarios = ScenarioSet(x0=E[:, 0].copy(), W=residuals(task.model, theta, E, dU))
    n, m = len(task.state_names), len(task.input_names)
    # learned weights other than the task's: the judge flies the controller with them
    log_w = np.log(np.concatenate([np.diag(task.cost.Q), np.diag(task.cost.R)])) + np.linspace(-0.5, 0.5, n + m)
    params = np.concatenate([theta, log_w])
    p = theta.size

    def split(par):
        return par[:p], controller_cost(par[p : p + n], par[p + n :], task.cost.P)

    inputs = MethodInputs(
        config=ctx.config, source=str(ctx.config_path), task=task, seed=0, method=parse_method("rollout-diffctrl"),
        scenarios=scenarios, theta0=theta, theta_emp0=theta, box=Box(theta - 1, theta + 1), start=theta,
        training_data=lambda: (E, dU), deployment=None, rng=ctx.rng, log=print, detail=print,
        divergence_bound=lambda: divergence_bound(E), progress=None,
    )  # fmt: skip
    flights = RolloutFlights(inputs, E, dU, None, split)
    costs = flights.judge(params)
    assert costs.shape == (ctx.config.refine.rollout_diffctrl.judge_flights,) and np.all(np.isfinite(costs))
    # evaluate's closed loop of the same controller on the judge's cases: its closed-loop cost is their mean
    data = _EvaluationData(
        X_te=E, U_te=dU, X_tr=E, U_tr=dU, w_bar=scenarios.w_bar, deploy=None, cases=flights.cases,
        bounds=ctx.config.input_bounds(), conditions=_conditions(ctx.config, 0)[:1], divergence_bound=divergence_bound(E),
    )  # fmt: skip
    by_condition, *_ = _closed_loops(ctx, "rollout-diffctrl", data, *split(params), "none", scenarios.w_bar)
    assert np.mean(costs) == pytest.approx(by_condition["nominal"]["cl_cost"], rel=1e-12)
    # common random numbers: the same flights, noise included, for every controller it judges
    np.testing.assert_array_equal(flights.judge(params), costs)
    assert flights.flown == 2 * len(flights.cases)
    other = flights.judge(np.concatenate([theta, log_w + 0.3]))
    assert not np.array_equal(other, costs)


def test_with_a_world_model_that_misleads_diffctrl_the_rule_keeps_theta_tpc(tmp_path):
    """DiffCtrl scores its plans under a world model; with one whose input acts the other way round, its rounds
    optimize toward controllers that the plant punishes. The judge flies them on the plant and keeps θ_TPC."""
    runner = CliRunner()
    for stage in ("collect", "identify", "build-scenarios"):
        res = runner.invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(tmp_path), "-q", *ROLLOUT_SETS])
        assert res.exit_code == 0, res.stderr
    from spc_cli.config import load_config

    overrides = tuple(ROLLOUT_SETS[1::2])
    ctx = RunContext(config=load_config(SMOKE, overrides), config_path=SMOKE, seed=0, workdir=tmp_path, quiet=True)
    inputs = method_inputs(ctx, "rollout-diffctrl")
    model = ctx.task.model
    A, B = model.matrices(inputs.theta0)
    misleading = least_squares(model, *_flights_of(A, -B, ctx)).theta  # a world whose input has the wrong sign
    assert np.linalg.norm(model.matrices(misleading)[1] + B) < 1e-8
    setup = ROLLOUT_DIFFCTRL.build(replace(inputs, theta0=misleading))
    setup.start = np.concatenate([inputs.theta0, setup.start[inputs.theta0.size :]])  # it starts from θ_TPC
    settings = optimizer_settings(inputs, setup)
    res = setup.solve(setup, settings, None, None, np.random.default_rng(0))
    flights = setup.rollout
    assert len(flights.judged) >= 2 and flights.chosen == 0
    assert all(not r.adopted and r.p_value >= ctx.config.refine.rollout_diffctrl.test_level for r in flights.judged[1:])
    np.testing.assert_array_equal(res.theta, setup.start)
    assert res.thetas.shape[0] == 1 and "θ_TPC's own controller kept" in res.stop_reason  # the trace ends there


def _flights_of(A, B, ctx):
    """Noise-free flights of x⁺ = Ax + Bu under random inputs (a world model least squares recovers exactly)."""
    rng = np.random.default_rng(3)
    n, m = B.shape
    X = np.zeros((4, 30, n))
    U = rng.normal(size=(4, 29, m))
    X[:, 0] = rng.normal(size=(4, n))
    for t in range(29):
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T
    return X, U


def test_a_won_round_is_kept_and_the_trace_ends_at_its_last_row():
    """The path where a round wins (chosen > 0): the result is that round's θ, its trace ends at that round's last
    row (the rejected round after it is left out), and the judge's mean costs sit at each judged round's last row."""
    from types import SimpleNamespace

    from spc_cli.methods import Problem as MethodSetup
    from spc_cli.methods.diffctrl import JudgedRound
    from spc_cli.methods.diffctrl import rollout_result as _rollout_result
    from spc_cli.optim import Box, OptimizerSettings, optimize
    from spc_cli.surrogates import SurrogateEvaluation

    def bowl(theta, _emp):
        d = theta - np.array([0.5, -0.2])
        return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=float(d @ d))

    box = Box(-np.ones(2), np.ones(2))
    settings = OptimizerSettings(max_iterations=3, tol=1e-12)
    first = optimize(bowl, np.zeros(2), np.zeros(2), box, settings, np.random.default_rng(0))
    second = optimize(bowl, first.theta, first.theta, box, settings, np.random.default_rng(0))
    judged = [
        JudgedRound(np.zeros(2), np.array([10.0, 12.0]), float("nan"), True),
        JudgedRound(first.theta, np.array([8.0, 9.0]), 0.01, True),  # round 1 won
        JudgedRound(second.theta, np.array([8.5, 9.5]), 0.9, False),  # round 2 did not
    ]
    flights = SimpleNamespace(judged=judged, chosen=1, stopped=False, cases=[None, None], failure=None)
    setup = MethodSetup(bowl, np.zeros(2), box, lambda p: (p, None))
    rows_first = first.trace["loss"].size
    res = _rollout_result([first, second], setup, flights, SimpleNamespace(patience=2, test_level=0.05))
    np.testing.assert_array_equal(res.theta, first.theta)
    assert res.thetas.shape[0] == rows_first and np.array_equal(res.thetas[-1], first.theta)
    assert res.trace["held_out_cost"][0] == 11.0 and res.trace["held_out_cost"][-1] == 8.5
    assert np.isnan(res.trace["held_out_cost"][1:-1]).all() and res.trace["held_out_p_value"][-1] == 0.01
    assert res.steps == first.steps and "round 1 of 2 kept (p = 0.01" in res.stop_reason


def test_a_failed_batch_of_training_flights_is_the_stop_it_names():
    from types import SimpleNamespace

    from spc_cli.methods import Problem as MethodSetup
    from spc_cli.methods.diffctrl import JudgedRound
    from spc_cli.methods.diffctrl import rollout_result as _rollout_result
    from spc_cli.optim import Box, OptimizerSettings, optimize
    from spc_cli.surrogates import SurrogateEvaluation

    def bowl(theta, _emp):
        return SurrogateEvaluation(value=float(theta @ theta), gradient=2 * theta, self_cost=float(theta @ theta))

    box = Box(-np.ones(2), np.ones(2))
    first = optimize(
        bowl, np.full(2, 0.5), np.zeros(2), box, OptimizerSettings(max_iterations=2), np.random.default_rng(0)
    )
    judged = [
        JudgedRound(np.full(2, 0.5), np.ones(2), float("nan"), True),
        JudgedRound(first.theta, np.ones(2), 1.0, False),
    ]
    failure = "the training flights of round 2 failed: the LQR of the current θ destabilized the plant"
    flights = SimpleNamespace(judged=judged, chosen=0, stopped=False, cases=[None, None], failure=failure)
    setup = MethodSetup(bowl, np.full(2, 0.5), box, lambda p: (p, None))
    res = _rollout_result([first], setup, flights, SimpleNamespace(patience=2, test_level=0.05))
    assert res.stop_reason.endswith(f"({failure})") and "no flights left" not in res.stop_reason


# ---- On-policy methods: θ_emp refit on their own flights, which they write as artifacts


def test_refit_on_the_original_flights_only_returns_theta_tpc(tmp_path):
    from spc_cli.methods.onpolicy import OnPolicyData
    from spc_cli.stages.common import RunContext, load_trajectories
    from spc_cli.stages.refine import method_inputs

    run = tmp_path / "run"
    for stage in ("collect", "identify"):
        assert runner.invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, run)
    assert runner.invoke(app, ["build-scenarios", "--config", str(SMOKE), "--workdir", str(run), "-q"]).exit_code == 0
    E, U = ctx.task.model_coordinates(*load_trajectories(ctx).split("train"))
    theta_emp, scenarios = OnPolicyData(method_inputs(ctx, "r-spc"), E, U, budget=2).refit()
    np.testing.assert_allclose(theta_emp, np.load(run / "identify" / "model.npz")["theta"], rtol=1e-12, atol=1e-14)
    assert scenarios.count == E.shape[0]


@pytest.mark.end_to_end
def test_onpolicy_methods_write_their_flights_as_artifacts(tmp_path):
    result = runner.invoke(
        app,
        [
            "run",
            "--config",
            str(SMOKE),
            "--seeds",
            "0",
            "--data-root",
            str(tmp_path / "d"),
            "--out",
            str(tmp_path / "rep"),
            "--no-figures",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.stderr
    run = tmp_path / "d" / "smoke" / "seed-0"
    cfg = load_config(SMOKE)
    budget = cfg.n_train + cfg.refine.onpolicy.flights_per_update * cfg.refine.n_updates
    for method in ("u-spc-onpolicy", "r-spc", "iter-ls"):
        metrics = json.loads((run / "evaluate" / method / "metrics.json").read_text())
        diag = json.loads((run / "refine" / method / "manifest.json").read_text())["diagnostics"]
        # every update flies its batch, unless the method's own controller destabilized the plant (then it ends
        # there, a result that counts, with the flights it flew)
        ended_early = "failed" in diag["stop_reason"]
        assert metrics["n_plant_flights"] == budget or (ended_early and metrics["n_plant_flights"] < budget)
        flown = (metrics["n_plant_flights"] - cfg.n_train) // cfg.refine.onpolicy.flights_per_update
        for j in range(1, flown + 1):
            folder = run / "refine" / method / "flights" / f"update-{j}"
            manifest = json.loads((folder / "manifest.json").read_text())
            assert manifest["stage"] == "onpolicy-collect" and manifest["n_flights"] == 2
            assert pd.read_parquet(folder / "trajectories.parquet").traj.nunique() == 2
        assert not (run / "refine" / method / "flights" / f"update-{flown + 1}").exists()
        trace = pd.read_parquet(run / "refine" / method / "trace.parquet")
        assert trace.flights.iloc[-1] == metrics["n_plant_flights"]
    assert (
        json.loads((run / "refine" / "r-spc" / "manifest.json").read_text())["diagnostics"]["n_plant_flights"] == budget
    )
    assert json.loads((run / "evaluate" / "tpc" / "metrics.json").read_text())["n_plant_flights"] == cfg.n_train
    assert "On-policy refinement at an equal flight budget" in (tmp_path / "rep" / "details.md").read_text()


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda c: c["refine"].update(onpolicy={"flights_per_update": 0}), "refine.onpolicy.flights_per_update"),
        (lambda c: c["refine"].update(onpolicy={"rho": -0.1}), "refine.onpolicy.rho"),
        (lambda c: c["refine"].update(tau=600), "refine.tau"),
    ],
    ids=["budget-below-one", "negative-rho", "tau-above-K"],
)
def test_bad_onpolicy_config_names_the_field(tmp_path, edit, field):
    raw = yaml.safe_load(SMOKE.read_text())
    edit(raw)
    with pytest.raises(ConfigError, match=rf"s\.yaml: {field}\b"):
        parse_config(raw, "s.yaml")
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = runner.invoke(app, ["collect", "--config", str(path), "--workdir", str(tmp_path / "run")])
    assert result.exit_code == 2 and field in result.stderr and not (tmp_path / "run").exists()
