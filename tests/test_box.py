"""Θ's box: a coordinate is at a bound within 1e-9 of its width (of 1 for narrower boxes), and bounds of
different shapes are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.errors import ShapeError
from spc_cli.optim import Box


def test_at_a_bound_means_within_1e_9_of_the_width():
    box = Box(np.array([-3.0, 0.2]), np.array([-1.0, 0.3]))  # widths 2 (tolerance 2e-9) and 0.1 (1e-9)
    np.testing.assert_array_equal(box.at_bound(np.array([-3.0 + 1.5e-9, 0.3 - 0.8e-9])), [True, True])
    np.testing.assert_array_equal(box.at_bound(np.array([-1.0 - 2.5e-9, 0.2 + 1.5e-9])), [False, False])


def test_bounds_of_different_shapes_are_refused():
    with pytest.raises(ShapeError, match=r"^box bounds differ in shape: \(2,\) vs \(3,\)$"):
        Box(np.zeros(2), np.ones(3))
