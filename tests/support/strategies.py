"""Random problems for the property-based tests (hypothesis), shared by tests/core/test_lq.py, test_surrogates.py
and test_sysid.py."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from spc_cli.lq import QuadraticCost
from spc_cli.surrogates import ScenarioSet

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def lq_problems(draw):
    """Random (A, B) with spectral radius in [0.3, 1.3] (stable and unstable), Q ⪰ 0, R ≻ 0, P ⪰ 0."""
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 3))
    T = draw(st.integers(1, 12))
    radius = draw(st.floats(0.3, 1.3))
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= radius / max(np.abs(np.linalg.eigvals(A)).max(), 1e-9)
    B = rng.normal(size=(n, m))
    L = rng.normal(size=(n, n)) * (rng.random((n, n)) < 0.7)
    Q = L @ L.T  # positive semidefinite, possibly singular
    M = rng.normal(size=(m, m))
    R = M @ M.T + 0.1 * np.eye(m)
    P = np.diag(rng.random(n))
    scenarios = ScenarioSet(x0=rng.normal(size=(3, n)), W=0.3 * rng.normal(size=(3, T, n)))
    return A, B, QuadraticCost(Q, R, P), scenarios, rng
