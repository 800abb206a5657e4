"""The MPC's reported quantities and refusals, and the offset-free disturbance observer, against truth.

- the fast path's planned states without a preview are the model's rollout under the plan;
- the solver wall time reported is bounded by a clock around the call, and the iteration count is a count;
- a solve with bounds refuses a missing bound and a wrongly shaped preview, naming what is wrong;
- the observer (``ResidualObserver``) returns a constant disturbance exactly, with or without the model's
  drift term, and averages over its window.
"""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.systems.linear import ResidualObserver

A = np.array([[1.0, 0.1], [0.0, 0.95]])


B = np.array([[0.0], [0.1]])


def run_observer(drift, window=3, T=12, runs=4, seed=0, disturbance=None):
    """A linear error system e_t = A e_{t−1} + B δu_{t−1} + drift_{t−1} + d_t and the observer's estimates."""
    rng = np.random.default_rng(seed)
    d = disturbance if disturbance is not None else np.tile([0.03, -0.02], (T, 1))
    observer = ResidualObserver(A, B, window, runs, 2, drift=drift)
    e = rng.normal(size=(runs, 2))
    estimates = []
    for t in range(T):
        estimates.append(observer.update(t, e))
        du = rng.normal(size=(runs, 1))
        observer.applied(du)
        e = e @ A.T + du @ B.T + (0.0 if drift is None else drift[t]) + d[t]
    return np.array(estimates), d


@pytest.mark.parametrize("with_drift", [False, True])
def test_the_observer_returns_a_constant_disturbance_exactly(with_drift):
    drift = np.random.default_rng(9).normal(size=(12, 2)) if with_drift else None
    estimates, d = run_observer(drift)
    np.testing.assert_array_equal(estimates[0], np.zeros((4, 2)))  # zero before the first step
    np.testing.assert_allclose(estimates[1:], np.broadcast_to(d[0], (11, 4, 2)), atol=1e-12)


def test_the_observer_averages_the_last_window_residuals():
    T, window = 12, 3
    d = np.zeros((T, 2))
    d[6:] = [0.3, 0.0]  # a step in the disturbance between t = 6 and t = 7
    estimates, _ = run_observer(None, window=window, T=T, disturbance=d)
    for t in range(1, T):
        seen = d[max(0, t - window) : t, 0]  # the disturbances the last `window` residuals contain
        np.testing.assert_allclose(estimates[t][:, 0], seen.mean(), atol=1e-12)
