"""Section IV's checks (spc_cli/theory.py) on hand-made refine traces whose every number is known.

Theorem 5's bound along a path, ``2 (L̃(θ0) − L̃_best) / (η k)`` for a constant step and
``(L̃(θ0) − L̃_best) / (σ α_min k)`` for Armijo, against the running minimum of ‖G‖² before step k; the
path's largest secant; the bias's empirical Lipschitz constant and Theorem 8's transfer condition
``L̃(θ0) − L̃(θ_K) > L_B ‖θ_K − θ0‖``; and the one-line diagnosis of where the path ended.
"""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.theory import diagnosis, gradient_mapping_bound, path_diagnostics

LOSS = np.array([10.0, 6.0, 5.0, 4.5])
GM = np.array([2.0, 1.0, 3.0, 0.1])


def test_the_bound_of_theorem_5_for_each_step_rule():
    bound, min_gm_sq = gradient_mapping_bound(LOSS, GM, 0.5, "lipschitz")
    np.testing.assert_allclose(bound[1:], [22.0, 11.0, 22.0 / 3.0], rtol=1e-12)  # 2 (10 − 4.5) / (0.5 k)
    np.testing.assert_array_equal(min_gm_sq[1:], [4.0, 1.0, 1.0])  # min over j < k of ‖G_j‖²
    assert np.isnan(bound[0]) and np.isnan(min_gm_sq[0])
    fixed, _ = gradient_mapping_bound(LOSS, GM, 0.5, "fixed")
    np.testing.assert_array_equal(fixed, bound)
    armijo, _ = gradient_mapping_bound(LOSS, GM, 0.25, "armijo", sigma=0.1)
    np.testing.assert_allclose(armijo[1:], [220.0, 110.0, 220.0 / 3.0], rtol=1e-12)  # 5.5 / (0.1 · 0.25 k)
    adam, _ = gradient_mapping_bound(LOSS, GM, 0.5, "adam")
    assert np.all(np.isnan(adam))
    # the best iterate, not the last, stands in for L̃*; a NaN loss row is skipped
    dipped, _ = gradient_mapping_bound(np.array([10.0, 2.0, np.nan, 4.5]), GM, 1.0)
    np.testing.assert_allclose(dipped[1:], [16.0, 8.0, 16.0 / 3.0], rtol=1e-12)


def trace(K=10, with_deployment=True):
    k = np.arange(K + 1, dtype=float)
    rows = {
        "loss": 10.0 - 0.5 * k,  # falls by 0.5 per step to the end
        "gradient_mapping_norm": 1.0 / (1.0 + k),
        "local_lipschitz": np.concatenate([[np.nan], 2.0 + np.sin(k[1:])]),
        "on_boundary_fraction": np.where(k == K, 0.25, 0.0),
        "displacement_box": 0.1 * k,
        "evaluations": 2.0 * k + 1.0,
    }
    if with_deployment:
        rows["deployment_cost"] = 8.0 - 0.1 * k
        rows["bias"] = rows["deployment_cost"] - rows["loss"]  # = −2 + 0.4 k
    thetas = np.array([1.0, -2.0]) + np.outer(k, [3.0, 4.0])  # ‖θ_k − θ_0‖ = 5 k
    return rows, thetas


