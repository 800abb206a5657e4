"""Projected gradient, the box, L̂_∇ and Theorem 1's bound on problems with known answers."""

import numpy as np

from spc_cli.refine import Box, RefineSettings, estimate_gradient_lipschitz, projected_gradient
from spc_cli.surrogates import SurrogateEvaluation
from spc_cli.theory import gradient_mapping_bound, path_diagnostics


def quadratic(H, c):
    def objective(theta, _emp):
        d = theta - c
        return SurrogateEvaluation(value=0.5 * d @ H @ d, gradient=H @ d, self_cost=0.5 * d @ H @ d)

    return objective


def test_projection_keeps_theta_in_box():
    box = Box(np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0]))
    rng = np.random.default_rng(0)
    for _ in range(100):
        p = box.project(rng.normal(scale=5, size=3))
        assert np.all(p >= box.lower) and np.all(p <= box.upper)
    inside = np.array([0.2, 0.1, 2.5])
    np.testing.assert_array_equal(box.project(inside), inside)


def test_projected_gradient_finds_box_constrained_minimum():
    H = np.diag([2.0, 1.0])
    c = np.array([3.0, -0.5])  # unconstrained minimum outside the box in coordinate 0
    box = Box(np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    res = projected_gradient(
        quadratic(H, c),
        np.zeros(2),
        np.zeros(2),
        box,
        RefineSettings(iterations=200, step_size=0.4),
        np.random.default_rng(0),
    )
    np.testing.assert_allclose(res.theta, [1.0, -0.5], atol=1e-8)
    assert res.trace["on_boundary_fraction"][-1] == 0.5
    bound, min_gm_sq = gradient_mapping_bound(res.trace["loss"], res.trace["gradient_mapping_norm"], 0.4)
    assert np.all(min_gm_sq[1:] <= bound[1:] + 1e-12)


def test_lipschitz_estimate_of_quadratic_is_at_most_largest_eigenvalue():
    H = np.diag([5.0, 1.0, 0.1])
    box = Box.around(np.zeros(3), 1.0)
    L = estimate_gradient_lipschitz(quadratic(H, np.ones(3)), np.zeros(3), box, np.random.default_rng(1), 50, 1e-2)
    assert 0.1 <= L <= 5.0 + 1e-9
    assert L > 2.0  # 50 random directions find most of the top eigenvalue


def test_default_step_size_is_inverse_lipschitz_and_bound_holds():
    H = np.diag([4.0, 1.0])
    box = Box.around(np.zeros(2), 10.0)
    res = projected_gradient(
        quadratic(H, np.array([1.0, 2.0])),
        np.zeros(2),
        np.zeros(2),
        box,
        RefineSettings(iterations=30),
        np.random.default_rng(2),
    )
    np.testing.assert_allclose(res.step_size, 1.0 / res.lipschitz_estimate)
    diag = path_diagnostics(res.trace, res.thetas, res.step_size, res.lipschitz_estimate, True)
    assert diag["theorem1_bound_holds"]
    assert diag["surrogate_decrease"] > 0


def test_theta_emp_update_schedule():
    calls = []

    def update(theta):
        calls.append(theta.copy())
        return theta.copy(), 0.0

    box = Box.around(np.zeros(2), 1.0)
    res = projected_gradient(
        quadratic(np.eye(2), np.ones(2)),
        np.zeros(2),
        np.zeros(2),
        box,
        RefineSettings(iterations=25, step_size=0.1, tau=10),
        np.random.default_rng(0),
        update_theta_emp=update,
    )
    assert list(np.flatnonzero(res.trace["theta_emp_updated"])) == [10, 20]
    assert len(calls) == 2


class ProbeContext:
    """The two things the rounding probe needs from a RunContext: named random streams and a log."""

    def __init__(self):
        self.messages = []

    def rng(self, stream):
        from spc_cli.stages.common import rng_stream

        return rng_stream(0, stream)

    def log(self, message):
        self.messages.append(message)


def probe(objective, start, box, settings, ratio):
    from spc_cli.stages.refine import MethodSetup, _rounding_probe

    def setup_again():
        return MethodSetup(objective, start, box, lambda p: (p, None))

    res = projected_gradient(objective, start, start, box, settings, np.random.default_rng(0))
    ctx = ProbeContext()
    diag = {"eta_times_path_lipschitz": ratio}
    return _rounding_probe(ctx, "m", diag, res, settings, start, lambda th: float(1 + th @ th), setup_again), ctx


def test_rounding_probe_runs_only_beyond_the_stability_limit():
    out, ctx = probe(
        quadratic(np.eye(2), np.ones(2)),
        np.zeros(2),
        Box(-np.ones(2) * 5, np.ones(2) * 5),
        RefineSettings(iterations=20, step_size=0.5),
        ratio=0.5,
    )
    assert np.isnan(out["rounding_probe_parameter_change"]) and not ctx.messages


def test_rounding_probe_separates_a_contraction_from_a_chaotic_iteration():
    settings = RefineSettings(iterations=100, step_size=1.0)
    # a contraction: the perturbation dies out
    out, _ = probe(
        quadratic(np.diag([1.5, 0.5]), np.ones(2)),
        np.zeros(2),
        Box(-np.ones(2) * 5, np.ones(2) * 5),
        settings,
        ratio=3.0,
    )
    assert out["rounding_probe_parameter_change"] < 1e-11
    assert out["rounding_probe_deployment_change"] < 1e-11

    # gradient steps that are the logistic map θ ← 3.9 θ (1 − θ): chaotic, so 1e-12 grows to O(1)
    def logistic(theta, _emp):
        g = theta - 3.9 * theta * (1 - theta)
        return SurrogateEvaluation(value=0.0, gradient=g, self_cost=0.0)

    out, ctx = probe(logistic, np.array([0.3]), Box(np.zeros(1), np.ones(1)), settings, ratio=3.0)
    assert out["rounding_probe_parameter_change"] > 1e-3
    assert "rounding probe" in ctx.messages[0]


def test_report_states_whether_a_probed_method_is_reproducible():
    import pandas as pd

    from spc_cli.stages.report import _rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [4, 5, 4],
            "method": ["r-spc", "r-spc", "f-spc"],
            "eta_times_path_lipschitz": [1e9, 50.0, 0.1],
            "rounding_probe_parameter_change": [2e-2, 1e-11, np.nan],
            "rounding_probe_deployment_change": [5e-2, 1e-10, np.nan],
        }
    )
    (line,) = _rounding_probe_lines(diag)  # f-spc stayed below the limit: no probe, no line
    assert "on 2/2 seeds" in line and "On 1 of them (seed 4) a result moved by more than 0.1%" in line
    diag.loc[0, ["rounding_probe_parameter_change", "rounding_probe_deployment_change"]] = [1e-8, 1e-8]
    (line,) = _rounding_probe_lines(diag)
    assert "No result moved by more than 0.1%" in line
