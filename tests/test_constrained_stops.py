"""The augmented-Lagrangian solve's outer stopping rule (``minimize_with_constraint``): it stops on the KKT
test only where complementary slackness holds (λ = 0 or g ≈ 0), even when a multiplier overshoots λ* and a
round ends strictly inside the constraint; and one round is a valid budget."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, minimize_with_constraint
from spc_cli.surrogates import SurrogateEvaluation

TARGET = np.array([2.4, -1.0])


def objective(theta):
    d = theta - TARGET
    return SurrogateEvaluation(value=float(d @ d), gradient=2 * d, self_cost=0.0)


def constraint(theta):
    return float(theta @ theta) - 1.0, 2 * theta


def solve(max_iterations, penalty, max_rounds=30):
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=max_iterations, tol=1e-10)
    # from far outside with short inner solves: the first multiplier estimate overshoots λ* = ‖a‖ − 1
    return minimize_with_constraint(objective, constraint, 3 * TARGET, Box.around(np.zeros(2), 10.0), settings,
                                    np.random.default_rng(0), penalty=penalty, max_rounds=max_rounds)  # fmt: skip


@pytest.mark.parametrize(("max_iterations", "penalty"), [(3, 10.0), (5, 10.0)])
def test_the_kkt_stop_needs_complementary_slackness(max_iterations, penalty):
    run = solve(max_iterations, penalty)
    inside_with_multiplier = [
        k for k, r in enumerate(run.rounds[:-1]) if constraint(r.theta)[0] < -1e-4
    ]  # rounds that ended strictly inside: the loop went on after them (their multiplier was still positive)
    assert inside_with_multiplier, "the problem must make a round end strictly inside"
    assert run.kkt and run.met
    assert run.multiplier == 0.0 or abs(run.constraint_value) <= 1e-4
    assert run.multiplier == pytest.approx(np.linalg.norm(TARGET) - 1.0, abs=1e-2)


def test_one_round_is_a_budget():
    run = solve(500, 10.0, max_rounds=1)
    assert len(run.rounds) == 1 and not run.kkt
