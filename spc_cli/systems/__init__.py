"""Plants (true simulators), parametric prediction models, and the tasks that bind them to a config."""

from __future__ import annotations

import numpy as np

from ..lq import QuadraticCost
from .base import AffineParametricModel, Flight, Plant, Task
from .linear import AR1Disturbance, LinearBenchmark, LinearPlant, full_linear_model
from .quadrotor import QuadrotorParams, QuadrotorPlant, QuadrotorTracking, Wind, nominal_theta, quadrotor_error_model
from .references import ReferenceSpec, build_reference

__all__ = [
    "AffineParametricModel",
    "Flight",
    "Plant",
    "Task",
    "AR1Disturbance",
    "LinearPlant",
    "LinearBenchmark",
    "full_linear_model",
    "QuadrotorParams",
    "QuadrotorPlant",
    "QuadrotorTracking",
    "Wind",
    "build_task",
]


def _excitation(config, m: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(config.data.policy.excitation_std, dtype=float), (m,)).copy()


def build_task(config) -> Task:
    """The task an (already validated) :class:`~spc_cli.config.ExperimentConfig` describes."""
    s = config.system
    if s.kind == "linear":
        A, B = config.true_matrices()
        d = s.disturbance
        plant = LinearPlant(
            A=A,
            B=B,
            disturbance=AR1Disturbance(mean=np.array(d.mean, dtype=float), std=d.std, correlation=d.correlation),
            x0_std=s.x0_std,
            actuator_lag=s.actuator_lag,
        )
        return _regulation_task(config, plant, QuadraticCost(*config.weights(A, B)))
    if s.kind == "python":
        return _plugin_task(config)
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
    N = config.evaluate.closed_loop.horizon
    spec = ReferenceSpec(**{**s.reference.model_dump(), "durations_s": tuple(s.reference.durations_s)})
    reference = build_reference(spec, s.dt_s, config.data.horizon + N + 1)
    A_nom, B_nom = quadrotor_error_model().matrices(nominal_theta(s.mass_kg, s.attitude_lag_s, s.dt_s, s.gravity_m_s2))
    lo, hi = config.input_bounds()
    initial_std = np.array([s.initial_position_std_m] * 3 + [s.initial_velocity_std_m_s] * 3 + [0.0, 0.0])
    return QuadrotorTracking(
        plant=plant,
        reference=reference,
        cost=QuadraticCost(*config.weights(A_nom, B_nom)),
        horizon=config.data.horizon,
        mpc_horizon=N,
        u_lower=lo,
        u_upper=hi,
        excitation_std=_excitation(config, 3),
        initial_std=initial_std,
        fast_path=config.evaluate.closed_loop.fast_path,
        exact_active_set=config.evaluate.closed_loop.exact_active_set,
        dob_window=config.evaluate.dob_window,
        on_solver_failure=config.evaluate.closed_loop.on_solver_failure,
    )


def _plugin_task(config) -> LinearBenchmark:
    """A user's system (``system.kind: python``) as a regulation task."""
    from .plugin import PluginPlant, affine_model, plugin_instance

    system = plugin_instance(config.system.target, config.system.params)
    model = affine_model(system)
    nominal = np.asarray(system.nominal_theta, dtype=float)
    truth = getattr(system, "theta_true", None)
    return _regulation_task(
        config,
        PluginPlant(system),
        QuadraticCost(*config.weights(*model.matrices(nominal))),
        model=model,
        policy_theta=nominal,
        truth=None if truth is None else np.asarray(truth, dtype=float),
        prior=nominal,
    )


def _regulation_task(config, plant, cost: QuadraticCost, **model_fields) -> LinearBenchmark:
    """The regulation task (linear benchmarks and plugins) with the config's data and evaluation settings."""
    cl = config.evaluate.closed_loop
    return LinearBenchmark(
        plant=plant,
        cost=cost,
        horizon=config.data.horizon,
        excitation_std=float(np.max(_excitation(config, plant.input_dim))),
        n_deploy=config.evaluate.n_deploy,
        mpc_horizon=cl.horizon,
        n_closed_loop=cl.n_runs,
        u_bounds=config.input_bounds(),
        fast_path=cl.fast_path,
        exact_active_set=cl.exact_active_set,
        dob_window=config.evaluate.dob_window,
        on_solver_failure=cl.on_solver_failure,
        **model_fields,
    )
