"""The candidates beyond the paper (issue 16, spc_cli/methods/diffctrl.py): rollout-diffctrl's held-out judge
(issue 25: the deployed controller on common flights, a paired test, and a start the rule can keep), its
flight budget, that it never reads the test flights, and the candidates' settings' refusals."""

from __future__ import annotations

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
from spc_cli.config import parse_config
from spc_cli.diffctrl import controller_cost
from spc_cli.methods import MethodInputs, parse_method
from spc_cli.methods.diffctrl import ROLLOUT_DIFFCTRL, RolloutFlights
from spc_cli.methods.step_rule import optimizer_settings
from spc_cli.mpc import divergence_bound
from spc_cli.optim import Box
from spc_cli.stages.common import RunContext
from spc_cli.stages.evaluate import _closed_loops, _conditions, _EvaluationData
from spc_cli.stages.refine import method_inputs
from spc_cli.surrogates import ScenarioSet
from spc_cli.sysid import least_squares, residuals
from tests.support.common import ROOT, SMOKE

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
