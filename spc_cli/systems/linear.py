"""Linear benchmarks with a known truth: x+ = A x + B u + w (paper eq. (1), the dynamics)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Annotated, Literal

import numpy as np
import scipy.linalg
from pydantic import Field

from .. import kernels
from ..errors import ShapeError
from ..lq import QuadraticCost, lqr_gain
from ..report_facts import ReportFacts
from ..schema import Matrix, Strict, check_weight, config_error, matrix_shape, weight_matrix
from .base import AffineParametricModel, ClosedLoopBatch, Flight, Plant, Policy, SystemKind, task_cost

__all__ = [
    "AR1Disturbance",
    "LinearPlant",
    "LinearBenchmark",
    "ResidualObserver",
    "full_linear_model",
    "DisturbanceConfig",
    "LinearSystemConfig",
    "LinearKind",
    "LINEAR",
    "excitation_std",
    "regulation_task",
]


@dataclass(frozen=True)
class AR1Disturbance:
    """Coloured, biased process noise ``w_t = mean + e_t``, ``e_{t+1} = ρ e_t + sqrt(1-ρ²) σ ε_t``.

    The stationary standard deviation of ``e`` is ``std`` in every component.

    Attributes
    ----------
    mean : (n,) bias.
    std : stationary standard deviation σ.
    correlation : AR(1) coefficient ρ in [0, 1).
    """

    mean: np.ndarray
    std: float
    correlation: float

    def sample(self, rng: np.random.Generator, count: int, horizon: int) -> np.ndarray:
        """Return disturbances of shape (count, horizon, n)."""
        n = self.mean.shape[0]
        rho = self.correlation
        innovations = rng.standard_normal((count, horizon, n)) * self.std
        e = np.empty((count, horizon, n))
        e[:, 0] = innovations[:, 0]
        scale = np.sqrt(1.0 - rho**2)
        for t in range(1, horizon):
            e[:, t] = rho * e[:, t - 1] + scale * innovations[:, t]
        return self.mean + e


@dataclass(frozen=True)
class LinearPlant:
    """True linear plant, optionally with an unmodeled first-order actuator lag.

    Without lag: ``x+ = A x + B u + w``. With lag α in (0, 1): the input that
    reaches the dynamics is ``a_t = α a_{t-1} + (1-α) u_t`` (``a_{-1} = 0``),
    ``x+ = A x + B a_t + w``; the model class x+ = A x + B u is then misspecified.

    Attributes
    ----------
    A : (n, n), B : (n, m) true matrices (θ_true = concat(A.ravel(), B.ravel())).
    disturbance : the process noise.
    x0_std : standard deviation of the Gaussian initial state.
    actuator_lag : α, or 0 for none.
    """

    A: np.ndarray
    B: np.ndarray
    disturbance: AR1Disturbance
    x0_std: float
    actuator_lag: float = 0.0

    @property
    def state_dim(self) -> int:
        return self.A.shape[0]

    @property
    def input_dim(self) -> int:
        return self.B.shape[1]

    @property
    def theta_true(self) -> np.ndarray:
        return np.concatenate([self.A.ravel(), self.B.ravel()])

    def sample_initial_states(self, rng: np.random.Generator, count: int) -> np.ndarray:
        return rng.standard_normal((count, self.state_dim)) * self.x0_std

    def sample_disturbances(self, rng: np.random.Generator, count: int, horizon: int) -> np.ndarray:
        return self.disturbance.sample(rng, count, horizon)

    def simulate(self, x0: np.ndarray, policy: Policy, disturbances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closed loop for a batch.

        Parameters
        ----------
        x0 : (N, n); policy : ``(t, X (N, n)) -> U (N, m)``; disturbances : (N, T, n).

        Returns
        -------
        X : (N, T+1, n) states; U : (N, T, m) commanded inputs.
        """
        N, T, n = disturbances.shape
        X = np.empty((N, T + 1, n))
        U = np.empty((N, T, self.input_dim))
        X[:, 0] = x0
        applied = np.zeros((N, self.input_dim))
        for t in range(T):
            U[:, t] = policy(t, X[:, t])
            applied = self.actuator_lag * applied + (1.0 - self.actuator_lag) * U[:, t]
            X[:, t + 1] = X[:, t] @ self.A.T + applied @ self.B.T + disturbances[:, t]
        return X, U

    def apply_inputs(self, x0: np.ndarray, U: np.ndarray, disturbances: np.ndarray) -> np.ndarray:
        """Open-loop run of input sequences U (N, T, m); returns X (N, T+1, n).

        The same recursion as :meth:`simulate` with the inputs fixed, compiled (the deployment
        metric V runs it at every refine iteration); a test holds the two equal.
        """
        N, T, n = disturbances.shape
        if x0.shape != (N, n) or U.shape != (N, T, self.input_dim):
            raise ShapeError(
                f"apply_inputs needs x0 (N={N}, n={n}) and U (N, T={T}, m={self.input_dim}); got {x0.shape}, {U.shape}"
            )
        f64 = kernels.f64
        return kernels.lagged_input_rollout(
            f64(self.A), f64(self.B), float(self.actuator_lag), f64(x0), f64(U), f64(disturbances)
        )

    def cost_and_input_gradient(self, x0: np.ndarray, U: np.ndarray, W: np.ndarray, cost):
        """Eq. (2) of the open-loop run of U and its gradient in U, by the plant's adjoint.

        With μ the costate of the states (``μ_T = 2P x_T``, ``μ_t = 2Q x_t + Aᵀ μ_{t+1}``) and the lag
        ``a_t = α a_{t−1} + (1−α) u_t``: ``g_t = Bᵀ μ_{t+1} + α g_{t+1}`` is ∂J/∂a_t, and
        ``∂J/∂u_t = 2 R u_t + (1 − α) g_t``.

        Parameters
        ----------
        x0 : (N, n); U : (N, T, m); W : (N, T, n).

        Returns
        -------
        J : (N,); dJ_dU : (N, T, m).
        """
        from ..lq import costate, lq_cost

        X = self.apply_inputs(x0, U, W)
        J = lq_cost(X, U, cost)
        mu = costate(self.A, X, cost)
        alpha = self.actuator_lag
        T = U.shape[1]
        grad_a = mu[:, 1:] @ self.B  # (N, T, m): Bᵀ μ_{t+1}
        for t in range(T - 2, -1, -1):
            grad_a[:, t] += alpha * grad_a[:, t + 1]
        return J, 2.0 * U @ cost.R + (1.0 - alpha) * grad_a


