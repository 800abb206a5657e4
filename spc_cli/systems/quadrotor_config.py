"""The quadrotor kind's config section: the true plant's constants, the prior the controller is told, the wind
and the reference (:class:`QuadrotorSystemConfig`, ``system: {kind: quadrotor, ...}``; :mod:`.quadrotor` is the
kind that reads it). Declarations and the prior they resolve to; no numerics.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from ..schema import Strict
from .quadrotor_physics import QuadrotorParams, QuadrotorPrior
from .references import ReferenceSpec

__all__ = ["WindConfig", "ReferenceConfig", "PriorConfig", "QuadrotorSystemConfig"]


class WindConfig(Strict):
    """Wind force ``mean + amplitude ⊙ sin(2π f t + phase)`` in N, each a list of 3 (x, y, z)."""

    mean_n: list[float]
    """Steady wind force (N) on x, y, z, on the true plant; a wind_scale condition of evaluate scales it."""
    amplitude_n: list[float]
    """Gust amplitude (N) of the sinusoid on x, y, z; a wind_scale condition of evaluate scales it."""
    frequency_hz: list[float]
    """Gust frequency (Hz) on x, y, z."""
    phase_rad: list[float]
    """Gust phase (rad) on x, y, z; a random_phase condition of evaluate redraws it per flight."""


#: the defaults of the config sections are the physics' and the geometry's own (one place for each value)
_PHYSICS = QuadrotorParams()
_GEOMETRY = ReferenceSpec()


class ReferenceConfig(Strict):
    """Arc, S-descent and figure-8 (lengths in m, angles in rad, durations in s); defaults: :class:`ReferenceSpec`."""

    arc_radius_m: Annotated[float, Field(gt=0)] = _GEOMETRY.arc_radius_m
    """Radius (m) of the first phase, a horizontal circular arc that starts at the origin."""
    arc_angle_rad: Annotated[float, Field(gt=0)] = float(_GEOMETRY.arc_angle_rad)
    """Angle (rad) the arc sweeps about its centre."""
    descent_depth_m: Annotated[float, Field(ge=0)] = _GEOMETRY.descent_depth_m
    """How far (m) the S-descent goes down: it ends this far below its start (z = −depth after a flat arc)."""
    descent_sway_m: Annotated[float, Field(ge=0)] = _GEOMETRY.descent_sway_m
    """Lateral (y) amplitude (m) of the S-descent's sway, y = sway · sin 2πs."""
    descent_advance_m: float = _GEOMETRY.descent_advance_m
    """Distance (m) the S-descent travels along −x while it descends (a negative value travels along +x)."""
    eight_x_m: Annotated[float, Field(gt=0)] = _GEOMETRY.eight_x_m
    """The figure-8's amplitude (m) in x, x = a sin 2πs."""
    eight_y_m: Annotated[float, Field(gt=0)] = _GEOMETRY.eight_y_m
    """The figure-8's amplitude (m) in y, y = b sin 4πs."""
    durations_s: list[Annotated[float, Field(gt=0)]] = list(_GEOMETRY.durations_s)
    """Durations (s) of the arc, the S-descent and the figure-8 (three); their sum / dt_s is the flight's step count,
    which bounds data.horizon."""

    def spec(self) -> ReferenceSpec:
        return ReferenceSpec(**{**self.model_dump(), "durations_s": tuple(self.durations_s)})


class PriorConfig(Strict):
    """What the controller is told about the plant (drag is assumed 0); defaults: the plant's own values."""

    mass_kg: Annotated[float, Field(gt=0)] | None = None
    """The mass (kg) the controller is told (θ_nominal, the feedforward thrust, the thrust bounds' unit); None: the
    plant's ``mass_kg``."""
    gravity_m_s2: Annotated[float, Field(gt=0)] | None = None
    """The gravity (m/s²) the controller is told (θ_nominal, the feedforward, the model's gravity drift, the thrust
    bounds' unit); None: the plant's."""
    attitude_lag_s: Annotated[float, Field(gt=0)] | None = None
    """The attitude lag τ (s) the controller is told (θ_nominal's λ = exp(−dt/τ), the feedforward's tilt commands);
    None: the plant's."""


