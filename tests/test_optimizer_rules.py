"""The optimizer's stopping rule for a stalled objective, θ_emp without updates (τ = 0), and the trace
columns read off each iterate (box displacement, share of coordinates at a bound, the evaluation's costs)."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.optim import Box, OptimizerSettings, optimize
from spc_cli.surrogates import SurrogateEvaluation

BOX = Box(np.array([-1.0, -1.0, -0.5]), np.array([1.0, 1.0, 0.5]))
TARGET = np.array([0.3, -0.2, 0.1])


def offset_quadratic(scale, offset):
    def objective(theta, _emp):
        d = theta - TARGET
        value = offset + scale * float(d @ d)
        return SurrogateEvaluation(value=value, gradient=2 * scale * d, self_cost=value / 2, emp_cost=value / 3)

    return objective


@pytest.mark.parametrize(
    ("scale", "offset", "window", "share"),
    [(1.0, 1e3, 3, 1e-6), (1e-2, 1e-3, 1, 0.1), (1e-2, 1e-3, 4, 0.05)],
    ids=["large-loss", "small-loss-window-1", "small-loss-window-4"],
)
def test_it_stalls_at_the_first_window_that_falls_by_at_most_its_share(scale, offset, window, share):
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=400, tol=0.0, window=window,
                                 min_relative_decrease=share)  # fmt: skip
    res = optimize(offset_quadratic(scale, offset), np.array([0.9, 0.9, -0.4]), None, BOX, settings,
                   np.random.default_rng(0))  # fmt: skip
    loss = res.trace["loss"]
    # the window fired: stationary when the projected gradient has also fallen by stationary_factor, else stalled
    gm = res.trace["gradient_mapping_z"]
    assert res.stop_reason == ("stationary" if gm[-1] <= settings.stationary_factor * gm[0] else "stalled")
    fell = [(loss[k - window] - loss[k]) <= share * abs(loss[k - window]) for k in range(window, loss.size)]
    assert fell[-1] and not any(fell[:-1])  # the first window that qualifies, and only there


def test_without_an_update_period_theta_emp_never_moves():
    calls = []
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=5, tol=0.0, window=0, tau=0)
    res = optimize(offset_quadratic(1.0, 0.0), np.zeros(3), np.zeros(3), BOX, settings, np.random.default_rng(0),
                   update_theta_emp=lambda th: calls.append(th) or (th, 0.0))  # fmt: skip
    assert calls == [] and not res.trace["theta_emp_updated"].any()


def test_the_trace_columns_are_read_off_each_iterate():
    settings = OptimizerSettings(rule="armijo", scaling="box", max_iterations=6, tol=0.0, window=0)
    start = np.array([0.9, 0.9, -0.5])  # on the lower bound of the third coordinate
    res = optimize(offset_quadratic(1.0, 2.0), start, None, BOX, settings, np.random.default_rng(0))
    for k, theta in enumerate(res.thetas):
        assert res.trace["displacement_box"][k] == pytest.approx(np.max(np.abs((theta - start) / BOX.half_widths)))
        assert res.trace["on_boundary_fraction"][k] == BOX.on_boundary_fraction(theta)
        value = res.trace["loss"][k]
        assert res.trace["self_cost"][k] == value / 2 and res.trace["emp_cost"][k] == value / 3
    assert res.trace["on_boundary_fraction"][0] == pytest.approx(1 / 3) and res.trace["displacement_box"][0] == 0.0
    assert res.trace["displacement_box"][-1] > 0.1
