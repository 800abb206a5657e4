"""The quadrotor's physics (paper, section V): the plant, its wind, the controller's prior, and the 16-parameter
structured error model; :mod:`.quadrotor` builds the task and the kind from them.

The plant (what the models never see): translational rigid-body dynamics with
thrust rotated by the actual roll φ and pitch ϑ (full rotation, yaw 0), linear
plus quadratic drag, first-order attitude lag, wind force, RK4 with sub-steps.
State x = [p (3), v (3), φ, ϑ] (8, SI units), input u = [φ_cmd, ϑ_cmd, T] (rad, rad, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import kernels
from ..reference_propagation import ReferencePropagation
from .base import AffineParametricModel
from .references import GRAVITY_M_S2, tracking_feedforward

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "WIND_ROWS",
    "N_PARAMETERS",
    "QuadrotorParams",
    "QuadrotorPrior",
    "Wind",
    "QuadrotorPlant",
    "WindCondition",
    "quadrotor_error_model",
    "nominal_theta",
]

STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "roll", "pitch")
INPUT_NAMES = ("roll_cmd", "pitch_cmd", "thrust")
#: the rows of the error model the wind force enters: the velocities (the `+preview` rows)
WIND_ROWS = (3, 4, 5)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical constants of the true plant.

    Attributes
    ----------
    mass_kg; gravity_m_s2; drag_linear_n_s_m (N s/m); drag_quadratic_n_s2_m2 (N s²/m², per axis);
    attitude_lag_s : time constant τ of roll and pitch; dt_s : sampling interval; substeps : RK4 steps per sample.
    """

    mass_kg: float = 1.0
    gravity_m_s2: float = GRAVITY_M_S2
    drag_linear_n_s_m: float = 0.10
    drag_quadratic_n_s2_m2: float = 0.03
    attitude_lag_s: float = 0.15
    dt_s: float = 0.02
    substeps: int = 4


