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
from spc_cli.diffctrl import diffctrl_loss
from spc_cli.model import AffineParametricModel
from spc_cli.refine import Box, OptimizerSettings, minimize_with_constraint, select_by_held_out
from spc_cli.surrogates import SurrogateEvaluation, augmented_lagrangian
from spc_cli.sysid import (
    PredictionLoss,
    least_squares,
    noise_model_least_squares,
    noise_model_loss,
    weighted_least_squares,
    weighted_prediction_loss,
)
from spc_cli.systems import full_linear_model

from .conftest import SMOKE, central_difference
from .test_baselines import diffctrl_problem as _diffctrl_problem

runner = CliRunner()
diffctrl_problem = _diffctrl_problem  # the fixture, shared with the DiffCtrl tests


def closed_loop_data(seed: int, n_traj: int = 40, T: int = 40, correlation: float = 0.9):
    """Flights of a 3-state plant under an LQR with excitation, disturbed by a biased AR(1) process."""
    rng = np.random.default_rng(seed)
    A = np.array([[1.02, 0.10, 0.0], [0.0, 0.97, 0.12], [0.04, 0.0, 0.94]])
    B = np.array([[0.0, 0.06], [0.10, 0.0], [0.02, 0.10]])
    K = np.array([[0.3, 1.2, 0.4], [0.5, 0.3, 1.4]])  # a stabilizing gain (checked below)
    assert max(abs(np.linalg.eigvals(A - B @ K))) < 0.99
    X = np.zeros((n_traj, T + 1, 3))
    U = np.zeros((n_traj, T, 2))
    X[:, 0] = rng.normal(size=(n_traj, 3))
    w = np.zeros((n_traj, 3))
    for t in range(T):
        U[:, t] = -X[:, t] @ K.T + 0.3 * rng.normal(size=(n_traj, 2))
        w = correlation * w + 0.05 * rng.normal(size=(n_traj, 3))
        X[:, t + 1] = X[:, t] @ A.T + U[:, t] @ B.T + w + np.array([0.004, -0.003, 0.002])
    return np.concatenate([A.ravel(), B.ravel()]), X, U


# ---- gradients against central differences -------------------------------------------------------------------


@pytest.mark.parametrize("multiplier", [0.0, 0.7])
@pytest.mark.parametrize("bound", [0.5, 1.5])  # the constraint's shifted value on both sides of zero
def test_pc_diffctrl_augmented_lagrangian_gradient_matches_central_differences(diffctrl_problem, multiplier, bound):
    model, params, theta_world, task_cost, windows = diffctrl_problem
    p = model.n_params
    rng = np.random.default_rng(3)
    X, U = rng.normal(size=(6, 9, 3)), rng.normal(size=(6, 8, 2))
    pred = PredictionLoss.from_data(model, X, U)
    scale = pred.value(params[:p])

    def g(par):
        grad = np.zeros_like(par)
        grad[:p] = pred.gradient(par[:p]) / scale
        return pred.value(par[:p]) / scale - bound, grad

    def al(par):
        return augmented_lagrangian(
            diffctrl_loss(model, par, theta_world, task_cost, windows), *g(par), multiplier, 10.0
        )

    shifted = multiplier + 10.0 * g(params)[0]
    assert (shifted > 0) == (bound < 1.0)  # the max(0, ·) term is active in one case, inactive in the other
    numeric = central_difference(lambda par: al(par).value, params, h=1e-6)
    assert np.linalg.norm(al(params).gradient - numeric) / np.linalg.norm(numeric) < 1e-6


def test_noise_model_loss_gradient_matches_central_differences_and_vanishes_at_its_fit():
    _, X, U = closed_loop_data(0, n_traj=8, T=20)
    model = full_linear_model(3, 2)
    fit = noise_model_least_squares(model, X, U, max_alternations=1000)
    rng = np.random.default_rng(1)
    theta, noise = fit.theta + 0.05 * rng.normal(size=15), fit.noise_dynamics + 0.1 * rng.normal(size=(3, 3))
    _, g_theta, g_noise = noise_model_loss(model, theta, noise, X, U)
    num_theta = central_difference(lambda th: noise_model_loss(model, th, noise, X, U)[0], theta)
    num_noise = central_difference(
        lambda ph: noise_model_loss(model, theta, ph.reshape(3, 3), X, U)[0], noise.ravel()
    ).reshape(3, 3)
    assert np.linalg.norm(g_theta - num_theta) / np.linalg.norm(num_theta) < 1e-6
    assert np.linalg.norm(g_noise - num_noise) / np.linalg.norm(num_noise) < 1e-6
    # at the alternation's end both blocks are stationary: Φ exactly (its block was solved last), θ to the
    # alternation's linear rate (4 decades below the gradient at the least-squares start, Φ = 0)
    start = least_squares(model, X, U).theta
    _, g_start, _ = noise_model_loss(model, start, np.zeros((3, 3)), X, U)
    _, g_theta, g_noise = noise_model_loss(model, fit.theta, fit.noise_dynamics, X, U)
    assert fit.converged and np.linalg.norm(g_noise) < 1e-12
    assert np.linalg.norm(g_theta) < 1e-4 * np.linalg.norm(g_start)
    assert all(a >= b - 1e-15 for a, b in zip(fit.losses, fit.losses[1:], strict=False))  # never rises