def test_path_diagnostics_read_off_a_hand_made_path():
    rows, thetas = trace()
    d = path_diagnostics(rows, thetas, 0.5, 7.0, True, "lipschitz", stop_reason="iteration-limit")
    assert d["iterations"] == 10 and d["evaluations"] == 21.0 and d["displacement_box_final"] == pytest.approx(1.0)
    assert d["max_path_lipschitz"] == pytest.approx(2.0 + max(np.sin(np.arange(1, 11))), rel=1e-12)
    assert d["eta_times_path_lipschitz"] == pytest.approx(0.5 * d["max_path_lipschitz"], rel=1e-12)
    assert d["step_size"] == 0.5 and d["lipschitz_estimate"] == 7.0 and d["covered_by_theory"] is True
    assert (d["surrogate_initial"], d["surrogate_final"], d["surrogate_decrease"]) == (10.0, 5.0, 5.0)
    assert d["surrogate_still_falling"] is True and d["boundary_fraction_final"] == 0.25
    assert d["theta_displacement"] == pytest.approx(50.0, rel=1e-12)
    # Theorem 5 with η = 0.5: bound_k = 2·5/(0.5 k) = 20/k ≥ min ‖G‖² = 1/(1+j)² at j = 0 … k−1
    assert d["theorem1_bound_holds"] is True
    assert (d["deployment_cost_initial"], d["deployment_cost_final"]) == (8.0, pytest.approx(7.0))
    assert d["deployment_cost_fell"] is True
    assert (d["bias_initial"], d["bias_final"]) == (-2.0, pytest.approx(2.0))
    assert d["bias_lipschitz_empirical"] == pytest.approx(0.4 / 5.0, rel=1e-12)  # |ΔB| / ‖Δθ‖ = 0.4 k / 5 k
    assert d["transfer_condition_holds"] is True  # 5 > 0.08 · 50 = 4
    assert d["diagnosis"] == (
        "still falling at the iteration limit, at the box (25% of coordinates at a bound); ‖Δz‖∞ = 1 box half-widths"
    )


def test_a_violated_bound_and_a_failed_transfer_are_reported():
    rows, thetas = trace()
    d = path_diagnostics(rows, thetas, 50.0, np.nan, False, "fixed")  # η too large: bound 0.2/k < ‖G‖²
    assert d["theorem1_bound_holds"] is False and d["covered_by_theory"] is False
    rows["bias"] = rows["bias"] * 2.0  # L_B = 0.16: 5 > 0.16 · 50 = 8 fails
    assert path_diagnostics(rows, thetas, 0.5, 7.0, True)["transfer_condition_holds"] is False
    rows["deployment_cost"] = rows["deployment_cost"][::-1].copy()  # V rose
    assert path_diagnostics(rows, thetas, 0.5, 7.0, True)["deployment_cost_fell"] is False


def test_the_transfer_condition_of_a_path_with_v_traced_every_kth_row_reads_those_rows():
    rows, thetas = trace()
    off = np.setdiff1d(np.arange(11), [0, 3, 6, 9, 10])  # V traced every 3rd row and at the last
    rows["deployment_cost"][off] = rows["bias"][off] = np.nan
    d = path_diagnostics(rows, thetas, 0.5, 7.0, True, "lipschitz")
    assert (d["deployment_cost_initial"], d["deployment_cost_final"]) == (8.0, pytest.approx(7.0))
    assert d["bias_lipschitz_empirical"] == pytest.approx(0.4 / 5.0, rel=1e-12)  # the traced rows only
    assert d["transfer_condition_holds"] is True
    rows["deployment_cost"][10] = np.nan  # the last row untraced: no transfer condition, not a wrong one
    assert "transfer_condition_holds" not in path_diagnostics(rows, thetas, 0.5, 7.0, True, "lipschitz")


def test_armijo_adam_flat_and_empty_paths():
    rows, thetas = trace(with_deployment=False)
    armijo = path_diagnostics(rows, thetas, 0.25, np.nan, True, "armijo", sigma=0.1, stop_reason="converged")
    assert np.isnan(armijo["eta_times_path_lipschitz"]) and armijo["theorem1_bound_holds"] is True
    assert "deployment_cost_initial" not in armijo and "transfer_condition_holds" not in armijo
    assert path_diagnostics(rows, thetas, 0.01, np.nan, True, "adam")["theorem1_bound_holds"] is None
    flat = dict(rows, loss=np.full(11, 3.0))
    assert path_diagnostics(flat, thetas, 0.5, 1.0, True)["surrogate_still_falling"] is False
    # the tail is the last tenth of the path: a fall before it does not count as still falling
    early = dict(rows, loss=np.concatenate([[9.0, 5.0], np.full(9, 3.0)]))
    assert path_diagnostics(early, thetas, 0.5, 1.0, True)["surrogate_still_falling"] is False
    late = dict(rows, loss=np.concatenate([np.full(10, 3.0), [2.0]]))
    assert path_diagnostics(late, thetas, 0.5, 1.0, True)["surrogate_still_falling"] is True
    single, one = trace(K=0)
    d = path_diagnostics(single, one, 0.5, 1.0, True)
    assert d["theorem1_bound_holds"] is True and np.isnan(d["max_path_lipschitz"]) and d["iterations"] == 0
    assert d["surrogate_still_falling"] is False and d["bias_lipschitz_empirical"] == 0.0


