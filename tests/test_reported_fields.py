"""What a computation hands on besides its main number: SPC's cost under θ_emp (the trace's emp_cost), the
linear benchmark's DiffCtrl windows per treatment, and which point of the Lipschitz estimate failed."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import NumericalError
from spc_cli.optim import Box, estimate_gradient_lipschitz
from spc_cli.surrogates import SurrogateEvaluation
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


def test_a_non_finite_gradient_at_the_second_point_of_a_pair_is_named_too():
    calls = [0]

    def second_point_broken(theta, _emp):
        calls[0] += 1
        gradient = np.full(2, np.nan) if calls[0] % 2 == 0 else theta.copy()
        return SurrogateEvaluation(value=0.0, gradient=gradient, self_cost=0.0)

    box = Box(np.zeros(2), np.ones(2))
    with pytest.raises(NumericalError, match="non-finite loss or gradient while estimating the gradient Lipschitz"):
        estimate_gradient_lipschitz(second_point_broken, None, box, np.random.default_rng(0), 4, 0.1)
    assert calls[0] == 2
