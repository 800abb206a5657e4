"""Gymnasium's environments as plants: ``system: {kind: gymnasium, env: "<id>"}`` (classic control, MuJoCo).

The plant is the environment's own dynamics, stepped from a state the pipeline sets (classic control: its
``unwrapped.state``; MuJoCo: ``set_state(qpos, qvel)``, the state is (qpos, qvel)), with the input clipped to the
action space's bounds (which are the task's input bounds) and optional Gaussian process noise added to the next
state. The task regulates the state to an equilibrium (x*, u*), in deviation coordinates x − x*, u − u*.

The model is x⁺ = A(θ) x + B(θ) u (paper eq. (1) without the disturbance's own model): every entry of A and B
(``structure: full``), or only those nonzero in the linearization (``structure: linearization``). The prior
θ_nominal is a central-difference linearization of the environment at the equilibrium,

    A_ij ≈ (f(x* + h e_j, u*) − f(x* − h e_j, u*))_i / (2h),   B likewise in u,

with its error estimated from the step-2h linearization (Richardson: the error of step h is about a third of
their difference, for a smooth f). ``prior_error`` perturbs it relatively, seeded, for studies of a poor prior.
The truth is not in the model class (the environment is nonlinear), so there is no oracle; V (eq. (3)) is flown
on the environment, and there is no ceiling (it needs V's exact gradient through the plant).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from ..errors import ConfigError
from ..report_facts import ReportFacts
from ..schema import Strict, config_error
from .base import AffineParametricModel, SystemKind, task_cost
from .linear import LinearBenchmark, full_linear_model, regulation_task
from .plugin import PluginPlant

__all__ = [
    "EquilibriumConfig",
    "GymnasiumSystemConfig",
    "EnvironmentDynamics",
    "Linearization",
    "MujocoBatchStep",
    "batch_step",
    "central_difference_jacobians",
    "environment",
    "read_state",
    "write_state",
    "GymnasiumKind",
    "GYMNASIUM",
    "KNOWN_EQUILIBRIA",
]

#: the documented upright or rest state and input of environments whose equilibrium the kind knows
KNOWN_EQUILIBRIA: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "Pendulum-v1": ((0.0, 0.0), (0.0,)),  # θ = 0 is upright
    # the pole's capsule leans 0.001 over its 0.6 length (its fromto in the environment's XML): upright at rest is the
    # hinge angle that puts it over the hinge, not qpos = 0 (from which one step moves the pole by 2e-3 rad/s)
    "InvertedPendulum-v5": ((0.0, -math.atan2(0.001, 0.6), 0.0, 0.0), (0.0,)),
}

#: an entry of the linearization whose magnitude is at most this times its largest is structurally zero (the
#: central difference of an entry f does not depend on leaves rounding of about 1e-16 · |f| / h)
STRUCTURAL_ZERO = 1e-8

#: one step of the equilibrium moves its state by at most this (relative to 1 + |x*|)
EQUILIBRIUM_TOLERANCE = 1e-8


class EquilibriumConfig(Strict):
    """The state and input the task regulates to: x* (n,) and u* (m,) in the environment's coordinates."""

    state: list[float]
    """x*: the environment's state at the equilibrium (classic control: its ``state``; MuJoCo: (qpos, qvel))."""
    input: list[float]
    """u*: the input that holds it there, within the action space."""