@pytest.mark.parametrize(
    ("stop", "falling", "at_bound", "text"),
    [
        ("converged", False, 0.0, "converged (projected gradient at its tolerance) inside Θ"),
        ("stationary", False, 0.0, "stationary (no further decrease, projected gradient fallen) inside Θ"),
        ("unbounded", False, 0.0, "unbounded below (no minimum in Θ) inside Θ"),
        ("evaluation-limit", False, 0.0, "stopped at its evaluation limit, inside Θ"),
        (
            "stalled",
            True,
            0.5,
            "stalled (no relative decrease over the window, projected gradient not fallen) at the box (50% of "
            "coordinates at a bound)",
        ),
        ("no-decrease", False, 0.0, "no trial step decreased the objective, projected gradient not fallen, inside Θ"),
        (
            "refit failed; least squares: rank 3 of 15",
            False,
            0.0,
            "ended early (least squares: rank 3 of 15), inside Θ",
        ),
        ("rounds: 4 (KKT)", False, 0.0, "rounds: 4 (KKT), inside Θ"),
        ("iteration-limit", True, 0.0, "still falling at the iteration limit, inside Θ"),
        ("iteration-limit", False, 0.0, "flat at the iteration limit, inside Θ"),
    ],
)
def test_the_diagnosis_names_where_the_path_ended(stop, falling, at_bound, text):
    assert diagnosis(stop, falling, at_bound, 0.12345) == f"{text}; ‖Δz‖∞ = 0.123 box half-widths"


def test_the_bound_check_at_its_edges():
    """min ‖G‖² exactly at the bound holds at any magnitude (the check's tolerance is relative 1e-9 plus
    1e-12); 1.5 times the bound does not; one step is enough to check; Armijo's bound uses the given σ."""
    for magnitude in (2.0**19, 2.0**-21):  # exact in binary: bound_1 = 2 · magnitude / 1 = gm_0²
        rows, thetas = trace(K=2, with_deployment=False)
        rows["loss"] = np.array([magnitude, 0.0, 0.0])
        rows["gradient_mapping_norm"] = np.array([np.sqrt(2 * magnitude), 0.0, 0.0])
        assert path_diagnostics(rows, thetas, 1.0, 1.0, True, "fixed")["theorem1_bound_holds"] is True
        rows["gradient_mapping_norm"] = np.array([np.sqrt(3 * magnitude), 0.0, 0.0])  # 1.5 × the bound
        assert path_diagnostics(rows, thetas, 1.0, 1.0, True, "fixed")["theorem1_bound_holds"] is False
    one, thetas = trace(K=1, with_deployment=False)
    one["gradient_mapping_norm"] = np.array([10.0, 0.0])  # 100 > 2 · 0.5 / 0.5 = 2
    d = path_diagnostics(one, thetas, 0.5, 1.0, True, "fixed")
    assert d["theorem1_bound_holds"] is False and d["surrogate_still_falling"] is True
    assert d["max_path_lipschitz"] == pytest.approx(2.0 + np.sin(1.0), rel=1e-12)
    rows, thetas = trace(with_deployment=False)  # Armijo: bound (10 − 5)/(σ α k); with σ = 0.1, α = 0.25: 200/k
    rows["gradient_mapping_norm"] = np.full(11, 15.0)  # 225 > 200
    assert path_diagnostics(rows, thetas, 0.25, np.nan, True, "armijo", sigma=0.1)["theorem1_bound_holds"] is False
    # ‖G_j‖² = 150/(j+1) is within Armijo's 200/k but not within the constant-step form 2·5/(0.25 k) = 40/k
    rows["gradient_mapping_norm"] = np.sqrt(150.0 / np.arange(1, 12))
    assert path_diagnostics(rows, thetas, 0.25, np.nan, True, "armijo", sigma=0.1)["theorem1_bound_holds"] is True
    assert path_diagnostics(rows, thetas, 0.25, np.nan, True, "fixed")["theorem1_bound_holds"] is False


