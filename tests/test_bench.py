"""The benchmark's references compute the same numbers as the fast paths (timings live in `make bench`)."""

import numpy as np

from spc_cli.surrogates import spc_surrogate

from .benchmarks import (
    _quadrotor_problem,
    bench_mpc_step,
    dense_reference_gradient,
    numpy_loop_gradient,
)
from .conftest import ROOT


def test_dense_reference_gradient_equals_the_adjoint_path():
    model, theta, theta_emp, sc, cost = _quadrotor_problem(30, 5)
    fast = spc_surrogate(model, theta, theta_emp, sc, cost).gradient
    dense = dense_reference_gradient(model, theta, theta_emp, sc, cost)
    np.testing.assert_allclose(dense, fast, rtol=1e-8, atol=1e-10 * np.abs(fast).max())


def test_mpc_step_variants_agree_at_solver_tolerance():
    rows = bench_mpc_step(ROOT / "configs" / "smoke-quadrotor.yaml", repeats=1)
    assert {r["variant"] for r in rows} == {"new solver per step", "clarabel update", "fast path"}
    for r in rows:
        assert r["max_du_vs_update"] < 1e-6


def test_numpy_loop_baseline_equals_the_compiled_kernels():
    model, theta, theta_emp, sc, cost = _quadrotor_problem(40, 6)
    compiled = spc_surrogate(model, theta, theta_emp, sc, cost)
    value, gradient = numpy_loop_gradient(model, theta, theta_emp, sc, cost)
    np.testing.assert_allclose(value, compiled.value, rtol=1e-12)
    np.testing.assert_allclose(gradient, compiled.gradient, rtol=1e-10, atol=1e-12 * np.abs(gradient).max())


def test_exact_active_set_never_costs_more_than_clarabel_on_binding_qps():
    from .benchmarks import bench_bounded_qp

    rows = bench_bounded_qp(ROOT / "configs" / "smoke-quadrotor.yaml", count=15, repeats=1)
    assert {r["variant"] for r in rows} == {"clarabel update", "exact active set"}
    assert rows[0]["size"] > 0  # some QPs had binding bounds
    assert all(r["exact_cost_not_higher_share"] == 1.0 for r in rows)
