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

import numpy as np

from ..lq import QuadraticCost, lqr_gain
from ..reference_propagation import ReferencePropagation, propagation_term
from ..report_facts import ReportFacts
from ..schema import config_error
from .base import AffineParametricModel, ClosedLoopBatch, Flight, SystemKind, task_cost
from .linear import excitation_std
from .quadrotor_config import PriorConfig, QuadrotorSystemConfig, ReferenceConfig, WindConfig
from .quadrotor_physics import (
    INPUT_NAMES,
    N_PARAMETERS,
    STATE_NAMES,
    WIND_ROWS,
    QuadrotorParams,
    QuadrotorPlant,
    QuadrotorPrior,
    Wind,
    WindCondition,
    nominal_theta,
    quadrotor_error_model,
)
from .quadrotor_report import quadrotor_report_facts
from .references import (
    PHASE_NAMES,
    Reference,
    build_reference,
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


# -- the kind: validation, task (its config section: :mod:`.quadrotor_config`) ----------------------------


class QuadrotorKind(SystemKind):
    """``kind: quadrotor``: wind-disturbed tracking in error coordinates; no truth in the model class."""

    name = "quadrotor"
    config_model = QuadrotorSystemConfig
    tracks_reference = True
    deployment_metric = False
    has_conditions = True

    def dims(self, system) -> tuple[int, int, int]:
        return len(STATE_NAMES), len(INPUT_NAMES), N_PARAMETERS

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
        """The RMSE is the headline and the physics prior (at each treatment) the reference
        (:func:`~spc_cli.systems.quadrotor_report.quadrotor_report_facts`)."""
        return quadrotor_report_facts(system)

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


QUADROTOR = QuadrotorKind()