class QuadrotorSystemConfig(Strict):
    """The wind-disturbed quadrotor of the paper's section V (SI units).

    The plant's constants (mass, gravity, drag, lag) are the simulator's alone; ``prior`` is what the
    controller is told (a value it leaves out is the plant's: the controller then knows it exactly).
    """

    kind: Literal["quadrotor"]
    """Selects this system kind: ``quadrotor``, the wind-disturbed tracking task of the paper's section V."""
    mass_kg: Annotated[float, Field(gt=0)] = _PHYSICS.mass_kg
    """The true plant's mass (kg), read only by the simulator; the controller uses ``prior.mass_kg`` (this value when
    the prior leaves it out)."""
    gravity_m_s2: Annotated[float, Field(gt=0)] = _PHYSICS.gravity_m_s2
    """The true plant's gravitational acceleration (m/s²), read only by the simulator; the controller uses
    ``prior.gravity_m_s2`` (this value if unset)."""
    drag_linear_n_s_m: Annotated[float, Field(ge=0)] = _PHYSICS.drag_linear_n_s_m
    """The true plant's linear drag k1 (N s/m) of F_drag = −(k1 v + k2 |v| v), per axis; the controller's prior assumes
    no drag."""
    drag_quadratic_n_s2_m2: Annotated[float, Field(ge=0)] = _PHYSICS.drag_quadratic_n_s2_m2
    """The true plant's quadratic drag k2 (N s²/m²) of F_drag = −(k1 v + k2 |v| v), per axis; the controller's prior
    assumes no drag."""
    attitude_lag_s: Annotated[float, Field(gt=0)] = _PHYSICS.attitude_lag_s
    """Time constant τ (s) of the true plant's first-order roll and pitch lag behind their commands; the controller uses
    ``prior.attitude_lag_s``."""
    dt_s: Annotated[float, Field(gt=0)] = _PHYSICS.dt_s
    """Sampling interval Δt (s), shared by the plant, the controller's prior and the reference's samples (section V:
    0.02 s)."""
    rk4_substeps: Annotated[int, Field(ge=1)] = _PHYSICS.substeps
    """RK4 sub-steps per sampling interval in the true plant's simulator (the input held over the interval)."""
    measurement_noise_std: Annotated[float, Field(ge=0)] = 0.0
    """Std of additive Gaussian noise on each measured state component (its SI unit); 0: none. The data record measured
    states; evaluate's controllers see them, scored on the true ones."""
    tilt_max_rad: Annotated[float, Field(gt=0, lt=1.5)] = 0.5
    """Bound (rad) on the roll and pitch commands, ±tilt_max_rad: the MPC's and the data policy's input bounds; every
    reference phase must fit within it."""
    thrust_bounds_weight: list[Annotated[float, Field(ge=0)]] = [0.3, 2.0]
    """Thrust bounds [lower, upper] in units of the prior's weight m g (the actuator's rating, known to the controller);
    lower < upper."""
    initial_position_std_m: Annotated[float, Field(ge=0)] = 0.1
    """Std (m), per axis, of the Gaussian initial position offset from the reference's start (data flights, and so the
    test flights' starts)."""
    initial_velocity_std_m_s: Annotated[float, Field(ge=0)] = 0.05
    """Std (m/s), per axis, of the Gaussian initial velocity offset from the reference's; the attitude starts on the
    reference."""
    prior: PriorConfig = PriorConfig()
    """What the controller is told of the plant: θ_nominal, the feedforward, the preview's conversion and the data
    policy come from it alone."""
    wind: WindConfig
    """The wind force on the true plant (section V); no controller reads it (a preview or an observer estimates it from
    residuals)."""
    reference: ReferenceConfig = ReferenceConfig()
    """Geometry and timing of the tracked reference: an arc, an S-descent and a figure-8 (section V)."""

    @property
    def flight_steps(self) -> int:
        return int(round(sum(self.reference.durations_s) / self.dt_s))

    @property
    def controller_prior(self) -> QuadrotorPrior:
        """The prior every controller is built from: the ``prior`` block, the plant's value where it is silent."""
        given = self.prior

        def pick(name: str) -> float:
            value = getattr(given, name)
            return float(getattr(self, name) if value is None else value)

        return QuadrotorPrior(pick("mass_kg"), pick("gravity_m_s2"), pick("attitude_lag_s"), self.dt_s)

    @property
    def prior_is_the_plant(self) -> bool:
        """The prior's mass, gravity and lag are the plant's (the controller knows all but the drag)."""
        q = self.controller_prior
        return (q.mass_kg, q.gravity_m_s2, q.attitude_lag_s) == (self.mass_kg, self.gravity_m_s2, self.attitude_lag_s)

    def prior_against_plant(self) -> list[tuple[str, float, float]]:
        """(quantity, the prior's value, the plant's) for mass (kg), gravity (m/s²), attitude lag (s) and drag."""
        q = self.controller_prior
        return [
            ("mass (kg)", q.mass_kg, self.mass_kg),
            ("gravity (m/s²)", q.gravity_m_s2, self.gravity_m_s2),
            ("attitude lag (s)", q.attitude_lag_s, self.attitude_lag_s),
            ("linear drag (N s/m)", 0.0, self.drag_linear_n_s_m),
            ("quadratic drag (N s²/m²)", 0.0, self.drag_quadratic_n_s2_m2),
        ]

    @property
    def theta_nominal(self) -> np.ndarray:
        """The physics prior of this configuration (:func:`nominal_theta` of :attr:`controller_prior`)."""
        return self.controller_prior.theta()
