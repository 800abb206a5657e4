"""What a computation hands on besides its main number: SPC's cost under θ_emp (the trace's emp_cost), the
linear benchmark's DiffCtrl windows per treatment, and which point of the Lipschitz estimate failed."""

from __future__ import annotations

import numpy as np

from tests.test_linear_closed_loop import benchmark


def test_the_linear_diffctrl_windows_carry_w_bar_exactly_when_the_treatment_previews():
    task = benchmark()
    rng = np.random.default_rng(7)
    E, W = rng.normal(size=(4, 13, 3)), rng.normal(size=(4, 12, 3))
    w_bar = W.mean(axis=0)
    for treatment in ("preview", "preview-full"):
        windows = task.diffctrl_windows(E, W, w_bar, 5, treatment)
        np.testing.assert_array_equal(windows.preview, np.broadcast_to(w_bar, W.shape))
        np.testing.assert_array_equal(windows.x0, E[:, 0])
        np.testing.assert_array_equal(windows.W, W)
    assert task.diffctrl_windows(E, W, w_bar, 5, "none").preview is None
