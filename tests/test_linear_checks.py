"""The linear kind's checks that need the system: the DARE of (A, B) only when P is 'dare', and the
closed loop's per-input bounds; each refusal names the file, the field, the value and the fix."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from spc_cli.config import parse_config
from spc_cli.errors import ConfigError
from spc_cli.systems import build_task
from tests.support.common import SMOKE


@pytest.fixture
def raw():
    return yaml.safe_load(SMOKE.read_text())


def test_an_unstabilizable_system_is_refused_only_when_p_is_the_dare(raw):
    raw["system"]["A"] = [[1.2, 0.0], [0.0, 0.9]]
    raw["system"]["B"] = [[0.0], [0.1]]  # the unstable first state has no input
    with pytest.raises(ConfigError) as error:
        parse_config(raw, "s.yaml")
    assert str(error.value).startswith(
        's.yaml: cost.P: got "dare"; expected a stabilizable (system.A, system.B) for the DARE ('
    )
    raw["cost"]["P"] = [[1.0, 0.0], [0.0, 1.0]]  # a given terminal weight: no DARE to solve
    parse_config(raw, "s.yaml")


@pytest.mark.parametrize(
    ("u_max", "accepted"),
    [([0.5], True), ([2.0, 1.0], False), ([0.0], False), ([-1.0], False)],
    ids=["one-positive", "too-many", "zero", "negative"],
)
def test_a_list_of_input_bounds_is_one_positive_number_per_input(raw, u_max, accepted):
    raw["evaluate"]["closed_loop"]["u_max"] = u_max
    if accepted:
        task = build_task(parse_config(raw, "s.yaml"))
        np.testing.assert_array_equal(task.u_bounds[1], [0.5])
        return
    with pytest.raises(ConfigError) as error:
        parse_config(raw, "s.yaml")
    assert str(error.value) == (
        f"s.yaml: evaluate.closed_loop.u_max: got {u_max}; expected a positive number or a list of 1 positive numbers"
    )
