"""DiffCtrl's exact gradient when some windows have a bound active and others none: the adjoint then comes
from the Riccati solve for the free windows and from the reduced KKT system for the others, in one batch."""

from __future__ import annotations

import numpy as np

from spc_cli.diffctrl import DiffCtrlWindows, box_qp_solution, controller_cost, diffctrl_loss
from tests.support.common import central_difference
from tests.test_baselines import diffctrl_problem, small_windows  # noqa: F401 (fixture)


def test_the_gradient_with_free_and_bounded_windows_in_one_batch(diffctrl_problem):  # noqa: F811
    model, params, theta_world, task_cost, _ = diffctrl_problem
    tight = small_windows(np.random.default_rng(11), S=3, bound=0.15)
    wide = small_windows(np.random.default_rng(12), S=3, bound=50.0)
    windows = DiffCtrlWindows(
        x0=np.concatenate([tight.x0, wide.x0]),
        W=np.concatenate([tight.W, wide.W]),
        preview=np.concatenate([tight.preview, wide.preview]),
        lower=np.concatenate([tight.lower, wide.lower]),
        upper=np.concatenate([tight.upper, wide.upper]),
    )
    A, B = model.matrices(params[: model.n_params])
    ctrl = controller_cost(params[15:18], params[18:], task_cost.P)
    active = [
        box_qp_solution(A, B, ctrl, windows.x0[s], windows.preview[s], windows.lower[s], windows.upper[s])[1].any()
        for s in range(6)
    ]
    assert any(active[:3]) and not any(active[3:])  # bounded windows and free ones
    ev = diffctrl_loss(model, params, theta_world, task_cost, windows)
    numeric = central_difference(lambda p: diffctrl_loss(model, p, theta_world, task_cost, windows).value, params)
    assert np.linalg.norm(ev.gradient - numeric) / np.linalg.norm(numeric) < 1e-6