@dataclass(frozen=True)
class QuadrotorPrior:
    """What the controller is told about the plant: the physics prior.

    Attributes
    ----------
    mass_kg; gravity_m_s2; attitude_lag_s : the design's values (drag is assumed 0); dt_s : the
        sampling interval (the controller's own clock).
    """

    mass_kg: float
    gravity_m_s2: float
    attitude_lag_s: float
    dt_s: float

    @property
    def lag_factor(self) -> float:
        """λ = exp(−dt/τ): the zero-order hold of the prior's attitude lag."""
        return float(np.exp(-self.dt_s / self.attitude_lag_s))

    @property
    def weight_n(self) -> float:
        """m g of the prior (N): the unit of the thrust bounds."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def gravity_drift(self) -> np.ndarray:
        """c (8,): gravity over one sample, −½ g dt² in z and −g dt in v_z (the model's known constant drift)."""
        c = np.zeros(8)
        c[2], c[5] = -0.5 * self.gravity_m_s2 * self.dt_s**2, -self.gravity_m_s2 * self.dt_s
        return c

    def theta(self) -> np.ndarray:
        """θ_nominal (16,): the prior's hover linearization (:func:`nominal_theta`)."""
        return nominal_theta(self.mass_kg, self.attitude_lag_s, self.dt_s, self.gravity_m_s2)

    def feedforward(self, acceleration: np.ndarray, extra_acceleration: np.ndarray | None = None):
        """The prior's feedforward for (..., K, 3) accelerations (:func:`tracking_feedforward`)."""
        return tracking_feedforward(acceleration, self.mass_kg, self.gravity_m_s2, self.lag_factor, extra_acceleration)


@dataclass(frozen=True)
class Wind:
    """Force ``F(t) = mean + amplitude ⊙ sin(2π f t + phase)`` in N, each (3,)."""

    mean_n: np.ndarray
    amplitude_n: np.ndarray
    frequency_hz: np.ndarray
    phase_rad: np.ndarray

    def fields(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(mean, amplitude, frequency, phase), each (3,) or, for per-flight gusts, (N, 3)."""
        return self.mean_n, self.amplitude_n, self.frequency_hz, self.phase_rad

    def force(self, t_s: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)[..., None]
        return self.mean_n + self.amplitude_n * np.sin(2 * np.pi * self.frequency_hz * t + self.phase_rad)


@dataclass(frozen=True)
class QuadrotorPlant:
    """The true simulator, batched over flights.

    Attributes
    ----------
    params : physical constants; wind : the wind; measurement_noise_std : std of additive
        Gaussian noise on the measured state (0 = none), per component or scalar.
    """

    params: QuadrotorParams
    wind: Wind
    measurement_noise_std: float = 0.0
    state_dim: int = 8
    input_dim: int = 3

    def derivative(self, x: np.ndarray, u: np.ndarray, t_s: float) -> np.ndarray:
        """Continuous-time dynamics ẋ = f(x, u, t) for a batch x (N, 8), u (N, 3)."""
        p = self.params
        v = x[:, 3:6]
        roll, pitch = x[:, 6], x[:, 7]
        thrust_dir = np.stack([np.cos(roll) * np.sin(pitch), -np.sin(roll), np.cos(roll) * np.cos(pitch)], -1)
        drag = p.drag_linear_n_s_m * v + p.drag_quadratic_n_s2_m2 * np.abs(v) * v
        force = u[:, 2:3] * thrust_dir - drag + self.wind.force(t_s)
        acc = force / p.mass_kg - np.array([0.0, 0.0, p.gravity_m_s2])
        att_rate = (u[:, :2] - x[:, 6:8]) / p.attitude_lag_s
        return np.concatenate([v, acc, att_rate], axis=1)

    def step(self, x: np.ndarray, u: np.ndarray, t_s: float) -> np.ndarray:
        """One sample interval with the input held (zero-order hold), RK4 with ``substeps`` sub-steps.

        The compiled kernel evaluates :meth:`derivative` term by term in the same order; a test holds
        the two to rounding.
        """
        x = kernels.f64(x)
        return self._step(x, u, t_s, self._kernel_constants(x.shape[0]))

    def _kernel_constants(self, runs: int) -> tuple:
        """(dt, substeps, physics (5,), wind (runs, 4, 3)): the compiled step's constants for ``runs`` flights."""
        p = self.params
        physics = np.array([getattr(p, name) for name in kernels.QUADROTOR_PHYSICS], dtype=float)
        wind = kernels.f64(np.stack([np.broadcast_to(a, (runs, 3)) for a in self.wind.fields()], axis=1))
        return float(p.dt_s), int(p.substeps), physics, wind

    @staticmethod
    def _step(x: np.ndarray, u: np.ndarray, t_s: float, constants: tuple) -> np.ndarray:
        return kernels.quadrotor_rk4_step(x, kernels.f64(u), float(t_s), *constants)

    def simulate(
        self,
        x0: np.ndarray,
        policy,
        steps: int,
        rng: np.random.Generator | None = None,
        noise: np.ndarray | None = None,
    ):
        """Closed loop: measured state -> policy -> plant, for ``steps`` samples.

        Parameters
        ----------
        x0 : (N, 8); policy : ``(t, measured X (N, 8)) -> U (N, 3)``; rng : draws the measurement noise
        (data collection: the measured states are recorded); noise : (N, steps+1, 8) the measurement
        noise itself, drawn beforehand (evaluation: the policy sees the noisy state, the true states are
        recorded, so every controller meets the same noise and is scored on where the vehicle was).

        Returns
        -------
        X : (N, steps+1, 8) measured states (``rng``) or true states (``noise``); U : (N, steps, 3) applied inputs.
        """
        N = x0.shape[0]
        X = np.empty((N, steps + 1, 8))
        U = np.empty((N, steps, 3))
        x = np.array(x0, dtype=float)

        def measure(state, t):
            if noise is not None:
                return state + noise[:, t]
            if self.measurement_noise_std > 0 and rng is not None:
                return state + self.measurement_noise_std * rng.standard_normal(state.shape)
            return state

        constants = self._kernel_constants(N)  # the wind rows of every flight, built once per flight batch
        seen = measure(x, 0)
        X[:, 0] = x if noise is not None else seen
        for t in range(steps):
            U[:, t] = policy(t, seen)
            x = self._step(x, U[:, t], t * self.params.dt_s, constants)
            seen = measure(x, t + 1)
            X[:, t + 1] = x if noise is not None else seen
        return X, U


# parameter layout of the error model: (name, matrix, row, column, admissible lower, upper).
# The admissible range is physics: positions integrate velocity forward, drag cannot push
# (damping factor in [0, 1]), the attitude lag is stable and its gain a fraction, and each
# tilt/thrust coupling keeps the sign of R e3 = [cos φ sin ϑ, −sin φ, cos φ cos ϑ].
_INF = np.inf
_PARAMETERS = (
    ("pos_vel_x", "A", 0, 3, 0.0, _INF),
    ("pos_vel_y", "A", 1, 4, 0.0, _INF),
    ("pos_vel_z", "A", 2, 5, 0.0, _INF),
    ("pos_pitch_x", "A", 0, 7, 0.0, _INF),
    ("pos_roll_y", "A", 1, 6, -_INF, 0.0),
    ("pos_thrust_z", "B", 2, 2, 0.0, _INF),
    ("vel_damping_x", "A", 3, 3, 0.0, 1.0),
    ("vel_damping_y", "A", 4, 4, 0.0, 1.0),
    ("vel_damping_z", "A", 5, 5, 0.0, 1.0),
    ("vel_pitch_x", "A", 3, 7, 0.0, _INF),
    ("vel_roll_y", "A", 4, 6, -_INF, 0.0),
    ("vel_thrust_z", "B", 5, 2, 0.0, _INF),
    ("roll_lag", "A", 6, 6, 0.0, 1.0),
    ("pitch_lag", "A", 7, 7, 0.0, 1.0),
    ("roll_gain", "B", 6, 0, 0.0, 1.0),
    ("pitch_gain", "B", 7, 1, 0.0, 1.0),
)


#: the error model's parameter count
N_PARAMETERS = len(_PARAMETERS)


def quadrotor_error_model(propagation: ReferencePropagation | None = None) -> AffineParametricModel:
    """Position-level linear model ``e⁺ = A(θ) e + B(θ) δu + d_t(θ)`` with 16 parameters.

    Positions integrate velocity (pos_vel_*) and, within a sample, tilt and thrust
    (pos_pitch_x, pos_roll_y, pos_thrust_z); velocities decay (vel_damping_*) and are
    driven by tilt and thrust (vel_pitch_x, vel_roll_y, vel_thrust_z); roll and pitch
    follow their commands through a lag (roll_lag, pitch_lag, roll_gain, pitch_gain).
    The position diagonal is fixed at 1; every other entry is zero. ``propagation`` is the
    reference the error is taken around (its term d_t(θ)); None gives the model without it.
    """
    n, m, p = 8, 3, len(_PARAMETERS)
    A_const = np.zeros((n, n))
    A_const[0, 0] = A_const[1, 1] = A_const[2, 2] = 1.0
    A_basis = np.zeros((p, n, n))
    B_basis = np.zeros((p, n, m))
    for k, (_, which, row, col, _lo, _hi) in enumerate(_PARAMETERS):
        (A_basis if which == "A" else B_basis)[k, row, col] = 1.0
    return AffineParametricModel(
        A_const=A_const,
        B_const=np.zeros((n, m)),
        A_basis=A_basis,
        B_basis=B_basis,
        names=tuple(name for name, *_ in _PARAMETERS),
        admissible_lower=np.array([p[4] for p in _PARAMETERS]),
        admissible_upper=np.array([p[5] for p in _PARAMETERS]),
        propagation=propagation,
    )


def nominal_theta(mass_kg: float, attitude_lag_s: float, dt_s: float, gravity_m_s2: float = GRAVITY_M_S2) -> np.ndarray:
    """The prior (nominal-physics) θ: hover linearization, no drag, exact zero-order hold of the lag."""
    g, dt = gravity_m_s2, dt_s
    lag = np.exp(-dt / attitude_lag_s)
    values = {
        "pos_vel_x": dt,
        "pos_vel_y": dt,
        "pos_vel_z": dt,
        "pos_pitch_x": 0.5 * dt * dt * g,
        "pos_roll_y": -0.5 * dt * dt * g,
        "pos_thrust_z": 0.5 * dt * dt / mass_kg,
        "vel_damping_x": 1.0,
        "vel_damping_y": 1.0,
        "vel_damping_z": 1.0,
        "vel_pitch_x": dt * g,
        "vel_roll_y": -dt * g,
        "vel_thrust_z": dt / mass_kg,
        "roll_lag": lag,
        "pitch_lag": lag,
        "roll_gain": 1.0 - lag,
        "pitch_gain": 1.0 - lag,
    }
    return np.array([values[name] for name, *_ in _PARAMETERS])


@dataclass(frozen=True)
class WindCondition:
    """An evaluation condition for the wind (the training data are unchanged).

    Attributes
    ----------
    name : label in the tables; wind_scale : factor on the mean and gust amplitudes;
    random_phase : draw the gust phases of each flight uniformly in [0, 2π) from ``seed``.
    """

    name: str
    wind_scale: float = 1.0
    random_phase: bool = False
    seed: int = 0

    @property
    def is_nominal(self) -> bool:
        return self.wind_scale == 1.0 and not self.random_phase

    def apply(self, plant: QuadrotorPlant, runs: int) -> QuadrotorPlant:
        wind = plant.wind
        phase = wind.phase_rad
        if self.random_phase:
            phase = np.random.default_rng(self.seed).uniform(0.0, 2 * np.pi, size=(runs, 3))
        new = Wind(wind.mean_n * self.wind_scale, wind.amplitude_n * self.wind_scale, wind.frequency_hz, phase)
        return QuadrotorPlant(plant.params, new, plant.measurement_noise_std)
