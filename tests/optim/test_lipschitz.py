"""The lipschitz step rule (spc_cli/optim/rules.py): the estimate L̂_∇ (``estimate_gradient_lipschitz``) on
quadratics with a known constant, the points it samples and its refusals, and the step η = 1/L̂ it takes."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import NumericalError
from spc_cli.optim import Box, estimate_gradient_lipschitz
from spc_cli.surrogates import SurrogateEvaluation
from spc_cli.theory import path_diagnostics
from tests.support.quadratics import quadratic, run

CURVATURE = np.array([1.0, 100.0, 4.0])
ESTIMATE_BOX = Box(np.array([-1.0, 0.5, -0.02]), np.array([1.0, 0.7, 0.02]))  # widths 2, 0.2, 0.04


def known_curvature(points=None):
    def objective(theta, _emp):
        if points is not None:
            points.append(theta.copy())
        return SurrogateEvaluation(value=0.5 * float(CURVATURE @ theta**2), gradient=CURVATURE * theta, self_cost=0.0)

    return objective


def estimate(objective, mode="per-coordinate", scale=None, samples=40, probe=0.1):
    return estimate_gradient_lipschitz(
        objective, None, ESTIMATE_BOX, np.random.default_rng(0), samples, probe, mode, scale
    )


def test_the_estimate_is_a_secant_of_the_quadratic():
    value = estimate(known_curvature())
    assert CURVATURE.min() <= value <= CURVATURE.max() * (1 + 1e-12)
    assert value > 10.0  # random directions meet the stiff coordinate
    # in the coordinates that make the quadratic round the constant is 1 exactly
    assert estimate(known_curvature(), scale=CURVATURE**-0.5) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("mode", ["per-coordinate", "isotropic"])
def test_the_estimate_samples_pairs_in_the_box_at_the_probe_distance(mode):
    points = []
    estimate(known_curvature(points), mode=mode, samples=30, probe=0.1)
    a, b = np.array(points[0::2]), np.array(points[1::2])
    assert (
        np.all(a >= ESTIMATE_BOX.lower)
        and np.all(a <= ESTIMATE_BOX.upper)
        and np.all(b >= ESTIMATE_BOX.lower)
        and np.all(b <= ESTIMATE_BOX.upper)
    )
    relative = (a - ESTIMATE_BOX.lower) / ESTIMATE_BOX.width
    assert np.ptp(relative, axis=1).min() > 0.0  # each coordinate drawn on its own, not one draw for all
    h = 0.1 * (ESTIMATE_BOX.width if mode == "per-coordinate" else np.full(3, ESTIMATE_BOX.width.mean()))
    step = b - a
    assert np.all(np.abs(step) <= h * (1 + 1e-12))  # at most h·|d_i|/‖d‖ ≤ h per coordinate
    inside = np.all((a + step > ESTIMATE_BOX.lower) & (a + step < ESTIMATE_BOX.upper), axis=1)
    # where the projection did not cut it, the step is h ⊙ a unit direction
    unprojected = inside & np.all(np.abs(step) < h, axis=1)
    assert unprojected.sum() >= 5
    np.testing.assert_allclose(np.linalg.norm(step[unprojected] / h, axis=1), 1.0, rtol=1e-12)


def test_a_flat_or_non_finite_objective_is_refused_naming_the_estimate():
    def flat(theta, _emp):
        return SurrogateEvaluation(value=1.0, gradient=np.zeros(3), self_cost=0.0)

    with pytest.raises(NumericalError, match=r"^refine: could not estimate the gradient Lipschitz constant"):
        estimate(flat)

    def broken(theta, _emp):
        return SurrogateEvaluation(value=1.0, gradient=np.full(3, np.nan), self_cost=0.0)

    with pytest.raises(NumericalError, match="non-finite loss or gradient while estimating the gradient Lipschitz"):
        estimate(broken)


# ---- Which point of the estimate failed.


def test_a_non_finite_gradient_at_the_second_point_of_a_pair_is_named_too():
    calls = [0]

    def second_point_broken(theta, _emp):
        calls[0] += 1
        gradient = np.full(2, np.nan) if calls[0] % 2 == 0 else theta.copy()
        return SurrogateEvaluation(value=0.0, gradient=gradient, self_cost=0.0)

    box = Box(np.zeros(2), np.ones(2))
    with pytest.raises(NumericalError, match="non-finite loss or gradient while estimating the gradient Lipschitz"):
        estimate_gradient_lipschitz(second_point_broken, None, box, np.random.default_rng(0), 4, 0.1)
    assert calls[0] == 2


# ---- The estimate of a quadratic, and the rule's step in the coordinates it measured, with Theorem 1's bound.


def test_lipschitz_estimate_of_a_quadratic_approaches_its_largest_eigenvalue_from_below():
    # every gradient secant of ½θᵀHθ is ‖H d‖/‖d‖ ∈ [λ_min, λ_max]; 200 random directions in 3-D find most of λ_max
    H = np.diag([5.0, 1.0, 0.1])
    box = Box.around(np.zeros(3), 1.0)
    for mode in ("per-coordinate", "isotropic"):
        L = estimate_gradient_lipschitz(
            quadratic(H, np.ones(3)), np.zeros(3), box, np.random.default_rng(1), 200, 1e-2, mode
        )
        assert 4.5 <= L <= 5.0 * (1 + 1e-9), mode


def test_lipschitz_rule_takes_eta_one_over_the_estimate_and_theorem1_holds():
    H = np.diag([4.0, 1.0])
    box = Box.around(np.zeros(2), 10.0)
    res = run(
        quadratic(H, np.array([1.0, 2.0])),
        np.zeros(2),
        box,
        rng_seed=2,
        rule="lipschitz",
        scaling="none",
        max_iterations=30,
        window=0,
    )
    np.testing.assert_allclose(res.step_size, 1.0 / res.lipschitz_estimate)
    assert res.stop_reason == "iteration-limit" and len(res.trace["loss"]) == 31
    diag = path_diagnostics(res.trace, res.thetas, res.step_size, res.lipschitz_estimate, True, "lipschitz")
    assert diag["theorem1_bound_holds"]
    assert diag["surrogate_decrease"] > 0


@pytest.mark.parametrize("half_width", [10.0, 0.1])
def test_the_lipschitz_rule_steps_in_the_coordinates_it_measured(half_width):
    # f = ½ L ‖θ‖²: with box scaling L̂ is the z-gradient's constant (L·D²), so η = 1/L̂ is the exact step in z
    L = 2.0

    def bowl(theta, _emp):
        return SurrogateEvaluation(value=0.5 * L * theta @ theta, gradient=L * theta, self_cost=0.0)

    box = Box.around(np.zeros(3), half_width)
    for scaling in ("box", "none"):
        res = run(
            bowl,
            np.full(3, 0.5 * half_width),
            box,
            rule="lipschitz",
            scaling=scaling,
            max_iterations=5,
            window=0,
            lipschitz_samples=20,
        )
        assert res.trace["loss"][-1] < 1e-6 * res.trace["loss"][0], scaling