def test_weighted_loss_gradient_matches_central_differences_and_vanishes_at_its_fit():
    _, X, U = closed_loop_data(1, n_traj=6, T=15)
    model = full_linear_model(3, 2)
    S = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.2], [0.0, 0.2, 0.5]])
    theta = weighted_least_squares(model, X, U, S).theta
    value, grad = weighted_prediction_loss(model, theta + 0.1, S, X, U)
    numeric = central_difference(lambda th: weighted_prediction_loss(model, th, S, X, U)[0], theta + 0.1)
    assert np.linalg.norm(grad - numeric) / np.linalg.norm(numeric) < 1e-6
    assert np.linalg.norm(weighted_prediction_loss(model, theta, S, X, U)[1]) < 1e-10


# ---- what the identifications do on plant data -----------------------------------------------------------------


def test_a_one_step_weighting_is_inert_when_every_row_has_its_own_parameters_and_not_otherwise():
    """With (A, B) free entry by entry every state equation has the same regressors, so any weight S gives the
    least-squares θ (Zellner's seemingly-unrelated-regressions identity): P-weighted LS is TPC. A model whose
    parameter enters two rows (a shared input gain) is moved by the weight."""
    _, X, U = closed_loop_data(2)
    full = full_linear_model(3, 2)
    S = np.diag([10.0, 1.0, 0.1])
    np.testing.assert_allclose(
        weighted_least_squares(full, X, U, S).theta, least_squares(full, X, U).theta, rtol=1e-9, atol=1e-12
    )
    A_basis = np.zeros((1, 3, 3))
    B_basis = np.zeros((1, 3, 2))
    B_basis[0, 1, 0] = B_basis[0, 2, 1] = 1.0  # one gain shared by two rows
    A_const = np.array([[1.02, 0.10, 0.0], [0.0, 0.97, 0.12], [0.04, 0.0, 0.94]])
    B_const = np.array([[0.0, 0.06], [0.0, 0.0], [0.02, 0.0]])
    shared = AffineParametricModel(A_const=A_const, B_const=B_const, A_basis=A_basis, B_basis=B_basis, names=("b",))
    weighted, plain = weighted_least_squares(shared, X, U, S).theta, least_squares(shared, X, U).theta
    assert abs(weighted[0] - plain[0]) > 1e-4


def test_the_noise_model_removes_most_of_the_closed_loop_bias_on_plant_data():
    """Closed-loop flights under an AR(1) disturbance (correlation 0.9): least squares is biased, the fit with
    the noise model is consistent in the noise's colour; over 5 seeds its error is less than half of LS's."""
    errors_ls, errors_ar = [], []
    model = full_linear_model(3, 2)
    for seed in range(5):
        truth, X, U = closed_loop_data(seed, n_traj=60)
        errors_ls.append(np.linalg.norm(least_squares(model, X, U).theta - truth))
        errors_ar.append(np.linalg.norm(noise_model_least_squares(model, X, U).theta - truth))
    assert np.mean(errors_ar) < 0.5 * np.mean(errors_ls), (errors_ls, errors_ar)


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


def test_the_held_out_rule_picks_the_lowest_held_out_cost_and_stops_after_its_patience():
    assert select_by_held_out([5.0, 3.0, 4.0, 4.5], patience=2) == (1, True)  # two rises after the best: stop
    assert select_by_held_out([5.0, 3.0, 4.0], patience=2) == (1, False)  # one rise: go on
    assert select_by_held_out([5.0, 4.0, 3.0], patience=2) == (2, False)
    with pytest.raises(ValueError, match="no held-out"):
        select_by_held_out([], patience=2)


def test_rollout_diffctrl_never_reads_the_test_flights(tmp_path):
    """The held-out flights are the method's own: corrupting the test split of the collected flights (which only
    evaluate reads) leaves its refined θ and its trace exactly as they were."""
    sets = ["--set", "refine.methods=[rollout-diffctrl]", "--set", "refine.lipschitz_ablation=false"]
    sets += ["--set", "refine.optimizer_by_method={}", "--set", "refine.cw_reg.sweep=[]"]
    sets += ["--set", "evaluate.methods=[tpc,rollout-diffctrl]"]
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
        results.append(np.load(run / "refine" / "rollout-diffctrl" / "model.npz")["theta"])
        trace = pd.read_parquet(run / "refine" / "rollout-diffctrl" / "trace.parquet")
        assert trace["held_out_cost"].notna().any()
    np.testing.assert_array_equal(results[0], results[1])


# ---- bad input -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("item", "field"),
    [
        ("refine.pc_diffctrl.epsilon=-0.1", "refine.pc_diffctrl.epsilon"),
        ("refine.rollout_diffctrl.trust_radius=0", "refine.rollout_diffctrl.trust_radius"),
        ("refine.rollout_diffctrl.held_out_fraction=1", "refine.rollout_diffctrl.held_out_fraction"),
        ("refine.rollout_diffctrl.held_out_fraction=0", "refine.rollout_diffctrl.held_out_fraction"),
    ],
)
def test_bad_candidate_settings_are_one_line_naming_the_field_and_write_nothing(tmp_path, item, field):
    res = runner.invoke(app, ["run", "--config", str(SMOKE), "--data-root", str(tmp_path / "d"), "--set", item])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert field in res.stderr
    assert not (tmp_path / "d").exists()


def test_every_refine_method_without_a_step_rule_has_its_closed_form():
    from spc_cli.methods import METHODS
    from spc_cli.stages.refine import CLOSED_FORM_METHODS

    assert set(CLOSED_FORM_METHODS) == {m for m, info in METHODS.items() if info.refined and not info.step_rule}
