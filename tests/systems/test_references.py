"""The tracking reference (spc_cli/systems/references.py): its geometry and timing from its definition
(section V of the paper, docs/design.md), continuity and waypoints, and the feedforward that inverts it."""

from __future__ import annotations

import numpy as np
import pytest

from spc_cli.systems.references import (
    ReferenceSpec,
    build_reference,
    feedforward_from_acceleration,
    tracking_feedforward,
)

# ---- The tracking reference's geometry and timing from its definition (section V of the paper, docs/design.md):
# an arc from the origin, an S-descent that returns to its line, a figure-8, each over its own duration with
# rest-to-rest timing, and the final point held after the last phase.


DT = 0.02


@pytest.fixture(scope="module")
def spec():
    return ReferenceSpec(arc_radius_m=2.0, arc_angle_rad=0.75 * np.pi, descent_depth_m=1.5, descent_sway_m=0.8,
                         descent_advance_m=1.2, eight_x_m=2.0, eight_y_m=1.0, durations_s=(3.0, 4.0, 5.0))  # fmt: skip


def test_each_phase_lasts_its_duration_and_the_last_point_is_held(spec):
    steps = int(round(sum(spec.durations_s) / DT)) + 25
    ref = build_reference(spec, DT, steps)
    np.testing.assert_allclose(ref.t_s, np.arange(steps) * DT, rtol=0, atol=0)
    counts = [int(np.sum(ref.phase == k)) for k in range(4)]
    assert counts == [150, 200, 250, 25]  # durations / dt samples each; then the hold (phase 3)
    held = ref.position[ref.phase == 3]
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    assert np.all(ref.velocity[ref.phase == 3] == 0.0) and np.all(ref.acceleration[ref.phase == 3] == 0.0)


def test_the_arc_starts_at_the_origin_and_sweeps_its_angle_on_its_circle(spec):
    ref = build_reference(spec, DT, 400)
    np.testing.assert_allclose(ref.position[0], 0.0, atol=1e-15)
    arc = ref.position[ref.phase == 0]
    centre = np.array([0.0, spec.arc_radius_m, 0.0])
    np.testing.assert_allclose(np.linalg.norm(arc - centre, axis=1), spec.arc_radius_m, rtol=1e-12)
    end = ref.position[ref.phase == 1][0]  # where the descent begins: the arc's end point
    angle = np.arctan2(end[1] - centre[1], end[0]) + np.pi / 2
    assert angle == pytest.approx(spec.arc_angle_rad, rel=1e-12)


def test_the_descent_ends_on_its_line_below_and_ahead_of_its_start(spec):
    ref = build_reference(spec, DT, 900)
    start = ref.position[ref.phase == 1][0]
    end = ref.position[ref.phase == 2][0]
    np.testing.assert_allclose(end - start, [-spec.descent_advance_m, 0.0, -spec.descent_depth_m], atol=1e-12)
    descent = ref.position[ref.phase == 1]
    sway = descent[:, 1] - start[1]
    assert sway.max() == pytest.approx(spec.descent_sway_m, rel=1e-3)  # one full S: out to +w and back to −w
    assert sway.min() == pytest.approx(-spec.descent_sway_m, rel=1e-3)


def test_the_figure_eight_closes_on_itself(spec):
    ref = build_reference(spec, DT, 900)
    start = ref.position[ref.phase == 2][0]
    np.testing.assert_allclose(ref.position[ref.phase == 3][0], start, atol=1e-12)


def test_the_feedforward_thrust_holds_this_plants_weight_at_rest():
    acc = np.zeros((4, 3))
    for mass, gravity in ((1.3, 9.7), (0.8, 3.71)):
        ff = tracking_feedforward(acc, mass, gravity, lag_factor=0.9)
        np.testing.assert_allclose(ff.command[:, 2], mass * gravity, rtol=1e-12)
        np.testing.assert_allclose(ff.command[:, :2], 0.0, atol=1e-15)


# ---- Continuity and waypoints, and the feedforward through the full rotation.


def test_reference_is_continuous_and_hits_its_waypoints():
    spec = ReferenceSpec(durations_s=(5.0, 6.0, 13.0))
    dt = 0.02
    ref = build_reference(spec, dt, 1300)
    # continuity of position and velocity: central differences match the analytic velocity/acceleration
    np.testing.assert_allclose((ref.position[2:] - ref.position[:-2]) / (2 * dt), ref.velocity[1:-1], atol=2e-3)
    np.testing.assert_allclose((ref.velocity[2:] - ref.velocity[:-2]) / (2 * dt), ref.acceleration[1:-1], atol=2e-2)
    arc = ref.phase == 0
    np.testing.assert_allclose(np.hypot(ref.position[arc, 0], ref.position[arc, 1] - 2.5), 2.5, atol=1e-12)
    descent = ref.phase == 1
    assert np.isclose(ref.position[descent, 2].min(), -2.5, atol=1e-4)
    eight = ref.phase == 2
    centre = ref.position[eight][0]
    assert np.isclose(np.abs(ref.position[eight, 0] - centre[0]).max(), 2.5, atol=1e-3)
    assert np.isclose(np.abs(ref.position[eight, 1] - centre[1]).max(), 1.25, atol=1e-3)
    assert np.allclose(ref.position[eight, 2], -2.5)
    assert np.allclose(ref.velocity[ref.phase == 3], 0.0)  # holds the last point after 24 s


def test_feedforward_inverts_the_full_rotation():
    rng = np.random.default_rng(0)
    acc = rng.normal(scale=3.0, size=(50, 3))
    roll, pitch, thrust = feedforward_from_acceleration(acc, 1.3)
    direction = np.stack([np.cos(roll) * np.sin(pitch), -np.sin(roll), np.cos(roll) * np.cos(pitch)], -1)
    np.testing.assert_allclose(thrust[:, None] * direction / 1.3 - [0, 0, 9.81], acc, atol=1e-12)