class GymnasiumSystemConfig(Strict):
    """A Gymnasium environment as the plant, regulated to an equilibrium by a linear model (optional extra ``gym``)."""

    kind: Literal["gymnasium"]
    """Selects this system kind: ``gymnasium``, an environment of Gymnasium (classic control or MuJoCo) as the plant."""
    env: Annotated[str, Field(min_length=1)]
    """The environment's id, as ``gymnasium.make`` takes it (``Pendulum-v1``, ``InvertedPendulum-v5``, or an
    environment of your own as ``module:id``, the module imported first to register it). Its action space must be a
    continuous ``Box`` (unbounded: no input bounds) and its state settable."""
    make_kwargs: dict[str, Any] = {}
    """Keyword arguments of ``gymnasium.make`` (e.g. ``{g: 9.81}`` for ``Pendulum-v1``); default none."""
    equilibrium: EquilibriumConfig | None = None
    """The state and input regulated to; default the environment's documented upright or rest state where the
    kind knows it (``Pendulum-v1``, ``InvertedPendulum-v5``), else required."""
    initial_std: Annotated[float, Field(gt=0)] | list[Annotated[float, Field(gt=0)]] = 0.1
    """Standard deviation of the Gaussian initial state around the equilibrium: one number for every component, or
    one per state (data flights, deployment scenarios of V, closed-loop runs)."""
    process_noise_std: Annotated[float, Field(ge=0)] = 0.0
    """Standard deviation of the Gaussian noise added to every component of the next state, each step; 0: none."""
    structure: Literal["full", "linearization"] = "full"
    """The model's parameters: ``full``, every entry of A and B; ``linearization``, only the entries nonzero in the
    environment's linearization at the equilibrium (the others are held at zero)."""
    linearization_step: Annotated[float, Field(gt=0)] = 1e-5
    """h of the central differences of the prior's linearization (in the state's and input's own units)."""
    prior_error: Annotated[float, Field(ge=0)] = 0.0
    """Relative error put on the prior: each parameter of θ_nominal times (1 + prior_error · ε), ε standard normal
    drawn from ``prior_seed``; 0: the linearization itself."""
    prior_seed: Annotated[int, Field(ge=0)] = 0
    """Seed of the prior's perturbation ε."""


def central_difference_jacobians(step_fn, x_star: np.ndarray, u_star: np.ndarray, h: float):
    """∂f/∂x (n, n) and ∂f/∂u (n, m) of ``step_fn(x (n,), u (m,)) -> x⁺ (n,)`` at (x*, u*), by central differences
    of step ``h`` in every coordinate (error O(h²) for a smooth f, plus rounding of about 1e-16 · |f| / h)."""
    n, m = x_star.size, u_star.size
    A, B = np.empty((n, n)), np.empty((n, m))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        A[:, j] = (step_fn(x_star + e, u_star) - step_fn(x_star - e, u_star)) / (2.0 * h)
    for j in range(m):
        e = np.zeros(m)
        e[j] = h
        B[:, j] = (step_fn(x_star, u_star + e) - step_fn(x_star, u_star - e)) / (2.0 * h)
    return A, B


@dataclass(frozen=True)
class Linearization:
    """The environment's linearization at its equilibrium: A (n, n), B (n, m) of step h, and its error estimate
    (the largest entry of |J_h − J_2h| / 3, J = [A B]: Richardson's estimate of J_h's error for a smooth f)."""

    A: np.ndarray
    B: np.ndarray
    step: float
    error_estimate: float


