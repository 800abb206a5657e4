"""Bring your own system: load a user's plant and parametric model from ``package.module:ClassName``.

A plugin class is constructed as ``ClassName(**params)`` and provides:

=====================================  ==============================================================
``state_dim``, ``input_dim``           n and m (ints)
``parameter_names``                    p names of θ
``nominal_theta``                      (p,) prior θ (the data-collection LQR uses it)
``matrices(theta)``                    (A (n, n), B (n, m)) of the prediction model x⁺ = A x + B u
``derivatives(theta)``                 (dA (p, n, n), dB (p, n, m)): ∂A/∂θ_k, ∂B/∂θ_k
``sample_initial_states(rng, count)``  (count, n) initial states of the true plant
``step(x, u, t, noise)``               the true plant: x (N, n), u (N, m), step t, noise (N, n)
                                       standard normal drawn by the pipeline → x⁺ (N, n)
``input_bounds`` (optional)            (lower (m,), upper (m,)) or None
``theta_true`` (optional)              (p,) when the truth lies in the model class, else None
=====================================  ==============================================================

The target is imported from the config file's folder (a module beside the config), the working
directory, or the installed environment. The model
must be affine in θ (then the least squares of eq. (4) is linear and the
derivatives are constant); :func:`affine_model` checks it.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from ..errors import ConfigError, DataError
from ..mpc import active_divergence_bound, beyond_bound
from ..report_facts import ReportFacts
from ..schema import Strict, config_error
from .base import AffineParametricModel, Policy, SystemKind, task_cost
from .linear import LinearBenchmark, regulation_task

__all__ = [
    "load_plugin",
    "plugin_instance",
    "affine_model",
    "PluginPlant",
    "PythonSystemConfig",
    "PluginKind",
    "PLUGIN",
    "plugin_source_hash",
    "plugin_source_files",
    "source_files_hash",
]

_PLUGINS: dict[str, object] = {}


def plugin_instance(target: str, params: dict, source: str = "<config>"):
    """The plugin object of ``target`` constructed with ``params``, once per (target, params) in a process."""
    import json

    key = json.dumps([target, params], sort_keys=True, default=str)
    if key not in _PLUGINS:
        _PLUGINS[key] = load_plugin(target, params, source)
    return _PLUGINS[key]


REQUIRED = (
    "state_dim",
    "input_dim",
    "parameter_names",
    "nominal_theta",
    "matrices",
    "derivatives",
    "sample_initial_states",
    "step",
)


def load_plugin(target: str, params: dict, source: str = "<config>"):
    """Import ``package.module:ClassName`` and construct it with ``params``."""
    module_name, _, class_name = target.partition(":")
    if not module_name or not class_name:
        raise ConfigError(f"{source}: system.target: got {target!r}; expected 'package.module:ClassName'")
    # a module beside the config, then (like `python -m`) a package in the working directory, is importable
    beside = Path(source).resolve().parent if Path(source).is_file() else None
    for folder in (os.getcwd(), *([str(beside)] if beside is not None else [])):
        if folder not in sys.path:
            sys.path.insert(0, folder)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"{source}: system.target: cannot import module {module_name!r} ({exc})") from None
    except Exception as exc:  # the user's module itself failed: a syntax error, an exception at import
        raise ConfigError(
            f"{source}: system.target: importing module {module_name!r} raised {_described(exc)}"
        ) from None
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ConfigError(f"{source}: system.target: module {module_name!r} has no {class_name!r}")
    try:
        system = cls(**params)
    except TypeError as exc:
        raise ConfigError(f"{source}: system.params: {class_name}(**params) failed: {exc}") from None
    except Exception as exc:
        raise ConfigError(f"{source}: system.params: {class_name}(**params) raised {_described(exc)}") from None
    missing = [name for name in REQUIRED if not hasattr(system, name)]
    if missing:
        raise ConfigError(f"{source}: system.target: {target} lacks {', '.join(missing)} (see the plugin protocol)")
    return system


def _described(exc: BaseException) -> str:
    """``RuntimeError: boom`` (and the file and line of a syntax error), for a one-line error."""
    where = f" (line {exc.lineno} of {exc.filename})" if isinstance(exc, SyntaxError) and exc.lineno else ""
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}{where}".rstrip(": ")


def affine_model(system, source: str = "<config>", rng: np.random.Generator | None = None) -> AffineParametricModel:
    """The plugin's model as an :class:`AffineParametricModel`, after checking shapes and affinity in θ."""
    n, m = int(system.state_dim), int(system.input_dim)
    theta0 = np.asarray(system.nominal_theta, dtype=float)
    p = theta0.size
    names = tuple(str(x) for x in system.parameter_names)
    if len(names) != p:
        raise ConfigError(f"{source}: system.target: {len(names)} parameter_names for a nominal_theta of length {p}")
    try:
        A0, B0 = (np.asarray(M, dtype=float) for M in system.matrices(theta0))
        dA, dB = (np.asarray(M, dtype=float) for M in system.derivatives(theta0))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: system.target: matrices/derivatives must return numeric arrays ({exc})") from None
    except Exception as exc:
        raise ConfigError(f"{source}: system.target: matrices/derivatives raised {_described(exc)}") from None
    for label, arr, shape in (("A", A0, (n, n)), ("B", B0, (n, m)), ("dA", dA, (p, n, n)), ("dB", dB, (p, n, m))):
        if arr.shape != shape:
            raise ConfigError(f"{source}: system.target: {label} has shape {arr.shape}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{source}: system.target: {label} contains NaN or Inf")
    model = AffineParametricModel(
        A_const=A0 - np.tensordot(theta0, dA, axes=1),
        B_const=B0 - np.tensordot(theta0, dB, axes=1),
        A_basis=dA,
        B_basis=dB,
        names=names,
    )
    rng = rng or np.random.default_rng(0)
    probe = theta0 + (0.1 * np.abs(theta0) + 0.1) * rng.standard_normal(p)
    try:
        A1, B1 = (np.asarray(M, dtype=float) for M in system.matrices(probe))
    except Exception as exc:
        raise ConfigError(f"{source}: system.target: matrices(θ) raised {_described(exc)} at a probe θ") from None
    A2, B2 = model.matrices(probe)
    scale = 1.0 + max(np.abs(A1).max(), np.abs(B1).max())
    if max(np.abs(A1 - A2).max(), np.abs(B1 - B2).max()) > 1e-9 * scale:
        raise ConfigError(
            f"{source}: system.target: matrices(θ) is not affine in θ with the given derivatives "
            "(the pipeline's least squares needs A(θ), B(θ) affine in θ)"
        )
    return model


