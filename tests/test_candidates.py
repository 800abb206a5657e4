"""Beyond the paper (issue 16): the candidates' gradients, the constraint at the solution, the held-out rule,
identification on plant data, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from spc_cli.artifacts import sha256_file
from spc_cli.cli import app
from spc_cli.optim import (
    Box,
    OptimizerSettings,
    augmented_lagrangian,
    minimize_with_constraint,
    paired_improvement_p_value,
    trust_region,
)
from spc_cli.surrogates import SurrogateEvaluation
from tests.support.common import SMOKE

runner = CliRunner()


# ---- the constrained solve and the held-out rule -----------------------------------------------------------------


@pytest.mark.parametrize("target", [np.array([1.6, -1.2, 0.0]), np.array([0.3, 0.2, -0.1])])
def test_the_constraint_holds_at_the_solution_with_the_kkt_multiplier(target):
    """min ‖θ − a‖² s.t. ‖θ‖² ≤ 1: θ* = a/‖a‖ with λ* = ‖a‖ − 1 when ‖a‖ > 1 (KKT), θ* = a with λ* = 0 inside."""

    def objective(theta):
        d = theta - target
        return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=float(d @ d))

    def constraint(theta):
        return float(theta @ theta) - 1.0, 2 * theta

    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=500, tol=1e-10)
    run = minimize_with_constraint(
        objective, constraint, np.zeros(3), Box.around(np.zeros(3), 5.0), settings, np.random.default_rng(0)
    )
    norm = np.linalg.norm(target)
    expected, multiplier = (target / norm, norm - 1.0) if norm > 1 else (target, 0.0)
    assert run.met and run.constraint_value <= 1e-4
    np.testing.assert_allclose(run.rounds[-1].theta, expected, atol=1e-4)
    assert abs(run.multiplier - multiplier) < 1e-3


def test_the_paired_test_on_common_flights():
    rng = np.random.default_rng(0)
    incumbent = 100.0 + 30.0 * rng.standard_normal(8)  # the flights differ much more than the controllers
    better = incumbent - 1.0 + 0.1 * rng.standard_normal(8)  # 1 lower on every flight: clear, though 1 ≪ 30
    assert paired_improvement_p_value(better, incumbent) < 1e-6
    # the same comparison unpaired (another draw of flights for the candidate) could not tell
    other = 100.0 + 30.0 * rng.standard_normal(8) - 1.0
    import scipy.stats

    assert scipy.stats.ttest_ind(other, incumbent, alternative="less").pvalue > 0.05
    # against scipy's paired test, and one-sided: a worse candidate has p near 1
    worse = incumbent + 1.0 + 0.1 * rng.standard_normal(8)
    assert paired_improvement_p_value(worse, incumbent) > 0.99
    expected = scipy.stats.ttest_rel(better, incumbent, alternative="less").pvalue
    assert paired_improvement_p_value(better, incumbent) == pytest.approx(expected, rel=1e-12)
    # the edge cases: identical costs, a constant shift, a diverged flight on either side
    assert paired_improvement_p_value(incumbent, incumbent) == 1.0
    assert paired_improvement_p_value(incumbent - 2.0, incumbent) == 0.0
    assert paired_improvement_p_value(np.where(np.arange(8) == 3, np.inf, better), incumbent) == 1.0
    assert paired_improvement_p_value(better, np.where(np.arange(8) == 3, np.inf, incumbent)) == 0.0
    with pytest.raises(ValueError, match="K ≥ 2"):
        paired_improvement_p_value(np.ones(1), np.ones(1))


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


# ---- the candidates' building blocks at known values (make mutate's survivors) -----------------------------------


def test_the_augmented_lagrangian_has_its_known_value_on_both_sides_of_the_kink():
    f = SurrogateEvaluation(value=1.0, gradient=np.array([1.0, 0.0]), self_cost=3.0, emp_cost=4.0)
    dg = np.array([0.0, 2.0])
    active = augmented_lagrangian(f, 0.2, dg, 0.5, 10.0)  # λ + μg = 2.5 > 0
    assert active.value == pytest.approx(1.0 + (2.5**2 - 0.5**2) / 20.0)
    np.testing.assert_allclose(active.gradient, [1.0, 5.0])
    inactive = augmented_lagrangian(f, -1.0, dg, 0.5, 10.0)  # λ + μg < 0: the constraint term is −λ²/(2μ)
    assert inactive.value == pytest.approx(1.0 - 0.25 / 20.0)
    np.testing.assert_allclose(inactive.gradient, [1.0, 0.0])
    assert (active.self_cost, active.emp_cost) == (3.0, 4.0)  # what the trace records passes through


def test_the_trust_region_is_the_box_scaled_neighbourhood_clipped_to_theta():
    box = Box(np.array([0.0, 0.0]), np.array([4.0, 1.0]))  # half-widths (2, 0.5)
    region = trust_region(box, np.array([2.0, 0.5]), 0.5)
    np.testing.assert_allclose(region.lower, [1.0, 0.25])
    np.testing.assert_allclose(region.upper, [3.0, 0.75])
    edge = trust_region(box, np.array([3.8, 0.1]), 0.5)
    np.testing.assert_allclose(edge.lower, [2.8, 0.0])
    np.testing.assert_allclose(edge.upper, [4.0, 0.35])


def test_the_constrained_solve_reports_its_rounds_its_penalty_and_when_it_gave_up():
    target = np.array([3.0, 0.0])

    def objective(theta):
        d = theta - target
        return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=0.0)

    def constraint(theta):
        return float(theta @ theta) - 1.0, 2 * theta

    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=500, tol=1e-10)
    seen = []

    def solve(**options):
        box = Box.around(np.zeros(2), 5.0)
        return minimize_with_constraint(
            objective, constraint, np.zeros(2), box, settings, np.random.default_rng(0), **options
        )

    run = solve(progress=lambda k, total: seen.append((k, total)))
    assert run.kkt and run.met and seen == [(k, 6) for k in range(1, len(run.rounds) + 1)]
    assert run.penalty >= 10.0 and run.multiplier == pytest.approx(2.0, abs=1e-3)  # λ* = ‖a‖ − 1
    cut = solve(penalty=0.01, max_rounds=2)
    # two rounds at a tiny penalty stay far outside the constraint: not met, not stopped by the KKT test, and
    # the second round, which did not cut the first one's violation by 4, grew μ tenfold
    assert not cut.met and not cut.kkt and cut.constraint_value > 0.5 and len(cut.rounds) == 2
    assert cut.penalty == pytest.approx(0.1)


def test_a_diverging_objective_stops_with_the_path_up_to_the_failure():
    """The refine stage keeps trace.failed.parquet for diagnosis: the error carries the iteration and every θ."""
    from spc_cli.optim import RefineDiverged, optimize

    calls = {"n": 0}

    def objective(theta, _emp):
        calls["n"] += 1
        value = float(theta @ theta) if calls["n"] < 4 else float("nan")
        return SurrogateEvaluation(value=value, gradient=2 * theta, self_cost=value)

    settings = OptimizerSettings(rule="fixed", scaling="none", step_size=0.1, max_iterations=20)
    start = np.array([1.0, -2.0])
    with pytest.raises(RefineDiverged, match="non-finite|NaN") as info:
        optimize(objective, start, start, Box.around(np.zeros(2), 5.0), settings, np.random.default_rng(0))
    error = info.value
    assert error.iteration >= 1 and len(error.trace["loss"]) == error.iteration
    np.testing.assert_allclose(error.trace["theta0"][0], 1.0)
    np.testing.assert_allclose(error.trace["theta1"][:2], [-2.0, -2.0 * 0.8])  # θ ← θ − 0.1·2θ