class MujocoBatchStep:
    """One step of every row at once by MuJoCo's own batched simulator, ``mujoco.rollout`` (C, one call per time step).

    ``__call__(X (N, nq + nv), U (N, m)) -> (N, nq + nv)``: each row's (qpos, qvel) and control, ``frame_skip``
    physics steps on, as the environment's ``step`` does them (``do_simulation``: ctrl = u, then ``mj_step``
    ``frame_skip`` times). Each row starts from a zero constraint warm start, so no row depends on the rows simulated
    before it (the environment's ``step`` carries the warm start over from the previous row, which changes a step only
    where a constraint, a joint limit or a contact, is active). :func:`batch_step` uses it only where it reproduces the
    environment's step bit for bit on probe states.
    """

    def __init__(self, unwrapped):
        import mujoco
        from mujoco import rollout

        self._rollout = rollout.rollout
        self.model = unwrapped.model
        self.data = mujoco.MjData(self.model)
        self.frame_skip = int(unwrapped.frame_skip)
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.template = np.empty(mujoco.mj_stateSize(self.model, full))
        mujoco.mj_getState(self.model, unwrapped.data, self.template, full)
        # the full physics state is its components in the order of their bits: time, qpos, qvel, ...
        start = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_TIME)
        self.columns = slice(start, start + self.model.nq + self.model.nv)

    def __call__(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        initial = np.tile(self.template, (X.shape[0], 1))
        initial[:, self.columns] = X
        control = np.repeat(U[:, None, :], self.frame_skip, axis=1)
        warmstart = np.zeros((X.shape[0], self.model.nv))
        state, _ = self._rollout(self.model, self.data, initial, control, initial_warmstart=warmstart)
        return state[:, -1, self.columns].copy()


#: probe states of the batched step's check: the equilibrium moved by this times a standard normal, and inputs
#: moved likewise (one row's input beyond the action space, to check the clipping too)
BATCH_CHECK_SCALE = 1e-2


def batch_step(dynamics: EnvironmentDynamics) -> MujocoBatchStep | None:
    """The batched MuJoCo step of ``dynamics`` when it reproduces the environment's ``step`` bit for bit on probe
    states around the equilibrium (seeded), else None (the environment is stepped row by row)."""
    if dynamics.settable != "mujoco" or not hasattr(dynamics.unwrapped, "frame_skip"):
        return None
    batch = MujocoBatchStep(dynamics.unwrapped)
    rng = np.random.default_rng(0)
    X = dynamics.x_star + BATCH_CHECK_SCALE * rng.standard_normal((4, dynamics.state_dim))
    U = dynamics.u_star + BATCH_CHECK_SCALE * rng.standard_normal((4, dynamics.input_dim))
    U[-1] = dynamics.action_high + 1.0  # clipped
    expected = np.array([dynamics.env_step(x, u) for x, u in zip(X, U, strict=True)])
    got = batch(X, np.clip(U, dynamics.action_low, dynamics.action_high))
    return batch if np.array_equal(got, expected) else None


def _make_environment(system: GymnasiumSystemConfig, source: str):
    """``gymnasium.make(env, **make_kwargs)``, reset once; a one-line ConfigError naming ``system.env`` (or the
    extra to install) when it cannot be made."""
    try:
        import gymnasium
    except ImportError:
        raise ConfigError(
            f"{source}: system.kind: gymnasium needs the optional extra gym: pip install 'spc-cli[gym]'"
        ) from None
    try:
        env = gymnasium.make(system.env, **system.make_kwargs)
    except gymnasium.error.DependencyNotInstalled as exc:
        raise ConfigError(
            f"{source}: system.env: {system.env} needs a package that is not installed ({str(exc).splitlines()[0]}); "
            "install the optional extra gym: pip install 'spc-cli[gym]'"
        ) from None
    except gymnasium.error.Error as exc:
        raise config_error(source, "system.env", system.env, f"a registered Gymnasium id ({exc})") from None
    except ImportError as exc:  # the module of a "module:id" that registers it cannot be imported
        raise config_error(
            source, "system.env", system.env, f"a registered id, or module:id with an importable module ({exc})"
        ) from None
    except TypeError as exc:
        raise config_error(
            source, "system.make_kwargs", system.make_kwargs, f"arguments {system.env} takes ({exc})"
        ) from None
    env.reset(seed=0)
    return env


class EnvironmentDynamics:
    """The environment as the plugin protocol of :mod:`spc_cli.systems.plugin`, in deviation coordinates.

    ``step(x (N, n), u (N, m), t, noise (N, n))`` sets each row's state x* + x, steps the environment with
    u* + u clipped to the action space, reads the next state and returns it minus x*, plus
    ``process_noise_std · noise``. The environment's own termination and reward are ignored: the pipeline sets
    the state of every step. A MuJoCo environment whose step :func:`batch_step` reproduces is stepped every row at
    once (:class:`MujocoBatchStep`, ``mujoco.rollout``); any other row by row.
    """

    def __init__(self, system: GymnasiumSystemConfig, source: str = "<config>"):
        env = _make_environment(system, source)  # first: the one-line error of a missing extra
        import gymnasium.spaces

        space = env.action_space
        if not isinstance(space, gymnasium.spaces.Box) or not np.issubdtype(space.dtype, np.floating):
            raise config_error(
                source, "system.env", system.env, f"an environment with a continuous Box action space (it has {space})"
            )
        self.source = source
        self.system = system
        self.unwrapped = env.unwrapped
        settable = _settable_state(self.unwrapped)
        if settable is None:
            raise config_error(
                source,
                "system.env",
                system.env,
                "an environment whose state can be set (classic control's `state`, or MuJoCo's set_state)",
            )
        self.settable: str = settable
        self.action_low = np.asarray(space.low, dtype=float).ravel()
        self.action_high = np.asarray(space.high, dtype=float).ravel()
        self.state_dim = self._read_state().size
        self.input_dim = self.action_low.size
        self.x_star, self.u_star = self._equilibrium()
        self.batch: MujocoBatchStep | None = batch_step(self)

    # -- the environment's state ---------------------------------------------------------------------------

    def _read_state(self) -> np.ndarray:
        return read_state(self.unwrapped, self.settable)

    def _write_state(self, x: np.ndarray) -> None:
        write_state(self.unwrapped, self.settable, x)

    def env_step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step of the environment from state x (n,) with input u (m,), both in its own coordinates; the input
        is clipped to the action space first."""
        self._write_state(x)
        self.unwrapped.step(np.clip(u, self.action_low, self.action_high))
        return self._read_state()

    def _equilibrium(self) -> tuple[np.ndarray, np.ndarray]:
        system, source = self.system, self.source
        if system.equilibrium is None:
            if system.env not in KNOWN_EQUILIBRIA:
                raise ConfigError(
                    f"{source}: system.equilibrium: required field is missing (the kind knows the equilibrium of "
                    f"{', '.join(KNOWN_EQUILIBRIA)} only; give {{state: [...], input: [...]}})"
                )
            x_star, u_star = (np.array(v, dtype=float) for v in KNOWN_EQUILIBRIA[system.env])
        else:
            x_star = np.array(system.equilibrium.state, dtype=float)
            u_star = np.array(system.equilibrium.input, dtype=float)
        for field, value, size in (("state", x_star, self.state_dim), ("input", u_star, self.input_dim)):
            if value.shape != (size,):
                raise config_error(
                    source, f"system.equilibrium.{field}", value.tolist(), f"a list of length {size} for {system.env}"
                )
        if np.any(u_star < self.action_low) or np.any(u_star > self.action_high):
            raise config_error(source, "system.equilibrium.input", u_star.tolist(), "an input within the action space")
        moved = float(np.max(np.abs(self.env_step(x_star, u_star) - x_star)))
        if moved > EQUILIBRIUM_TOLERANCE * (1.0 + float(np.max(np.abs(x_star)))):
            raise config_error(
                source,
                "system.equilibrium",
                {"state": x_star.tolist(), "input": u_star.tolist()},
                f"a rest point of {system.env} (one step from it moves the state by {moved:.3g})",
            )
        return x_star, u_star

    # -- the plugin protocol -------------------------------------------------------------------------------

    @property
    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The action space's bounds in deviation coordinates (lower (m,), upper (m,))."""
        return self.action_low - self.u_star, self.action_high - self.u_star

    @cached_property
    def linearization(self) -> Linearization:
        """The central-difference linearization at (x*, u*) with its error estimate (:class:`Linearization`)."""
        h = self.system.linearization_step
        A, B = central_difference_jacobians(self.env_step, self.x_star, self.u_star, h)
        A2, B2 = central_difference_jacobians(self.env_step, self.x_star, self.u_star, 2.0 * h)
        error = float(np.max(np.abs(np.hstack([A - A2, B - B2])))) / 3.0
        return Linearization(A=A, B=B, step=h, error_estimate=error)

    @cached_property
    def model(self) -> AffineParametricModel:
        """x⁺ = A(θ) x + B(θ) u: every entry (``full``) or the linearization's nonzero entries (``linearization``)."""
        n, m = self.state_dim, self.input_dim
        full = full_linear_model(n, m)
        if self.system.structure == "full":
            return full
        J = np.concatenate([self.linearization.A.ravel(), self.linearization.B.ravel()])
        keep = np.flatnonzero(np.abs(J) > STRUCTURAL_ZERO * float(np.max(np.abs(J))))
        return AffineParametricModel(
            A_const=full.A_const,
            B_const=full.B_const,
            A_basis=full.A_basis[keep],
            B_basis=full.B_basis[keep],
            names=tuple(full.names[k] for k in keep),
        )

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.model.names

    @cached_property
    def linearization_theta(self) -> np.ndarray:
        """θ of the linearization itself (p,): its entries the model's parameters select."""
        J = np.concatenate([self.linearization.A.ravel(), self.linearization.B.ravel()])
        basis = np.concatenate(
            [self.model.A_basis.reshape(self.model.n_params, -1), self.model.B_basis.reshape(self.model.n_params, -1)],
            axis=1,
        )
        return basis @ J

    @cached_property
    def nominal_theta(self) -> np.ndarray:
        """θ_nominal (p,): the linearization, times (1 + prior_error · ε) with ε ~ N(0, 1) from ``prior_seed``."""
        theta = self.linearization_theta
        eps = np.random.default_rng(self.system.prior_seed).standard_normal(theta.size)
        return theta * (1.0 + self.system.prior_error * eps)

    def matrices(self, theta: np.ndarray):
        return self.model.matrices(theta)

    def derivatives(self, theta: np.ndarray):
        return self.model.A_basis, self.model.B_basis

    def sample_initial_states(self, rng: np.random.Generator, count: int) -> np.ndarray:
        std = np.broadcast_to(np.asarray(self.system.initial_std, dtype=float), (self.state_dim,))
        return rng.standard_normal((count, self.state_dim)) * std

    def step(self, x: np.ndarray, u: np.ndarray, t: int, noise: np.ndarray) -> np.ndarray:
        if self.batch is not None:
            clipped = np.clip(self.u_star + u, self.action_low, self.action_high)
            x_next = self.batch(self.x_star + x, clipped) - self.x_star
        else:
            x_next = np.empty_like(x)
            for row in range(x.shape[0]):
                x_next[row] = self.env_step(self.x_star + x[row], self.u_star + u[row]) - self.x_star
        return x_next + self.system.process_noise_std * noise


def read_state(unwrapped, settable: str) -> np.ndarray:
    """The environment's state (n,): MuJoCo's (qpos, qvel) where ``settable`` is ``mujoco``, else its ``state``."""
    if settable == "mujoco":
        return np.concatenate([unwrapped.data.qpos, unwrapped.data.qvel]).astype(float)
    return np.asarray(unwrapped.state, dtype=float).ravel().copy()


def write_state(unwrapped, settable: str, x: np.ndarray) -> None:
    """Set the environment's state to x (n,), as :func:`read_state` reads it."""
    if settable == "mujoco":
        nq = unwrapped.model.nq
        unwrapped.set_state(x[:nq].copy(), x[nq:].copy())
    else:
        unwrapped.state = np.array(x, dtype=float)


def _settable_state(unwrapped) -> str | None:
    """How the environment's state is set: ``mujoco`` (set_state(qpos, qvel)), ``classic`` (its ``state``
    array), or None."""
    if callable(getattr(unwrapped, "set_state", None)) and hasattr(unwrapped, "data"):
        return "mujoco"
    state = getattr(unwrapped, "state", None)
    if state is not None and np.asarray(state).dtype.kind == "f" and np.asarray(state).ndim == 1:
        return "classic"
    return None


_ENVIRONMENTS: dict[str, EnvironmentDynamics] = {}


def environment(system: GymnasiumSystemConfig, source: str = "<config>") -> EnvironmentDynamics:
    """The environment of ``system``, made once per distinct section in a process."""
    key = json.dumps(system.model_dump(mode="json"), sort_keys=True)
    if key not in _ENVIRONMENTS:
        _ENVIRONMENTS[key] = EnvironmentDynamics(system, source)
    return _ENVIRONMENTS[key]


class GymnasiumKind(SystemKind):
    """``kind: gymnasium``: an environment of Gymnasium regulated to an equilibrium (V flown on the environment)."""

    name = "gymnasium"
    config_model = GymnasiumSystemConfig

    def load(self, system, source: str) -> None:
        environment(system, source)  # the one-line errors of a bad env, equilibrium or action space, first

    def dims(self, system) -> tuple[int, int, int]:
        env = environment(system)
        return env.state_dim, env.input_dim, env.model.n_params

    def input_bounds(self, system):
        return environment(system).input_bounds

    def has_prior(self, system) -> bool:
        return True

    def prior(self, system, source: str):
        env = environment(system, source)
        return env.nominal_theta.copy(), env.model

    def report_facts(self, system) -> ReportFacts:
        """A regulation task flown on the environment; the prior is its linearization, stated with its step and
        its estimated error."""
        env = environment(system)
        lin = env.linearization
        perturbed = (
            f", each parameter then perturbed by a relative error of {system.prior_error:g} (seed {system.prior_seed})"
            if system.prior_error > 0
            else ""
        )
        structure = (
            "every entry of A and B"
            if system.structure == "full"
            else "the entries of A and B that are nonzero in the linearization"
        )
        clipped = (
            f"inputs are clipped to the action space [{env.action_low.tolist()}, {env.action_high.tolist()}]"
            if np.isfinite(np.concatenate([env.action_low, env.action_high])).any()
            else "the action space is unbounded (no input is clipped)"
        )
        return ReportFacts(
            summary_reference="nominal",
            model_note=f"The model is x⁺ = A(θ) x + B(θ) u in deviation coordinates around the equilibrium "
            f"x* = {np.round(env.x_star, 6).tolist()}, u* = {np.round(env.u_star, 6).tolist()}, with {structure} "
            f"({env.model.n_params} parameters); {clipped}. {system.env} is nonlinear, so no θ is its "
            "truth (no oracle), and there is no ceiling argmin_Θ V: it needs V's exact gradient through the plant, "
            "and the environment gives its steps, not their derivatives.",
            prior=f"the central-difference linearization of {system.env} at its equilibrium (step h = {lin.step:g}; "
            f"estimated error {lin.error_estimate:.2g} in its largest entry, from the step-2h linearization)"
            f"{perturbed}. It uses the environment's equations, which the identified methods are not given.",
        )

    def check(self, cfg, source: str) -> None:
        env = environment(cfg.system, source)
        std = cfg.system.initial_std
        if isinstance(std, list) and len(std) != env.state_dim:
            raise config_error(source, "system.initial_std", std, f"one number, or a list of n = {env.state_dim}")

    def build_task(self, cfg, theta_tpc: np.ndarray | None = None) -> LinearBenchmark:
        env = environment(cfg.system)
        nominal = env.nominal_theta
        return regulation_task(
            cfg,
            PluginPlant(env, env.input_bounds),
            task_cost(cfg, env.model.matrices(nominal), env.model, theta_tpc),
            model=env.model,
            policy_theta=nominal,
            truth=None,
            prior=nominal,
        )


GYMNASIUM = GymnasiumKind()