@dataclass
class PluginPlant:
    """Adapter giving a plugin's true plant the interface the regulation task uses.

    The pipeline draws the plant's noise as standard normal arrays (so runs are reproducible
    from the seed); the plugin's ``step`` decides what the noise does.

    A ``step`` that returns NaN or Inf from a finite state is a plugin error (DataError), except for a run
    already destabilized: inside evaluate's :func:`~spc_cli.mpc.watching_divergence`, a run whose state is not
    finite or left the bound is no longer stepped (its later states are NaN), so the plugin never sees it.

    ``input_bounds`` (lower (m,), upper (m,)), the plugin's own: an actuator saturates, so a policy's inputs are
    clipped to them before the plant receives them (data collection, on-policy flights, the closed loop), and
    the flights record the applied input. :meth:`apply_inputs` applies a plan as it is (V of eq. (3) scores the
    plan's own inputs).
    """

    system: Any
    input_bounds: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def state_dim(self) -> int:
        return int(self.system.state_dim)

    @property
    def input_dim(self) -> int:
        return int(self.system.input_dim)

    def _checked(self, name: str, value, shape: tuple[int, ...], where: Callable[[], str] | None = None) -> np.ndarray:
        """A plugin output as float64 of exactly ``shape``, finite; a DataError naming the method otherwise.

        Nothing is broadcast: a step() that returns (N, 1) for a 2-state system is an error, not x1 = x0.
        ``where()`` ends the message of a non-finite output (the step, what the input state was).
        """
        target = f"{type(self.system).__module__}:{type(self.system).__name__}.{name}"
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"plugin {target} returned {type(value).__name__}, not a numeric array") from None
        if arr.shape != shape:
            raise DataError(f"plugin {target} returned shape {arr.shape}; expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise DataError(f"plugin {target} returned NaN or Inf{where() if where is not None else ''}")
        return arr

    def _call(self, name: str, *args, where: str = ""):
        """The plugin's method ``name`` on ``args``; any exception it raises becomes a DataError naming it."""
        try:
            return getattr(self.system, name)(*args)
        except Exception as exc:
            target = f"{type(self.system).__module__}:{type(self.system).__name__}.{name}"
            raise DataError(f"plugin {target} raised {_described(exc)}{where}") from None

    def sample_initial_states(self, rng: np.random.Generator, count: int) -> np.ndarray:
        states = self._call("sample_initial_states", rng, count)
        return self._checked("sample_initial_states", states, (count, self.state_dim))

    def sample_disturbances(self, rng: np.random.Generator, count: int, horizon: int) -> np.ndarray:
        return rng.standard_normal((count, horizon, self.state_dim))

    def simulate(self, x0: np.ndarray, policy: Policy, disturbances: np.ndarray, clip: bool = True):
        N, T, n = disturbances.shape
        X = np.empty((N, T + 1, n))
        U = np.empty((N, T, self.input_dim))
        X[:, 0] = x0
        bound = active_divergence_bound()
        for t in range(T):
            U[:, t] = policy(t, X[:, t])
            if self.input_bounds is not None and clip:
                U[:, t] = np.clip(U[:, t], *self.input_bounds)  # the input the actuator delivers
            live = np.ones(N, dtype=bool) if bound is None else ~beyond_bound(X[:, t], bound)
            if live.all():
                X[:, t + 1] = self._step(t, X[:, t], U[:, t], disturbances[:, t], bound)
                continue
            # a destabilized run (its state left the bound) is stopped, not stepped: NaN from here on
            X[:, t + 1] = np.nan
            rows = np.flatnonzero(live)
            if rows.size:
                X[rows, t + 1] = self._step(t, X[rows, t], U[rows, t], disturbances[rows, t], bound)
        return X, U

    def _step(self, t: int, x: np.ndarray, u: np.ndarray, noise: np.ndarray, bound: float | None) -> np.ndarray:
        """The plugin's checked ``step`` of finite states x (R, n) (within ``bound`` when there is one)."""
        x_next = self._call("step", x, u, t, noise, where=f" at step {t}")

        def where() -> str:
            largest = float(np.max(np.abs(x), initial=0.0))
            if bound is None:
                return f" at step {t} (from finite states, largest |x| {largest:.3g})"
            return (
                f" at step {t} from finite states within the divergence bound (largest |x| {largest:.3g} <= "
                f"{bound:.3g}): a plugin error, not a destabilized plant"
            )

        return self._checked("step", x_next, x.shape, where)

    def apply_inputs(self, x0: np.ndarray, U: np.ndarray, disturbances: np.ndarray) -> np.ndarray:
        return self.simulate(x0, lambda t, _x: U[:, t], disturbances, clip=False)[0]


# -- the kind: config section, validation, task ---------------------------------------------------------


class PythonSystemConfig(Strict):
    """A user's system: ``target`` is ``package.module:ClassName``, constructed with ``params``
    (the protocol is in :mod:`spc_cli.systems.plugin`)."""

    kind: Literal["python"]
    """Selects this system kind: ``python``, a user's plant and affine model (the plugin protocol)."""
    target: Annotated[str, Field(pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")]
    """The plugin class as ``package.module:ClassName``, imported from the config file's folder, the working directory
    or the installed environment."""
    params: dict[str, Any] = {}
    """Keyword arguments the class is constructed with, ``ClassName(**params)``; default none."""


def plugin_source_files(system: PythonSystemConfig) -> tuple[Path, tuple[str, ...]]:
    """(the folder, the files in it) of the plugin's source: its module, and every .py file of its top-level package."""
    import inspect

    plugin = plugin_instance(system.target, system.params)
    module = sys.modules[type(plugin).__module__]
    path = Path(inspect.getfile(module)).resolve()
    top = module.__name__.split(".")[0]
    if "." not in module.__name__:
        return path.parent, (path.name,)
    root = Path(inspect.getfile(sys.modules[top])).resolve().parent
    return root, tuple(str(file.relative_to(root)) for file in sorted(root.rglob("*.py")))


def source_files_hash(root: Path, files: tuple[str, ...]) -> str:
    """SHA-256 over source files (names relative to ``root``, and contents); a file that is gone hashes as gone."""
    import hashlib

    h = hashlib.sha256()
    for name in files:
        h.update(name.encode())
        path = Path(root) / name
        h.update(path.read_bytes() if path.is_file() else b"\0gone")
    return h.hexdigest()


def plugin_source_hash(system: PythonSystemConfig) -> str:
    """SHA-256 over the plugin's source files (:func:`plugin_source_files`)."""
    return source_files_hash(*plugin_source_files(system))


class PluginKind(SystemKind):
    """``kind: python``: a user's plant and affine model, regulated to the origin (V defined by its plant)."""

    name = "python"
    config_model = PythonSystemConfig

    @staticmethod
    def instance(system: PythonSystemConfig, source: str = "<config>"):
        return plugin_instance(system.target, system.params, source)

    def load(self, system, source: str) -> None:
        self.instance(system, source)  # imported once, from the config's folder (a module beside the config)

    def dims(self, system) -> tuple[int, int, int]:
        plugin = self.instance(system)
        return int(plugin.state_dim), int(plugin.input_dim), len(plugin.nominal_theta)

    def input_bounds(self, system):
        bounds = getattr(self.instance(system), "input_bounds", None)
        if bounds is None:
            return None
        return np.asarray(bounds[0], dtype=float), np.asarray(bounds[1], dtype=float)

    def has_truth(self, system) -> bool:
        return getattr(self.instance(system), "theta_true", None) is not None

    def has_prior(self, system) -> bool:
        return True

    def prior(self, system, source: str):
        plugin = self.instance(system, source)
        return np.asarray(plugin.nominal_theta, dtype=float), affine_model(plugin, source)

    def source_hash(self, system) -> str:
        return plugin_source_hash(system)

    def source_files(self, system) -> tuple[Path, tuple[str, ...]] | None:
        return plugin_source_files(system)

    def check(self, cfg, source: str) -> None:
        plugin = self.instance(cfg.system, source)
        model = affine_model(plugin, source)
        truth = getattr(plugin, "theta_true", None)
        if truth is not None and np.asarray(truth).shape != (model.n_params,):
            raise config_error(source, "system.target", cfg.system.target, f"a theta_true of shape ({model.n_params},)")
        bounds = getattr(plugin, "input_bounds", None)
        if bounds is not None:
            lo, hi = (np.asarray(b, dtype=float) for b in bounds)
            m = int(plugin.input_dim)
            if lo.shape != (m,) or hi.shape != (m,) or np.any(lo >= hi):
                raise config_error(
                    source, "system.target", cfg.system.target, f"input_bounds as two ({m},) arrays with lower < upper"
                )
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                raise config_error(
                    source,
                    "system.target",
                    cfg.system.target,
                    "finite input_bounds (the MPC's QP takes no infinite bound: give a wide finite one, e.g. ±1e3)",
                )

    def report_facts(self, system) -> ReportFacts:
        """A regulation task (V of its plant, the ceiling where the config has one) whose prior is the plugin's."""
        return ReportFacts(
            prior="the plugin's `nominal_theta`. It uses knowledge of the physics that the identified methods are "
            "not given."
        )

    def build_task(self, cfg, theta_tpc: np.ndarray | None = None) -> LinearBenchmark:
        system = self.instance(cfg.system)
        model = affine_model(system)
        nominal = np.asarray(system.nominal_theta, dtype=float)
        truth = getattr(system, "theta_true", None)
        return regulation_task(
            cfg,
            PluginPlant(system, self.input_bounds(cfg.system)),
            task_cost(cfg, model.matrices(nominal), model, theta_tpc),
            model=model,
            policy_theta=nominal,
            truth=None if truth is None else np.asarray(truth, dtype=float),
            prior=nominal,
        )


PLUGIN = PluginKind()