def test_still_falling_reads_the_last_tenth_relative_to_the_first_loss():
    rows, thetas = trace(with_deployment=False)
    # K = 10: the tail is one step; a fall two steps before the end is not in it
    rows["loss"] = np.concatenate([np.full(9, 3.0), [2.0, 2.0]])
    assert path_diagnostics(rows, thetas, 0.5, 1.0, True)["surrogate_still_falling"] is False
    long, long_thetas = trace(K=20, with_deployment=False)
    long["loss"] = np.concatenate([np.full(19, 3.0), [2.0, 2.0]])  # K = 20: the tail is two steps
    assert path_diagnostics(long, long_thetas, 0.5, 1.0, True)["surrogate_still_falling"] is True
    # relative to |L̃(θ0)|: 1e-8 is a fall of 1e-5 of a loss of 1e-3, and of 5e-7 of a loss of 10 (not falling)
    rows["loss"] = np.concatenate([np.full(10, 1e-3), [1e-3 - 1e-8]])
    assert path_diagnostics(rows, thetas, 0.5, 1.0, True)["surrogate_still_falling"] is True
    rows["loss"] = np.concatenate([np.full(10, 10.0), [10.0 - 5e-6]])
    assert path_diagnostics(rows, thetas, 0.5, 1.0, True)["surrogate_still_falling"] is False


def test_v_that_did_not_move_did_not_fall_and_the_transfer_condition_is_strict():
    rows, thetas = trace()
    rows["deployment_cost"] = np.full(11, 8.0)
    rows["bias"] = rows["deployment_cost"] - rows["loss"]
    assert path_diagnostics(rows, thetas, 0.5, 7.0, True)["deployment_cost_fell"] is False
    # exact in binary: the loss falls by 0.625 k, the bias rises by 0.625 k over 5 k: L_B = 0.125, and at K = 10
    # L̃(θ0) − L̃(θ_K) = 6.25 = L_B ‖θ_K − θ0‖ — equality, which Theorem 8's strict inequality does not accept
    k = np.arange(11, dtype=float)
    rows["loss"] = 10.0 - 0.625 * k
    rows["bias"] = 0.625 * k
    d = path_diagnostics(rows, thetas, 0.5, 7.0, True)
    assert d["bias_lipschitz_empirical"] == 0.125 and d["transfer_condition_holds"] is False


def test_a_trace_without_the_optional_columns_reports_them_as_missing():
    rows, thetas = trace(with_deployment=False)
    del rows["evaluations"], rows["displacement_box"]
    d = path_diagnostics(rows, thetas, 0.5, 1.0, True)
    assert np.isnan(d["evaluations"]) and np.isnan(d["displacement_box_final"])
    assert d["diagnosis"].endswith("‖Δz‖∞ = nan box half-widths")


def test_an_early_end_without_a_detail_is_named_as_it_is():
    assert (
        diagnosis("refit failed", False, 0.0, 0.5)
        == "ended early (refit failed), inside Θ; ‖Δz‖∞ = 0.5 box half-widths"
    )
    text = diagnosis("batch 2 failed; least squares: rank 3; add excitation", False, 0.0, 0.5)
    assert text.startswith("ended early (least squares: rank 3; add excitation), inside Θ")


# ---- Theorem 5's bound for Adam: one NaN per trace row.


def test_adams_bound_is_nan_on_every_row():
    bound, min_gm_sq = gradient_mapping_bound(np.array([3.0, 2.0, 1.0]), np.array([1.0, 0.5, 0.2]), 0.1, "adam")
    assert bound.shape == min_gm_sq.shape == (3,) and np.all(np.isnan(bound))


def test_path_diagnostics_check_the_bound_they_are_given_and_compute_the_same_one_otherwise():
    rows, thetas = trace()
    bound = gradient_mapping_bound(rows["loss"], rows["gradient_mapping_norm"], 0.5, "lipschitz")
    given = path_diagnostics(rows, thetas, 0.5, 7.0, True, "lipschitz", bound=bound)
    assert given == path_diagnostics(rows, thetas, 0.5, 7.0, True, "lipschitz")
    assert given["theorem1_bound_holds"] is True
    too_small = (bound[0] * 0.0, bound[1])  # a bound of zero no nonzero gradient mapping meets
    assert path_diagnostics(rows, thetas, 0.5, 7.0, True, "lipschitz", bound=too_small)["theorem1_bound_holds"] is False