def full_linear_model(n: int, m: int) -> AffineParametricModel:
    """The full parametrization θ = concat(A.ravel(), B.ravel()), row-major, p = n² + n m."""
    p = n * n + n * m
    A_basis = np.zeros((p, n, n))
    B_basis = np.zeros((p, n, m))
    names = []
    for k in range(n * n):
        A_basis[k].flat[k] = 1.0
        names.append(f"A[{k // n},{k % n}]")
    for k in range(n * m):
        B_basis[n * n + k].flat[k] = 1.0
        names.append(f"B[{k // m},{k % m}]")
    return AffineParametricModel(
        A_const=np.zeros((n, n)), B_const=np.zeros((n, m)), A_basis=A_basis, B_basis=B_basis, names=tuple(names)
    )


@dataclass(frozen=True)
class LinearBenchmark:
    """Regulation of a plant by a linear model: the task of the linear configs and of plugin systems.

    Frozen: built whole with its cost (:func:`~spc_cli.systems.base.task_cost`), never changed after.

    Attributes
    ----------
    plant : the true plant (``simulate``, ``apply_inputs``, ``sample_initial_states``,
        ``sample_disturbances``); cost : Q, R, P; horizon : T (data and scenario horizon).
    excitation_std : data-policy excitation; n_deploy : deployment scenarios for V.
    mpc_horizon, n_closed_loop, u_bounds : the bounded closed-loop MPC of evaluate.
    model : the parametric model (default: the full parametrization of a linear plant).
    policy_theta : θ whose LQR collects the data (default: the plant's true θ).
    truth : θ_true when the truth is in the model class (default: the linear plant's), else None.
    prior : the physics prior θ_nominal where the system has one (a plugin's nominal_theta), else None.
    """

    plant: Plant
    cost: QuadraticCost
    horizon: int
    excitation_std: float
    n_deploy: int
    mpc_horizon: int
    n_closed_loop: int
    u_bounds: tuple[np.ndarray, np.ndarray] | None
    fast_path: bool = True
    exact_active_set: bool = False
    on_solver_failure: str = "abort"
    dob_window: int = 10
    #: None at construction means the full linear parametrization; resolved in __post_init__
    model: AffineParametricModel = None  # type: ignore[assignment]
    #: None at construction means the truth; resolved in __post_init__
    policy_theta: np.ndarray = None  # type: ignore[assignment]
    truth: np.ndarray | None = None
    prior: np.ndarray | None = None
    # set in __post_init__ from the plant's sizes
    state_names: tuple[str, ...] = field(init=False, repr=False)
    input_names: tuple[str, ...] = field(init=False, repr=False)
    tracked: tuple[int, ...] = field(init=False, repr=False)
    disturbance_rows: tuple[int, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n, m = self.plant.state_dim, self.plant.input_dim
        resolve = partial(object.__setattr__, self)  # frozen: the defaults are resolved here, once
        if self.model is None:
            resolve("model", full_linear_model(n, m))
        if self.truth is None and isinstance(self.plant, LinearPlant):
            resolve("truth", self.plant.theta_true)
        if self.policy_theta is None:
            resolve("policy_theta", self.truth)
        resolve("state_names", tuple(f"x{j}" for j in range(n)))
        resolve("input_names", tuple(f"u{j}" for j in range(m)))
        resolve("tracked", tuple(range(n)))
        resolve("disturbance_rows", tuple(range(n)))  # the process noise enters every state

    @property
    def theta_true(self) -> np.ndarray | None:
        return self.truth

    @property
    def theta_nominal(self) -> np.ndarray | None:
        return self.prior

    def collect(self, rng: np.random.Generator, count: int, policy_theta: np.ndarray | None = None):
        """LQR on ``policy_theta`` (default: the configured data policy) plus white excitation.

        Closed-loop data make LS inconsistent. The on-policy methods fly the LQR of their current θ.
        """
        A_pol, B_pol = self.model.matrices(self.policy_theta if policy_theta is None else policy_theta)
        K = lqr_gain(A_pol, B_pol, self.cost.Q, self.cost.R)
        T, m = self.horizon, self.plant.input_dim
        excitation = rng.standard_normal((count, T, m)) * self.excitation_std
        x0 = self.plant.sample_initial_states(rng, count)
        W = self.plant.sample_disturbances(rng, count, T)
        X, U = self.plant.simulate(x0, lambda t, x: -x @ K.T + excitation[:, t], W)
        return X, U, np.zeros_like(X)

    def model_coordinates(self, X, U, R):
        return X - R, U

    def deployment_scenarios(self, rng: np.random.Generator):
        """(x0_dep (N_dep, n), W_true (N_dep, T, n)) of Definition 1."""
        return (
            self.plant.sample_initial_states(rng, self.n_deploy),
            self.plant.sample_disturbances(rng, self.n_deploy, self.horizon),
        )

    def deployment_cost(self, theta, w_bar, scenarios, controller_cost=None) -> float:
        from ..metrics import deployment_cost

        x0, W = scenarios
        return deployment_cost(self.plant, self.model, theta, self.cost, w_bar, x0, W, controller_cost=controller_cost)

    def deployment_objective(self, theta, w_bar, scenarios):
        """V(θ) with its exact gradient (the ``ceiling`` reference); only for a plant with an adjoint."""
        from ..metrics import deployment_objective

        return deployment_objective(self.model, theta, self.plant, self.cost, w_bar, *scenarios)

    def diffctrl_windows(self, E_train, W_train, w_bar, stride, treatment):
        """DiffCtrl's training windows: each whole training trajectory, unconstrained like V's U*.

        ``treatment`` none plans with no disturbance; preview and preview-full (the same here: the
        disturbance enters every row) with W̄.
        """
        from ..diffctrl import DiffCtrlWindows

        preview = np.broadcast_to(w_bar, W_train.shape).copy() if treatment != "none" else None
        return DiffCtrlWindows(x0=E_train[:, 0], W=W_train, preview=preview)

    def held_out_cases(self, rng: np.random.Generator, count: int) -> list:
        """``count`` closed-loop runs of the plant's own: initial states and disturbances drawn from ``rng`` as
        the plant draws them, for flights a method flies itself (no test flight, no deployment scenario)."""
        x0 = self.plant.sample_initial_states(rng, count)
        W = self.plant.sample_disturbances(rng, count, self.horizon)
        return [(x0[r], W[r]) for r in range(count)]

    def closed_loop_cases(self, test_X, scenarios, rng=None):
        x0, W = scenarios
        runs = min(self.n_closed_loop, x0.shape[0])
        return [(x0[r], W[r]) for r in range(runs)]

    def closed_loop(self, theta, cases, mode="none", w_bar=None, controller_cost=None, condition=None):
        """Receding-horizon Clarabel MPC on the true plant for a batch of cases (x0, W_true).

        mode: ``preview`` (or ``preview-full``: the disturbance enters every row) plans with W̄ (zero
        past T), ``none`` with no disturbance, ``dob`` with the mean of the last ``dob_window``
        one-step residuals held over the horizon (offset-free MPC).
        controller_cost: the controller's own weights (DiffCtrl); the task cost otherwise.
        """
        from ..mpc import LinearMPC, run_closed_loop

        if condition is not None and not condition.is_nominal:
            raise ValueError("linear benchmarks have no wind conditions")
        A, B = self.model.matrices(theta)
        N, T = self.mpc_horizon, self.horizon
        n = A.shape[0]
        preview = np.zeros((T + N, n))
        if mode in ("preview", "preview-full"):
            preview[:T] = w_bar
        mpc = LinearMPC(
            A,
            B,
            controller_cost or self.cost,
            N,
            with_bounds=self.u_bounds is not None,
            fast_path=self.fast_path,
            active_set=self.exact_active_set,
        )
        lo, hi = self.u_bounds if self.u_bounds is not None else (None, None)
        X0 = np.stack([c[0] for c in cases])
        W = np.stack([c[1] for c in cases])
        observer = ResidualObserver(A, B, self.dob_window, X0.shape[0], n) if mode == "dob" else None

        def problem(t, X):
            if observer is not None:
                d = observer.update(t, X)
                return X, np.repeat(d[:, None, :], N, axis=1), lo, hi
            return X, (preview[t : t + N] if mode in ("preview", "preview-full") else None), lo, hi

        def to_input(t, U0):
            if observer is not None:
                observer.applied(U0)
            return U0

        res = run_closed_loop(
            lambda policy: self.plant.simulate(X0, policy, W), mpc, problem, to_input, on_failure=self.on_solver_failure
        )
        flights = [
            Flight(X=res.X[r], U=res.U[r], R=np.zeros_like(res.X[r]), E=res.X[r], dU=res.U[r])
            for r in range(X0.shape[0])
        ]
        return ClosedLoopBatch(
            flights=flights, statuses=res.statuses, solve_time_s=res.solve_time_s, failures=res.failures
        )


class ResidualObserver:
    """Disturbance observer of offset-free MPC: the mean of the last ``window`` one-step residuals.

    ``d_t = mean_{k} (e_k − A e_{k−1} − B δu_{k−1} − d_{k−1})`` over the last ``window`` steps, in
    the model's coordinates, with ``d`` (T, n) the model's reference propagation term (None: zero);
    zero before the first step.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, window: int, runs: int, n: int, drift: np.ndarray | None = None):
        self.A, self.B, self.window, self.drift = A, B, window, drift
        self.history: list[np.ndarray] = []
        self.prev_e: np.ndarray | None = None
        self.prev_du: np.ndarray | None = None
        self.runs, self.n = runs, n

    def update(self, t: int, e: np.ndarray) -> np.ndarray:
        if self.prev_e is not None:
            residual = e - self.prev_e @ self.A.T - self.prev_du @ self.B.T
            self.history.append(residual if self.drift is None else residual - self.drift[t - 1])
            self.history = self.history[-self.window :]
        self.prev_e = e.copy()
        if not self.history:
            return np.zeros((self.runs, self.n))
        return np.mean(self.history, axis=0)

    def applied(self, du: np.ndarray) -> None:
        self.prev_du = du.copy()


# -- the kind: config section, validation, task ---------------------------------------------------------


class DisturbanceConfig(Strict):
    """AR(1) process noise ``w_t = mean + e_t`` (stationary std ``std``, coefficient ``correlation``)."""

    mean: list[float]
    """The bias of w_t, one entry per state (length n): the mean of the true plant's process noise."""
    std: Annotated[float, Field(ge=0)]
    """Stationary standard deviation σ of the AR(1) part e_t, the same in every state; 0: w_t is the bias alone."""
    correlation: Annotated[float, Field(ge=0, lt=1)]
    """AR(1) coefficient ρ in [0, 1): ``e_{t+1} = ρ e_t + sqrt(1 − ρ²) σ ε_t``; 0 is white noise."""


class LinearSystemConfig(Strict):
    """A linear plant with a known truth (θ_true = concat(A.ravel(), B.ravel()))."""

    kind: Literal["linear"]
    """Selects this system kind: ``linear``, a linear plant whose truth is in the model class."""
    A: Matrix
    """The true plant's state matrix (n × n, a list of rows) in x⁺ = A x + B u + w (eq. (1)). The simulator, the data
    policy's LQR, the oracle and the ceiling read it."""
    B: Matrix
    """The true plant's input matrix (n × m, a list of rows); θ_true = concat(A.ravel(), B.ravel()). Read like ``A``:
    the simulator, the data policy, the oracle, the ceiling."""
    actuator_lag: Annotated[float, Field(ge=0, lt=1)] = 0.0
    """The true plant's unmodelled first-order input lag α in [0, 1): ``a_t = α a_{t−1} + (1 − α) u_t`` drives it; 0 for
    none. The model x⁺ = A x + B u never has it."""
    x0_std: Annotated[float, Field(gt=0)] = 1.0
    """Standard deviation of the true plant's Gaussian initial state, every component (data flights, deployment
    scenarios of V, closed-loop runs)."""
    disturbance: DisturbanceConfig
    """The true plant's process noise w_t of eq. (1): AR(1) around a bias."""


def excitation_std(cfg, m: int) -> np.ndarray:
    """The data policy's excitation std per input (m,)."""
    return np.broadcast_to(np.asarray(cfg.data.policy.excitation_std, dtype=float), (m,)).copy()


def regulation_task(cfg, plant, cost: QuadraticCost, **model_fields) -> LinearBenchmark:
    """The regulation task (linear benchmarks and plugins) with the config's data and evaluation settings."""
    cl = cfg.evaluate.closed_loop
    return LinearBenchmark(
        plant=plant,
        cost=cost,
        horizon=cfg.data.horizon,
        excitation_std=float(np.max(excitation_std(cfg, plant.input_dim))),
        n_deploy=cfg.evaluate.n_deploy,
        mpc_horizon=cl.horizon,
        n_closed_loop=cl.n_runs,
        u_bounds=cfg.input_bounds(),
        fast_path=cl.fast_path,
        exact_active_set=cl.exact_active_set,
        dob_window=cfg.evaluate.dob_window,
        on_solver_failure=cl.on_solver_failure,
        **model_fields,
    )


class LinearKind(SystemKind):
    """``kind: linear``: a linear benchmark whose truth (system.A, system.B) is in the model class."""

    name = "linear"
    config_model = LinearSystemConfig
    has_ceiling = True

    @staticmethod
    def true_matrices(system: LinearSystemConfig) -> tuple[np.ndarray, np.ndarray]:
        return np.array(system.A, dtype=float), np.array(system.B, dtype=float)

    def dims(self, system: LinearSystemConfig) -> tuple[int, int, int]:
        n, m = len(system.A), len(system.B[0])
        return n, m, n * n + n * m

    def has_truth(self, system) -> bool:
        return True

    def check(self, cfg, source: str) -> None:
        s = cfg.system
        n, _ = matrix_shape(source, "system.A", s.A)
        matrix_shape(source, "system.A", s.A, rows=n, cols=n)
        _, m = matrix_shape(source, "system.B", s.B, rows=n)
        if len(s.disturbance.mean) != n:
            raise config_error(source, "system.disturbance.mean", s.disturbance.mean, f"a list of length n = {n}")
        if cfg.cost.P == "dare":
            check_weight(source, "cost.Q", cfg.cost.Q, n, positive_definite=False)
            check_weight(source, "cost.R", cfg.cost.R, m, positive_definite=True)
            A, B = self.true_matrices(s)
            try:
                scipy.linalg.solve_discrete_are(A, B, weight_matrix(cfg.cost.Q, n), weight_matrix(cfg.cost.R, m))
            except (np.linalg.LinAlgError, ValueError) as exc:
                raise config_error(
                    source, "cost.P", "dare", f"a stabilizable (system.A, system.B) for the DARE ({exc})"
                ) from None
        u_max = cfg.evaluate.closed_loop.u_max
        if isinstance(u_max, list) and (len(u_max) != m or any(v <= 0 for v in u_max)):
            raise config_error(
                source, "evaluate.closed_loop.u_max", u_max, f"a positive number or a list of {m} positive numbers"
            )

    def report_facts(self, system) -> ReportFacts:
        """V of the true plant is the headline and the ceiling argmin_Θ V the reference; the disturbance enters
        every state, and there is no physics prior."""
        return ReportFacts(
            headline_metric="deployment_cost",
            headline_symbol="V",
            gap_reference="ceiling",
            summary_reference="ceiling",
            preview_rows="every row (the disturbance enters every state)",
        )

    def build_task(self, cfg, theta_tpc: np.ndarray | None = None) -> LinearBenchmark:
        s = cfg.system
        A, B = self.true_matrices(s)
        d = s.disturbance
        plant = LinearPlant(
            A=A,
            B=B,
            disturbance=AR1Disturbance(mean=np.array(d.mean, dtype=float), std=d.std, correlation=d.correlation),
            x0_std=s.x0_std,
            actuator_lag=s.actuator_lag,
        )
        model = full_linear_model(*B.shape)
        return regulation_task(cfg, plant, task_cost(cfg, (A, B), model, theta_tpc), model=model)


LINEAR = LinearKind()
