"""The lipschitz step rule's estimate L̂_∇ (``estimate_gradient_lipschitz``) on quadratics with a known
constant, the points it samples, and its refusals; the pooled least squares' rank test.

For ``L(θ) = ½ Σ c_i θ_i²`` every gradient secant lies in [min c, max c]; in the coordinates z = D⁻¹θ with
D = c^(−1/2) it is exactly 1. The estimator samples a uniform in Θ and b = Π(a + h d/‖d‖) with
``h = probe × width`` per coordinate (or probe × the mean width, isotropic).
"""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import NumericalError
from spc_cli.optim import Box, estimate_gradient_lipschitz
from spc_cli.surrogates import SurrogateEvaluation

CURVATURE = np.array([1.0, 100.0, 4.0])


BOX = Box(np.array([-1.0, 0.5, -0.02]), np.array([1.0, 0.7, 0.02]))  # widths 2, 0.2, 0.04


def quadratic(points=None):
    def objective(theta, _emp):
        if points is not None:
            points.append(theta.copy())
        return SurrogateEvaluation(value=0.5 * float(CURVATURE @ theta**2), gradient=CURVATURE * theta, self_cost=0.0)

    return objective


def estimate(objective, mode="per-coordinate", scale=None, samples=40, probe=0.1):
    return estimate_gradient_lipschitz(objective, None, BOX, np.random.default_rng(0), samples, probe, mode, scale)


def test_the_estimate_is_a_secant_of_the_quadratic():
    value = estimate(quadratic())
    assert CURVATURE.min() <= value <= CURVATURE.max() * (1 + 1e-12)
    assert value > 10.0  # random directions meet the stiff coordinate
    # in the coordinates that make the quadratic round the constant is 1 exactly
    assert estimate(quadratic(), scale=CURVATURE**-0.5) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("mode", ["per-coordinate", "isotropic"])
def test_the_estimate_samples_pairs_in_the_box_at_the_probe_distance(mode):
    points = []
    estimate(quadratic(points), mode=mode, samples=30, probe=0.1)
    a, b = np.array(points[0::2]), np.array(points[1::2])
    assert np.all(a >= BOX.lower) and np.all(a <= BOX.upper) and np.all(b >= BOX.lower) and np.all(b <= BOX.upper)
    relative = (a - BOX.lower) / BOX.width
    assert np.ptp(relative, axis=1).min() > 0.0  # each coordinate drawn on its own, not one draw for all
    h = 0.1 * (BOX.width if mode == "per-coordinate" else np.full(3, BOX.width.mean()))
    step = b - a
    assert np.all(np.abs(step) <= h * (1 + 1e-12))  # at most h·|d_i|/‖d‖ ≤ h per coordinate
    inside = np.all((a + step > BOX.lower) & (a + step < BOX.upper), axis=1)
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
