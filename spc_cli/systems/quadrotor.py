"""Wind-disturbed quadrotor tracking (paper, section V): plant, wind, structured linear model.

The plant (what the models never see): translational rigid-body dynamics with
thrust rotated by the actual roll φ and pitch ϑ (full rotation, yaw 0), linear
plus quadratic drag, first-order attitude lag, wind force, RK4 with sub-steps.
State x = [p (3), v (3), φ, ϑ] (8, SI units), input u = [φ_cmd, ϑ_cmd, T] (rad, rad, N).

What the controller knows is apart from the plant: a :class:`QuadrotorPrior` (the design's mass,
gravity and attitude lag, drag assumed 0, and the sampling interval). θ_nominal, the feedforward, the
reference attitudes, the preview's conversion into tilt and thrust, and the data policy are built from
it alone; only the simulator reads the plant's :class:`QuadrotorParams`.

The prediction model is linear in tracking-error coordinates
``e = x − r``, ``δu = u − u_ff`` with 16 physically meaningful parameters
(see :func:`quadrotor_error_model`) and the reference propagation term
``d_t(θ) = A(θ) r_t + B(θ) ū_t − r_{t+1}`` (:mod:`spc_cli.reference_propagation`):
``e⁺ = A(θ) e + B(θ) δu + d_t(θ) + w_t``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from .. import kernels
from ..lq import QuadraticCost, lqr_gain
from ..reference_propagation import ReferencePropagation, propagation_term
from ..report_facts import ReportFacts, TrackingFacts
from ..schema import Strict, config_error
from .base import AffineParametricModel, ClosedLoopBatch, Flight, SystemKind, task_cost
from .linear import excitation_std
from .references import (
    GRAVITY_M_S2,
    PHASE_NAMES,
    Reference,
    ReferenceSpec,
    build_reference,
    tracking_feedforward,
)

__all__ = [
    "QuadrotorParams",
    "QuadrotorPrior",
    "Wind",
    "QuadrotorPlant",
    "QuadrotorTracking",
    "WindCondition",
    "quadrotor_error_model",
    "nominal_theta",
    "WindConfig",
    "ReferenceConfig",
    "PriorConfig",
    "QuadrotorSystemConfig",
    "QuadrotorKind",
    "QUADROTOR",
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
class QuadrotorTracking:
    """The paper's task: track the reference under wind with MPC on an identified error model.

    Frozen: built whole with its cost (:func:`~spc_cli.systems.base.task_cost`), never changed after.

    Attributes
    ----------
    plant : true simulator (only the flights read it); prior : what every controller knows of the
    plant (θ_nominal, the feedforward, the preview's conversion, the data policy); reference : sampled
    over horizon + mpc_horizon + 1 steps;
    cost : Q, R, P in error coordinates; horizon : T flight steps; mpc_horizon : N;
    u_lower, u_upper : (3,) plant input bounds; excitation_std : (3,) data-policy excitation;
    initial_std : (8,) std of the initial offset from the reference.
    """

    plant: QuadrotorPlant
    prior: QuadrotorPrior
    reference: Reference
    cost: QuadraticCost
    horizon: int
    mpc_horizon: int
    u_lower: np.ndarray
    u_upper: np.ndarray
    excitation_std: np.ndarray
    initial_std: np.ndarray
    fast_path: bool = True
    exact_active_set: bool = False
    on_solver_failure: str = "abort"
    dob_window: int = 10
    # set in __post_init__ from the prior and the reference
    state_names: tuple[str, ...] = field(init=False, repr=False)
    input_names: tuple[str, ...] = field(init=False, repr=False)
    tracked: tuple[int, ...] = field(init=False, repr=False)
    disturbance_rows: tuple[int, ...] = field(init=False, repr=False)
    theta_nominal: np.ndarray = field(init=False, repr=False)
    u_ff: np.ndarray = field(init=False, repr=False)
    r: np.ndarray = field(init=False, repr=False)
    model: AffineParametricModel = field(init=False, repr=False)

    def __post_init__(self) -> None:
        resolve = partial(object.__setattr__, self)  # frozen: the derived attributes are set here, once
        resolve("state_names", STATE_NAMES)
        resolve("input_names", INPUT_NAMES)
        resolve("tracked", (0, 1, 2))
        resolve("disturbance_rows", WIND_ROWS)
        resolve("theta_nominal", self.prior.theta())
        ff = self.prior.feedforward(self.reference.acceleration)
        resolve("u_ff", ff.command)  # (T+N+1, 3) applied feedforward
        resolve("r", np.concatenate([self.reference.position, self.reference.velocity, ff.attitude], axis=1))
        resolve(
            "model", quadrotor_error_model(ReferencePropagation(self.r, ff.model_input[:-1], self.prior.gravity_drift))
        )

    @property
    def theta_true(self) -> None:
        return None  # the plant is nonlinear: no θ in the model class is "true"

    # -- data ------------------------------------------------------------------
    def baseline_gain(self, theta: np.ndarray | None = None) -> np.ndarray:
        """LQR on the prior (nominal-physics) model, or on ``theta``: the data-collection controller."""
        A, B = self.model.matrices(self.theta_nominal if theta is None else theta)
        return lqr_gain(A, B, self.cost.Q, self.cost.R)

    def collect(self, rng: np.random.Generator, count: int, policy_theta: np.ndarray | None = None):
        """Flights of the reference by the LQR of ``policy_theta`` (default: nominal physics) plus excitation."""
        T = self.horizon
        K = self.baseline_gain(policy_theta)
        x0 = self._initial_states(rng, count)
        excitation = rng.standard_normal((count, T, 3)) * self.excitation_std

        def policy(t, x):
            du = -(x - self.r[t]) @ K.T + excitation[:, t]
            return np.clip(self.u_ff[t] + du, self.u_lower, self.u_upper)

        X, U = self.plant.simulate(x0, policy, T, rng)
        R = np.broadcast_to(self.r[: T + 1], X.shape).copy()
        return X, U, R

    def model_coordinates(self, X, U, R):
        """Tracking error e = x − r and input deviation δu = u − u_ff (nominal feedforward)."""
        return X - R, U - self.u_ff[: U.shape[1]]

    # -- deployment metric: undefined without a truth in the model class ---------
    def deployment_scenarios(self, rng):
        return None

    def deployment_cost(self, theta, w_bar, scenarios, controller_cost=None) -> None:
        """V of Definition 1 is not defined for this task (no θ_true, tracking): None."""
        return None

    # -- closed loop --------------------------------------------------------------
    def _initial_states(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """(count, 8) initial states drawn around the reference's start (collect's and the held-out judge's)."""
        return self.r[0] + rng.standard_normal((count, 8)) * self.initial_std

    def _with_noise(self, starts: list, rng: np.random.Generator | None) -> list:
        """Each start as a case (x0, its measurement noise (T+1, 8)) drawn from ``rng``, in order; the starts alone
        without noise (or without ``rng``)."""
        std = self.plant.measurement_noise_std
        if std == 0 or rng is None:
            return starts
        return [(x0, std * rng.standard_normal((self.horizon + 1, 8))) for x0 in starts]

    def held_out_cases(self, rng: np.random.Generator, count: int) -> list:
        """``count`` closed-loop runs of the method's own: initial states drawn around the reference's start as
        collect draws them, each with the measurement noise its controller will see (as in
        :meth:`closed_loop_cases`)."""
        return self._with_noise(list(self._initial_states(rng, count)), rng)

    def closed_loop_cases(self, test_X, scenarios, rng: np.random.Generator | None = None):
        """Closed-loop metrics start from the test flights' initial conditions: (8,) each.

        With measurement noise (and ``rng``, the evaluation's own stream), each case is (x0, noise
        (T+1, 8)): the noise its controller will see, the same for every controller and condition.
        """
        return self._with_noise([x0 for x0 in test_X[:, 0]], rng)

    def disturbance_rows_of(self, treatment: str) -> tuple[int, ...]:
        """The rows of W̄ a disturbance treatment uses: ``preview`` the wind rows, ``preview-full`` and ``dob`` all."""
        return self.disturbance_rows if treatment == "preview" else tuple(range(len(STATE_NAMES)))

    def shifted_references(self, A: np.ndarray, B: np.ndarray, w_window: np.ndarray, t: int):
        """Disturbance estimate in the prediction model and in the feedforward tilt reference.

        For the window t..t+N, the estimated wind acceleration is the velocity rows of the
        disturbance estimate / dt. Feedforward roll, pitch and thrust are recomputed to cancel
        it (``f = a_ref + g e3 − â_w``), the attitude reference follows them, and the model plans in
        the shifted coordinates with ``w_k + d^w_k(θ)``, where ``d^w`` is the reference propagation
        term of the shifted reference: the model's prediction is the same in both coordinates, to
        the change of linearization point.

        Parameters
        ----------
        A, B : model matrices; w_window : (R, N+1, 8) disturbance estimate per run for steps t..t+N;
        t : first step of the window.

        Returns
        -------
        r_w : (R, N+1, 8) reference; u_ff_w : (R, N, 3) applied feedforward; preview : (R, N, 8).
        """
        K = w_window.shape[1]
        acc = np.broadcast_to(self.reference.acceleration[t : t + K], w_window[..., 3:6].shape)
        ff = self.prior.feedforward(acc, extra_acceleration=w_window[..., 3:6] / self.prior.dt_s)
        r_w = np.broadcast_to(self.r[t : t + K], w_window.shape).copy()
        r_w[..., 6:8] = ff.attitude
        preview = w_window[:, :-1] + propagation_term(A, B, r_w, ff.model_input[:, :-1], self.prior.gravity_drift)
        return r_w, ff.command[:, :-1], preview

    def diffctrl_windows(self, E_train, W_train, w_bar, stride, treatment):
        """DiffCtrl's training windows: MPC-horizon stretches of every training flight, every ``stride`` steps.

        Each window starts at a recorded error state, carries that flight's recorded residuals, and
        has the plant's input bounds around the nominal feedforward, like the MPC at that step.
        ``treatment`` (none, preview, preview-full) sets the rows of W̄ the controller plans with.
        """
        from ..diffctrl import DiffCtrlWindows

        N = self.mpc_horizon
        starts = list(range(0, self.horizon - N + 1, stride))
        x0 = np.concatenate([E_train[:, t] for t in starts])
        W = np.concatenate([W_train[:, t : t + N] for t in starts])
        reps = E_train.shape[0]
        lower = np.concatenate([np.repeat((self.u_lower - self.u_ff[t : t + N])[None], reps, 0) for t in starts])
        upper = np.concatenate([np.repeat((self.u_upper - self.u_ff[t : t + N])[None], reps, 0) for t in starts])
        prev = None
        if treatment != "none":
            rows = list(self.disturbance_rows_of(treatment))
            masked = np.zeros_like(w_bar)
            masked[:, rows] = w_bar[:, rows]
            prev = np.concatenate([np.repeat(masked[None, t : t + N], reps, 0) for t in starts])
        return DiffCtrlWindows(
            x0=x0, W=W, preview=prev, lower=lower, upper=upper, start=np.repeat(np.array(starts), reps)
        )

    def closed_loop(self, theta, cases, mode="none", w_bar=None, controller_cost=None, condition=None):
        """Test flights under Clarabel MPC (horizon N, plant input bounds) on the true plant, as one batch.

        The MPC's model always carries its reference propagation term d_t(θ). ``mode`` is the
        disturbance treatment: ``none`` (nominal reference and feedforward, no disturbance model),
        ``preview`` (the wind rows of the time-aligned mean training residual W̄, as the paper's SPC
        MPC), ``preview-full`` (all 8 rows of W̄), or ``dob`` (an online disturbance observer: the
        mean of the last ``dob_window`` residuals, held over the horizon). Preview and observer move
        their wind estimate into the feedforward tilt and thrust (:meth:`shifted_references`).
        condition: a :class:`WindCondition` for the plant's wind (the models are unchanged).
        """
        from ..mpc import LinearMPC, run_closed_loop
        from .linear import ResidualObserver

        A, B = self.model.matrices(theta)
        N, T = self.mpc_horizon, self.horizon
        drift = self.model.drift(A, B, T + N)  # (T+N, 8): the reference covers T+N+1 states
        noisy = bool(cases) and isinstance(cases[0], tuple)
        X0 = np.stack([np.asarray(c[0] if noisy else c) for c in cases])
        noise = np.stack([c[1] for c in cases]) if noisy else None
        R = X0.shape[0]
        plant = self.plant if condition is None else condition.apply(self.plant, R)
        mpc = LinearMPC(
            A,
            B,
            controller_cost or self.cost,
            N,
            with_bounds=True,
            fast_path=self.fast_path,
            active_set=self.exact_active_set,
        )
        if mode in ("preview", "preview-full"):
            rows = list(self.disturbance_rows_of(mode))
            steps = self.r.shape[0]
            w_pad = np.zeros((steps, w_bar.shape[1]))
            w_pad[: w_bar.shape[0], rows] = w_bar[:, rows]
            w_pad[w_bar.shape[0] :, rows] = w_bar[-1, rows]
        observer = ResidualObserver(A, B, self.dob_window, R, 8, drift=drift) if mode == "dob" else None
        current = {}

        def problem(t, X):
            e = X - self.r[t]
            if mode == "none":
                current["u_ff"] = self.u_ff[t]
                return e, drift[t : t + N], self.u_lower - self.u_ff[t : t + N], self.u_upper - self.u_ff[t : t + N]
            if mode == "dob":
                w_window = np.repeat(observer.update(t, e)[:, None, :], N + 1, axis=1)
            else:
                w_window = w_pad[None, t : t + N + 1]
            r_w, u_ff_w, preview = self.shifted_references(A, B, w_window, t)
            current["u_ff"] = u_ff_w[:, 0]
            return X - r_w[:, 0], preview, self.u_lower - u_ff_w, self.u_upper - u_ff_w

        def to_input(t, dU0):
            u = np.clip(current["u_ff"] + dU0, self.u_lower, self.u_upper)  # clip trims solver tolerance only
            if observer is not None:
                observer.applied(u - self.u_ff[t])
            return u

        res = run_closed_loop(
            lambda policy: plant.simulate(X0, policy, T, noise=noise),
            mpc,
            problem,
            to_input,
            on_failure=self.on_solver_failure,
        )
        Rf = self.r[: T + 1]
        flights = [Flight(X=res.X[r], U=res.U[r], R=Rf, E=res.X[r] - Rf, dU=res.U[r] - self.u_ff[:T]) for r in range(R)]
        return ClosedLoopBatch(
            flights=flights, statuses=res.statuses, solve_time_s=res.solve_time_s, failures=res.failures
        )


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


# -- the kind: config section, validation, task ---------------------------------------------------------


class WindConfig(Strict):
    """Wind force ``mean + amplitude ⊙ sin(2π f t + phase)`` in N, each a list of 3 (x, y, z)."""

    mean_n: list[float]
    amplitude_n: list[float]
    frequency_hz: list[float]
    phase_rad: list[float]


#: the defaults of the config sections are the physics' and the geometry's own (one place for each value)
_PHYSICS = QuadrotorParams()
_GEOMETRY = ReferenceSpec()


class ReferenceConfig(Strict):
    """Arc, S-descent and figure-8 (lengths in m, angles in rad, durations in s); defaults: :class:`ReferenceSpec`."""

    arc_radius_m: Annotated[float, Field(gt=0)] = _GEOMETRY.arc_radius_m
    arc_angle_rad: Annotated[float, Field(gt=0)] = float(_GEOMETRY.arc_angle_rad)
    descent_depth_m: Annotated[float, Field(ge=0)] = _GEOMETRY.descent_depth_m
    descent_sway_m: Annotated[float, Field(ge=0)] = _GEOMETRY.descent_sway_m
    descent_advance_m: float = _GEOMETRY.descent_advance_m
    eight_x_m: Annotated[float, Field(gt=0)] = _GEOMETRY.eight_x_m
    eight_y_m: Annotated[float, Field(gt=0)] = _GEOMETRY.eight_y_m
    durations_s: list[Annotated[float, Field(gt=0)]] = list(_GEOMETRY.durations_s)

    def spec(self) -> ReferenceSpec:
        return ReferenceSpec(**{**self.model_dump(), "durations_s": tuple(self.durations_s)})


class PriorConfig(Strict):
    """What the controller is told about the plant (drag is assumed 0); defaults: the plant's own values."""

    mass_kg: Annotated[float, Field(gt=0)] | None = None
    gravity_m_s2: Annotated[float, Field(gt=0)] | None = None
    attitude_lag_s: Annotated[float, Field(gt=0)] | None = None


class QuadrotorSystemConfig(Strict):
    """The wind-disturbed quadrotor of the paper's section V (SI units).

    The plant's constants (mass, gravity, drag, lag) are the simulator's alone; ``prior`` is what the
    controller is told (a value it leaves out is the plant's: the controller then knows it exactly).
    """

    kind: Literal["quadrotor"]
    mass_kg: Annotated[float, Field(gt=0)] = _PHYSICS.mass_kg
    gravity_m_s2: Annotated[float, Field(gt=0)] = _PHYSICS.gravity_m_s2
    drag_linear_n_s_m: Annotated[float, Field(ge=0)] = _PHYSICS.drag_linear_n_s_m
    drag_quadratic_n_s2_m2: Annotated[float, Field(ge=0)] = _PHYSICS.drag_quadratic_n_s2_m2
    attitude_lag_s: Annotated[float, Field(gt=0)] = _PHYSICS.attitude_lag_s
    dt_s: Annotated[float, Field(gt=0)] = _PHYSICS.dt_s
    rk4_substeps: Annotated[int, Field(ge=1)] = _PHYSICS.substeps
    measurement_noise_std: Annotated[float, Field(ge=0)] = 0.0
    tilt_max_rad: Annotated[float, Field(gt=0, lt=1.5)] = 0.5
    thrust_bounds_weight: list[Annotated[float, Field(ge=0)]] = [0.3, 2.0]
    initial_position_std_m: Annotated[float, Field(ge=0)] = 0.1
    initial_velocity_std_m_s: Annotated[float, Field(ge=0)] = 0.05
    prior: PriorConfig = PriorConfig()
    wind: WindConfig
    reference: ReferenceConfig = ReferenceConfig()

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


class QuadrotorKind(SystemKind):
    """``kind: quadrotor``: wind-disturbed tracking in error coordinates; no truth in the model class."""

    name = "quadrotor"
    config_model = QuadrotorSystemConfig
    tracks_reference = True
    deployment_metric = False
    has_conditions = True

    def dims(self, system) -> tuple[int, int, int]:
        return len(STATE_NAMES), len(INPUT_NAMES), len(_PARAMETERS)

    def input_bounds(self, system: QuadrotorSystemConfig) -> tuple[np.ndarray, np.ndarray]:
        """±tilt_max_rad, and the thrust in units of the prior's weight (the actuator's rating: known to the controller)."""
        weight = system.controller_prior.weight_n
        lo, hi = system.thrust_bounds_weight
        return (
            np.array([-system.tilt_max_rad, -system.tilt_max_rad, lo * weight]),
            np.array([system.tilt_max_rad, system.tilt_max_rad, hi * weight]),
        )

    def has_prior(self, system) -> bool:
        return True

    def prior(self, system: QuadrotorSystemConfig, source: str):
        return system.theta_nominal, quadrotor_error_model()

    def check(self, cfg, source: str) -> None:
        s = cfg.system
        for name in ("mean_n", "amplitude_n", "frequency_hz", "phase_rad"):
            value = getattr(s.wind, name)
            if len(value) != 3:
                raise config_error(source, f"system.wind.{name}", value, "a list of 3 numbers (x, y, z)")
        if len(s.reference.durations_s) != 3:
            raise config_error(
                source, "system.reference.durations_s", s.reference.durations_s, "3 durations (arc, descent, figure-8)"
            )
        if len(s.thrust_bounds_weight) != 2 or s.thrust_bounds_weight[0] >= s.thrust_bounds_weight[1]:
            raise config_error(
                source, "system.thrust_bounds_weight", s.thrust_bounds_weight, "[lower, upper] with lower < upper"
            )
        if cfg.data.horizon > s.flight_steps:
            raise config_error(
                source,
                "data.horizon",
                cfg.data.horizon,
                f"at most the flight's {s.flight_steps} steps (sum of system.reference.durations_s / system.dt_s)",
            )
        if cfg.evaluate.closed_loop.horizon >= cfg.data.horizon:
            raise config_error(
                source,
                "evaluate.closed_loop.horizon",
                cfg.evaluate.closed_loop.horizon,
                f"an MPC horizon shorter than the flight (data.horizon = {cfg.data.horizon})",
            )
        self._check_reference_is_flyable(cfg, source)

    def _check_reference_is_flyable(self, cfg, source: str) -> None:
        """The prior's feedforward of each phase within the tilt and thrust bounds (else the QP is infeasible).

        The feedforward is the controller's (the prior's mass and lag): a reference the controller would
        ask the bounds to exceed is a config error, named by its phase.
        """
        s = cfg.system
        ref = build_reference(s.reference.spec(), s.dt_s, cfg.data.horizon + 1)
        command = s.controller_prior.feedforward(ref.acceleration).command
        lo, hi = self.input_bounds(s)
        for k, phase in enumerate(PHASE_NAMES):
            in_phase = ref.phase == k
            if not in_phase.any():
                continue
            tilt = float(np.abs(command[in_phase, :2]).max())  # the lag-inverting commands lead the attitude a little
            if tilt > s.tilt_max_rad:
                raise config_error(
                    source,
                    "system.reference",
                    f"the {phase} (phase {k + 1}) needs a tilt of {tilt:.3f} rad",
                    f"a geometry and timing within system.tilt_max_rad = {s.tilt_max_rad} "
                    f"(lengthen system.reference.durations_s[{k}], or raise the bound)",
                )
            thrust = command[in_phase, 2]
            if thrust.min() < lo[2] or thrust.max() > hi[2]:
                raise config_error(
                    source,
                    "system.thrust_bounds_weight",
                    s.thrust_bounds_weight,
                    f"bounds containing the thrust [{thrust.min():.2f}, {thrust.max():.2f}] N the {phase} "
                    f"(phase {k + 1}) needs, in units of the prior's weight {s.controller_prior.weight_n:.3g} N"
                    " (otherwise the QP is infeasible from the start)",
                )

    def report_facts(self, system: QuadrotorSystemConfig) -> ReportFacts:
        """The RMSE is the headline and the physics prior (at each treatment) the reference; the wind enters the
        velocity rows; the prior is the hover model of the controller's mass, gravity and lag, against the plant's."""
        n = len(STATE_NAMES)
        names = quadrotor_error_model().names
        same = system.prior_is_the_plant
        return ReportFacts(
            layout="tracking",
            headline_metric="rmse",
            headline_symbol="RMSE",
            gap_reference="nominal",
            summary_reference="nominal+preview",
            candidate_rivals=("tpc", "iter-ls", "nominal"),
            preview_rows="its wind rows (the velocities)",
            preview_note=f", moved into the feedforward tilt and thrust; **+preview (all rows)** (`+preview-full`) "
            f"with all {n} rows of W̄",
            observer_note=", with the same feedforward correction",
            prior="the hover linearization of the drag-free plant with the prior's mass, gravity and attitude lag "
            f"(the exact zero-order hold exp(−dt/τ) of the lag; {_prior_text(system)}). No identified θ uses it; "
            "every controller's feedforward, reference attitudes and preview conversion, and the data policy, come "
            "from the same prior (only the simulator has the plant's values).",
            prior_summary="uses the plant's physics (mass, gravity, attitude lag: the prior is the plant's)"
            if same
            else f"is the prior's hover model ({_prior_text(system)})",
            model_note="The error model is e⁺ = A(θ)e + B(θ)δu + d_t(θ) with the reference propagation term "
            "d_t(θ) = A(θ)r_t + B(θ)ū_t − r_{t+1} (`docs/design.md` §4, item 5): least squares, the surrogates and "
            "their gradients, DiffCtrl and the MPC all carry it. The feedforward tilt commands invert the attitude "
            f"lag of the prior, so d_t(θ_nominal) is zero in the attitude rows{_lag_clause(system)}",
            tracking=TrackingFacts(
                state_names=STATE_NAMES,
                wind_rows=WIND_ROWS,
                attitude_rows=(STATE_NAMES.index("roll"), STATE_NAMES.index("pitch")),
                parameter_names=names,
                theta_nominal=tuple(float(v) for v in system.theta_nominal),
                lag_parameters=(names.index("roll_lag"), names.index("pitch_lag")),
                gain_parameters=(names.index("roll_gain"), names.index("pitch_gain")),
                effort_units="rad², rad², N²",
                dt_s=system.dt_s,
                unmodelled="the wind, the drag and the tilt nonlinearity the hover model leaves out",
                prior_mismatch="" if same else "the prior's own mass and lag are not the plant's",
                residual_note="With the reference propagation term the attitude rows carry nothing (no wind acts on "
                "the attitude lag), so +preview and +preview (all rows) differ only by the position rows.",
            ),
        )

    def build_task(self, cfg, theta_tpc: np.ndarray | None = None) -> QuadrotorTracking:
        s = cfg.system
        params = QuadrotorParams(
            mass_kg=s.mass_kg,
            gravity_m_s2=s.gravity_m_s2,
            drag_linear_n_s_m=s.drag_linear_n_s_m,
            drag_quadratic_n_s2_m2=s.drag_quadratic_n_s2_m2,
            attitude_lag_s=s.attitude_lag_s,
            dt_s=s.dt_s,
            substeps=s.rk4_substeps,
        )
        wind = Wind(
            *(np.array(getattr(s.wind, k), dtype=float) for k in ("mean_n", "amplitude_n", "frequency_hz", "phase_rad"))
        )
        plant = QuadrotorPlant(params=params, wind=wind, measurement_noise_std=s.measurement_noise_std)
        prior = s.controller_prior
        N = cfg.evaluate.closed_loop.horizon
        reference = build_reference(s.reference.spec(), s.dt_s, cfg.data.horizon + N + 1)
        plain = quadrotor_error_model()  # A(θ), B(θ) without the reference's term: the weights' model
        lo, hi = cfg.input_bounds()
        initial_std = np.array([s.initial_position_std_m] * 3 + [s.initial_velocity_std_m_s] * 3 + [0.0, 0.0])
        return QuadrotorTracking(
            plant=plant,
            prior=prior,
            reference=reference,
            cost=task_cost(cfg, plain.matrices(s.theta_nominal), plain, theta_tpc),
            horizon=cfg.data.horizon,
            mpc_horizon=N,
            u_lower=lo,
            u_upper=hi,
            excitation_std=excitation_std(cfg, len(INPUT_NAMES)),
            initial_std=initial_std,
            fast_path=cfg.evaluate.closed_loop.fast_path,
            exact_active_set=cfg.evaluate.closed_loop.exact_active_set,
            dob_window=cfg.evaluate.dob_window,
            on_solver_failure=cfg.evaluate.closed_loop.on_solver_failure,
        )


def _prior_text(system: QuadrotorSystemConfig) -> str:
    """'the prior: mass 0.9 kg (the plant's 1.0 kg, −10%), ...': what the controller is told, against the plant."""
    parts = []
    for quantity, prior, plant in system.prior_against_plant():
        if prior == plant:
            parts.append(f"{quantity} {prior:g}, the plant's")
        elif prior == 0:
            parts.append(f"{quantity} assumed 0, the plant's {plant:g}")
        elif plant != 0:
            parts.append(f"{quantity} {prior:g} against the plant's {plant:g} ({prior / plant - 1:+.0%})")
        else:
            parts.append(f"{quantity} {prior:g} against the plant's {plant:g}")
    return "the prior: " + "; ".join(parts)


def _lag_clause(system: QuadrotorSystemConfig) -> str:
    """'.' where the prior's lag is the plant's; else what the difference does to the data."""
    if system.prior_is_the_plant:
        return "."
    return (
        f"; the plant's lag is {system.attitude_lag_s:g} s, not the prior's {system.controller_prior.attitude_lag_s:g} "
        "s, so its attitude does not follow the commanded reference exactly, and the data show it."
    )


QUADROTOR = QuadrotorKind()
