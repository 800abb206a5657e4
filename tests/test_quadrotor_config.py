"""The quadrotor's config reaches its plant and task, and its checks say what is wrong and how to fix it.

Every physical constant and closed-loop setting is set to a value different from its default, so a
setting that is dropped on the way (and falls back to the default) shows. The flyability checks are
tested at their edge: a reference needing a tilt (or thrust) just inside the bound is accepted and
just outside is refused, with the bound computed from the reference's own feedforward.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from spc_cli.config import parse_config
from spc_cli.errors import ConfigError
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import nominal_theta, quadrotor_error_model
from spc_cli.systems.references import build_reference, tracking_feedforward
from tests.support.common import SMOKE_QUAD


@pytest.fixture
def raw():
    return yaml.safe_load(SMOKE_QUAD.read_text())


def test_every_setting_reaches_the_plant_and_the_task(raw):
    physics = dict(
        mass_kg=1.3,
        gravity_m_s2=9.7,
        drag_linear_n_s_m=0.17,
        drag_quadratic_n_s2_m2=0.041,
        attitude_lag_s=0.21,
        dt_s=0.025,
        rk4_substeps=3,
        measurement_noise_std=0.004,
    )
    raw["system"].update(physics)
    raw["system"]["wind"] = {"mean_n": [1, -2, 0], "amplitude_n": [0, 1, 0], "frequency_hz": [0, 1, 0],
                             "phase_rad": [0, 0, 0]}  # fmt: skip
    raw["data"]["horizon"] = 60
    raw["evaluate"]["closed_loop"].update(fast_path=True, exact_active_set=True, on_solver_failure="hold-last-input")
    raw["evaluate"]["dob_window"] = 7
    cfg = parse_config(raw, "q.yaml")
    task = build_task(cfg)
    p = task.plant.params
    got = dict(
        mass_kg=p.mass_kg,
        gravity_m_s2=p.gravity_m_s2,
        drag_linear_n_s_m=p.drag_linear_n_s_m,
        drag_quadratic_n_s2_m2=p.drag_quadratic_n_s2_m2,
        attitude_lag_s=p.attitude_lag_s,
        dt_s=p.dt_s,
        rk4_substeps=p.substeps,
        measurement_noise_std=task.plant.measurement_noise_std,
    )
    assert got == physics
    for field, value in zip(task.plant.wind.fields(), ([1, -2, 0], [0, 1, 0], [0, 1, 0], [0, 0, 0]), strict=True):
        assert field.dtype == np.float64  # integers in the YAML are forces in N, not integer arithmetic
        np.testing.assert_array_equal(field, value)
    assert (task.horizon, task.mpc_horizon, task.dob_window) == (60, 10, 7)
    # the physics prior of this plant (its gravity too), and the names the tables print
    np.testing.assert_array_equal(task.theta_nominal, nominal_theta(1.3, 0.21, 0.025, 9.7))
    assert task.input_names == ("roll_cmd", "pitch_cmd", "thrust") and len(task.state_names) == 8
    assert task.fast_path and task.exact_active_set and task.on_solver_failure == "hold-last-input"
    assert task.reference.position.shape[0] >= 60 + 10 + 1  # the flight plus the last plan's look-ahead
    # with no prior block the prior is the plant; the thrust bounds are multiples of its weight, the tilt ±tilt_max_rad
    weight = 1.3 * 9.7
    np.testing.assert_allclose(task.u_lower, [-0.5, -0.5, 0.3 * weight], rtol=1e-12)
    np.testing.assert_allclose(task.u_upper, [0.5, 0.5, 2.0 * weight], rtol=1e-12)


def test_fast_path_off_reaches_the_task(raw):
    raw["evaluate"]["closed_loop"].update(fast_path=False)
    assert not build_task(parse_config(raw, "q.yaml")).fast_path


def reference_feedforward(raw):
    """The smoke reference's feedforward over the flight, by the prior's (here: the plant's) mass and lag."""
    cfg = parse_config(raw, "q.yaml")
    s = cfg.system
    reference = build_reference(s.reference.spec(), s.dt_s, cfg.data.horizon + 1)
    lag = np.exp(-s.dt_s / s.attitude_lag_s)
    return tracking_feedforward(reference.acceleration, s.mass_kg, s.gravity_m_s2, lag).command, s, reference.phase


def test_a_reference_is_flyable_exactly_when_its_tilt_is_within_the_bound(raw):
    command, _, phase = reference_feedforward(raw)
    tilt = float(np.abs(command[:, :2]).max())
    worst = int(phase[np.abs(command[:, :2]).max(axis=1).argmax()])
    inside, outside = copy.deepcopy(raw), copy.deepcopy(raw)
    inside["system"]["tilt_max_rad"] = tilt * 1.001
    outside["system"]["tilt_max_rad"] = tilt * 0.999
    parse_config(inside, "q.yaml")
    with pytest.raises(ConfigError) as error:
        parse_config(outside, "q.yaml")
    name = ("arc", "S-descent", "figure-8")[worst]
    assert str(error.value) == (
        f'q.yaml: system.reference: got "the {name} (phase {worst + 1}) needs a tilt of {tilt:.3f} rad"; expected a '
        f"geometry and timing within system.tilt_max_rad = {tilt * 0.999} "
        f"(lengthen system.reference.durations_s[{worst}], or raise the bound)"
    )


def test_the_flyability_check_uses_the_prior_not_the_plant(raw):
    """The tilt a reference needs is the controller's feedforward: the prior's lag decides it, the plant's does not."""
    command, _, _ = reference_feedforward(raw)
    tilt = float(np.abs(command[:, :2]).max())
    raw["system"]["tilt_max_rad"] = tilt * 1.001
    raw["system"]["prior"] = {"attitude_lag_s": 0.15, "mass_kg": 1.0}  # the default plant's, stated
    slow_plant = copy.deepcopy(raw)
    slow_plant["system"]["attitude_lag_s"] = 0.6  # a slower plant: its own lag inversion would need more tilt
    parse_config(slow_plant, "q.yaml")
    slow_prior = copy.deepcopy(raw)
    slow_prior["system"]["prior"] = {"attitude_lag_s": 0.6}
    with pytest.raises(ConfigError, match="needs a tilt of"):
        parse_config(slow_prior, "q.yaml")


def test_a_reference_is_flyable_exactly_when_its_thrust_is_within_the_bounds(raw):
    command, s, phase = reference_feedforward(raw)
    weight = s.mass_kg * s.gravity_m_s2
    low, high = float(command[:, 2].min() / weight), float(command[:, 2].max() / weight)
    for bounds, flyable, worst in [
        ([low * 0.999, high * 1.001], True, None),
        ([low * 1.001, high * 1.001], False, int(phase[command[:, 2].argmin()])),
        ([low * 0.999, high * 0.999], False, int(phase[command[:, 2].argmax()])),
    ]:
        edited = copy.deepcopy(raw)
        edited["system"]["thrust_bounds_weight"] = bounds
        if flyable:
            parse_config(edited, "q.yaml")
            continue
        with pytest.raises(ConfigError) as error:
            parse_config(edited, "q.yaml")
        thrust = command[phase == worst, 2]
        name = ("arc", "S-descent", "figure-8")[worst]
        assert str(error.value) == (
            f"q.yaml: system.thrust_bounds_weight: got {bounds}; expected bounds containing the thrust "
            f"[{thrust.min():.2f}, {thrust.max():.2f}] N the {name} (phase {worst + 1}) needs, in units of the "
            f"prior's weight {weight:.3g} N (otherwise the QP is infeasible from the start)"
        )


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda c: c["system"]["wind"].update(phase_rad=[0.0, 1.0]),
            "system.wind.phase_rad: got [0.0, 1.0]; expected a list of 3 numbers (x, y, z)",
        ),
        (
            lambda c: c["system"].setdefault("reference", {}).update(durations_s=[4.0, 4.0]),
            "system.reference.durations_s: got [4.0, 4.0]; expected 3 durations (arc, descent, figure-8)",
        ),
        (
            lambda c: c["system"].update(thrust_bounds_weight=[1.0, 1.0]),
            "system.thrust_bounds_weight: got [1.0, 1.0]; expected [lower, upper] with lower < upper",
        ),
        (
            lambda c: c["system"].update(thrust_bounds_weight=[0.3, 2.0, 3.0]),
            "system.thrust_bounds_weight: got [0.3, 2.0, 3.0]; expected [lower, upper] with lower < upper",
        ),
        (
            lambda c: c["data"].update(horizon=2000),
            "data.horizon: got 2000; expected at most the flight's 1200 steps "
            "(sum of system.reference.durations_s / system.dt_s)",
        ),
        (
            lambda c: c["evaluate"]["closed_loop"].update(horizon=100),
            "evaluate.closed_loop.horizon: got 100; expected an MPC horizon shorter than the flight "
            "(data.horizon = 100)",
        ),
    ],
    ids=["wind-shape", "durations", "thrust-order", "thrust-length", "flight-length", "mpc-horizon"],
)
def test_each_check_names_the_file_the_field_the_value_and_the_fix(raw, edit, message):
    edit(raw)
    with pytest.raises(ConfigError) as error:
        parse_config(raw, "q.yaml")
    assert str(error.value) == f"q.yaml: {message}"


def test_the_admissible_range_holds_the_prior_and_excludes_each_couplings_sign_flip():
    model = quadrotor_error_model()
    lower, upper = model.admissible_range()
    prior = nominal_theta(1.0, 0.15, 0.02, 9.81)
    assert np.all(lower <= prior) and np.all(prior <= upper)
    for k, value in enumerate(prior):
        assert value != 0.0
        assert not lower[k] <= -value <= upper[k], model.names[k]  # a coupling of the wrong sign is not physics


def test_a_thrust_bound_of_zero_weight_is_named_not_divided_by(raw):
    raw["system"]["thrust_bounds_weight"] = [0.0, 0.5]  # a lower bound of 0 is allowed; this upper one is too low
    with pytest.raises(
        ConfigError, match=r"system\.thrust_bounds_weight: got \[0\.0, 0\.5\].* the prior's weight 9\.81 N"
    ):
        parse_config(raw, "q.yaml")
