"""Shared fixtures: small random LQ problems and the smoke config."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spc_cli.lq import QuadraticCost
from spc_cli.surrogates import ScenarioSet

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.yaml"


@pytest.fixture
def small_problem():
    """A random 3-state, 2-input system (one unstable mode), weights and scenarios with a bias."""
    rng = np.random.default_rng(7)
    n, m, T, N = 3, 2, 10, 5
    A = np.array([[1.05, 0.2, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.8]])
    B = rng.normal(size=(n, m))
    Q = np.diag([1.0, 0.5, 2.0])
    cost = QuadraticCost(Q=Q, R=np.array([[0.3, 0.05], [0.05, 0.2]]), P=3.0 * np.eye(n))
    scenarios = ScenarioSet(x0=rng.normal(size=(N, n)), W=0.2 * rng.normal(size=(N, T, n)) + 0.05)
    return A, B, cost, scenarios


def central_difference(f, theta: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite-difference gradient of a scalar function of θ (relative step)."""
    grad = np.zeros_like(theta)
    for k in range(theta.size):
        e = np.zeros_like(theta)
        e[k] = h * max(1.0, abs(theta[k]))
        grad[k] = (f(theta + e) - f(theta - e)) / (2 * e[k])
    return grad
