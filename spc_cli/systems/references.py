"""The paper's tracking reference: a circular arc, an S-shaped descent and a figure-8.

Each phase moves along a geometric path g(s), s ∈ [0, 1], with the quintic
rest-to-rest timing ``s(u) = 10u³ − 15u⁴ + 6u⁵`` (u = phase-local time / duration),
so position, velocity and acceleration are continuous across the joins.
Velocity and acceleration are analytic: ``v = g'(s) ṡ``, ``a = g''(s) ṡ² + g'(s) s̈``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "PHASE_NAMES",
    "ReferenceSpec",
    "Reference",
    "build_reference",
    "feedforward_from_acceleration",
    "TrackingFeedforward",
    "tracking_feedforward",
]

GRAVITY_M_S2 = 9.81
#: the reference's phases by :attr:`Reference.phase` index (3: holding the last point after the figure-8)
PHASE_NAMES = ("arc", "S-descent", "figure-8", "final hold")


@dataclass(frozen=True)
class ReferenceSpec:
    """Geometry and timing of the three phases (all lengths in m, times in s).

    Attributes
    ----------
    arc_radius_m, arc_angle_rad : circular arc in the horizontal plane, centred so it starts at the origin.
    descent_depth_m : the S-descent goes down by this much (ends at z = −depth).
    descent_sway_m : lateral amplitude of the S.
    descent_advance_m : forward travel (along x) during the descent.
    eight_x_m, eight_y_m : figure-8 amplitudes (x = a sin 2πs, y = b sin 4πs).
    durations_s : (arc, descent, figure-8) phase durations.
    """

    arc_radius_m: float = 2.5
    arc_angle_rad: float = np.pi
    descent_depth_m: float = 2.5
    descent_sway_m: float = 1.0
    descent_advance_m: float = 2.0
    eight_x_m: float = 2.5
    eight_y_m: float = 1.25
    durations_s: tuple[float, float, float] = (5.0, 6.0, 13.0)


@dataclass(frozen=True)
class Reference:
    """Sampled reference: positions, velocities, accelerations (K, 3) at t = k dt, and phase index (K,)."""

    t_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    phase: np.ndarray


def _quintic(u: np.ndarray, duration: float):
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    ds = (30 * u**2 - 60 * u**3 + 30 * u**4) / duration
    dds = (60 * u - 180 * u**2 + 120 * u**3) / duration**2
    return s, ds, dds


def _arc(spec: ReferenceSpec, s):
    R, a = spec.arc_radius_m, spec.arc_angle_rad
    ang = a * s - np.pi / 2  # start at (0, 0) with the centre at (0, R)
    g = np.stack([R * np.cos(ang), R + R * np.sin(ang), 0 * s], -1)
    dg = np.stack([-R * a * np.sin(ang), R * a * np.cos(ang), 0 * s], -1)
    ddg = np.stack([-R * a * a * np.cos(ang), -R * a * a * np.sin(ang), 0 * s], -1)
    return g, dg, ddg


def _descent(spec: ReferenceSpec, s):
    d, w, h = spec.descent_advance_m, spec.descent_sway_m, spec.descent_depth_m
    two_pi = 2 * np.pi
    g = np.stack([-d * s, w * np.sin(two_pi * s), -h * s], -1)
    dg = np.stack([-d + 0 * s, w * two_pi * np.cos(two_pi * s), -h + 0 * s], -1)
    ddg = np.stack([0 * s, -w * two_pi**2 * np.sin(two_pi * s), 0 * s], -1)
    return g, dg, ddg


def _eight(spec: ReferenceSpec, s):
    a, b = spec.eight_x_m, spec.eight_y_m
    w1, w2 = 2 * np.pi, 4 * np.pi
    g = np.stack([a * np.sin(w1 * s), b * np.sin(w2 * s), 0 * s], -1)
    dg = np.stack([a * w1 * np.cos(w1 * s), b * w2 * np.cos(w2 * s), 0 * s], -1)
    ddg = np.stack([-a * w1**2 * np.sin(w1 * s), -b * w2**2 * np.sin(w2 * s), 0 * s], -1)
    return g, dg, ddg


def build_reference(spec: ReferenceSpec, dt_s: float, steps: int) -> Reference:
    """Sample the reference at t = k dt for k = 0..steps−1; after the last phase it holds the final point.

    Parameters
    ----------
    spec : phase geometry; dt_s : sampling interval; steps : number of samples (may exceed the
        phases' total duration, e.g. for an MPC horizon that looks past the end).
    """
    t = np.arange(steps) * dt_s
    pos = np.zeros((steps, 3))
    vel = np.zeros((steps, 3))
    acc = np.zeros((steps, 3))
    phase = np.full(steps, 3)
    start = np.zeros(3)
    t0 = 0.0
    for k, (path, duration) in enumerate(zip((_arc, _descent, _eight), spec.durations_s, strict=True)):
        end_point = start + path(spec, np.array([1.0]))[0][0]
        mask = (t >= t0 - 1e-12) & (t < t0 + duration - 1e-12)
        u = (t[mask] - t0) / duration
        s, ds, dds = _quintic(u, duration)
        g, dg, ddg = path(spec, s)
        pos[mask] = start + g
        vel[mask] = dg * ds[:, None]
        acc[mask] = ddg * ds[:, None] ** 2 + dg * dds[:, None]
        phase[mask] = k
        start, t0 = end_point, t0 + duration
    after = t >= t0 - 1e-12
    pos[after] = start
    return Reference(t_s=t, position=pos, velocity=vel, acceleration=acc, phase=phase)


def feedforward_from_acceleration(
    acceleration: np.ndarray,
    mass_kg: float,
    extra_acceleration: np.ndarray | None = None,
    gravity_m_s2: float = GRAVITY_M_S2,
):
    """Roll, pitch and thrust that produce a desired acceleration (yaw 0), inverting the full rotation.

    With thrust along ``R e3 = [cos φ sin ϑ, −sin φ, cos φ cos ϑ]`` the required specific force is
    ``f = a + g e3 − a_extra``; then ``T = m ‖f‖``, ``ϑ = atan2(f_x, f_z)``,
    ``φ = atan2(−f_y, sqrt(f_x² + f_z²))``.

    Parameters
    ----------
    acceleration : (K, 3) desired accelerations; extra_acceleration : (K, 3) known external
        acceleration to compensate (e.g. an estimated wind), or None.

    Returns
    -------
    roll_rad, pitch_rad, thrust_n : each (K,).
    """
    f = acceleration + np.array([0.0, 0.0, gravity_m_s2])
    if extra_acceleration is not None:
        f = f - extra_acceleration
    thrust = mass_kg * np.linalg.norm(f, axis=-1)
    pitch = np.arctan2(f[..., 0], f[..., 2])
    roll = np.arctan2(-f[..., 1], np.hypot(f[..., 0], f[..., 2]))
    return roll, pitch, thrust


@dataclass(frozen=True)
class TrackingFeedforward:
    """The attitude reference and inputs that make a reference acceleration, for a lagged attitude.

    Attributes
    ----------
    attitude : (..., K, 2) reference roll and pitch (rad): the tilt that points the thrust along f.
    command : (..., K, 3) applied feedforward [roll_cmd, pitch_cmd, thrust (N)]. The tilt commands
        invert the discrete first-order lag, ``cmd_t = (att_{t+1} − λ att_t) / (1 − λ)``, so the
        lagged attitude follows the reference exactly (the last command holds the attitude).
    model_input : (..., K, 3) the same inputs in the error model's coordinates (the vertical share
        of the thrust, ``T cos φ cos ϑ = m f_z``; gravity is the model's known constant drift, so the
        hover thrust, and with it the mass, is the model's to identify), the ū of the reference
        propagation term.
    """

    attitude: np.ndarray
    command: np.ndarray
    model_input: np.ndarray


def tracking_feedforward(
    acceleration: np.ndarray,
    mass_kg: float,
    gravity_m_s2: float,
    lag_factor: float,
    extra_acceleration: np.ndarray | None = None,
) -> TrackingFeedforward:
    """Feedforward of a reference acceleration for a quadrotor whose attitude lags its command.

    Parameters
    ----------
    acceleration : (..., K, 3) reference accelerations at consecutive samples.
    lag_factor : λ = exp(−dt/τ) of the attitude lag the reference is built for (the physics prior).
    extra_acceleration : (..., K, 3) known external acceleration to compensate, or None.
    """
    roll, pitch, thrust = feedforward_from_acceleration(acceleration, mass_kg, extra_acceleration, gravity_m_s2)
    attitude = np.stack([roll, pitch], -1)
    tilt_command = attitude.copy()
    tilt_command[..., :-1, :] = (attitude[..., 1:, :] - lag_factor * attitude[..., :-1, :]) / (1.0 - lag_factor)
    vertical = thrust * np.cos(roll) * np.cos(pitch)
    command = np.concatenate([tilt_command, thrust[..., None]], axis=-1)
    model_input = np.concatenate([tilt_command, vertical[..., None]], axis=-1)
    return TrackingFeedforward(attitude=attitude, command=command, model_input=model_input)
