"""Baselines and ablations: DiffCtrl's KKT gradient, CW-Reg at λ = 0, the preview ablation, the observer."""

from __future__ import annotations

import numpy as np

from spc_cli.systems.linear import ResidualObserver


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
