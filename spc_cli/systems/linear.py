"""Linear benchmarks with a known truth: x+ = A x + B u + w (paper eq. dynamics)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import AffineParametricModel, Flight, Policy

__all__ = ["AR1Disturbance", "LinearPlant", "LinearBenchmark", "full_linear_model"]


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
        """Open-loop run of input sequences U (N, T, m); returns X (N, T+1, n)."""
        return self.simulate(x0, lambda t, _x: U[:, t], disturbances)[0]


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


@dataclass
class LinearBenchmark:
    """Regulation of a linear plant with a known truth: the task the linear configs describe.

    Attributes
    ----------
    plant : the true plant; cost : Q, R, P; horizon : T (data and scenario horizon).
    excitation_std : data-policy excitation; n_deploy : deployment scenarios for V.
    mpc_horizon, n_closed_loop, u_bounds : the bounded closed-loop MPC of evaluate.
    """

    plant: LinearPlant
    cost: object
    horizon: int
    excitation_std: float
    n_deploy: int
    mpc_horizon: int
    n_closed_loop: int
    u_bounds: tuple[np.ndarray, np.ndarray] | None
    fast_path: bool = True

    def __post_init__(self) -> None:
        n, m = self.plant.B.shape
        self.model = full_linear_model(n, m)
        self.state_names = tuple(f"x{j}" for j in range(n))
        self.input_names = tuple(f"u{j}" for j in range(m))
        self.tracked = tuple(range(n))

    @property
    def theta_true(self) -> np.ndarray:
        return self.plant.theta_true

    def collect(self, rng: np.random.Generator, count: int):
        """LQR on the true plant plus white excitation: closed-loop data make LS inconsistent."""
        import control

        K, _, _ = control.dlqr(self.plant.A, self.plant.B, self.cost.Q, self.cost.R)
        K = np.asarray(K)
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

    def deployment_cost(self, theta, w_bar, scenarios) -> float:
        from ..metrics import deployment_cost

        return deployment_cost(self.plant, *self.model.matrices(theta), self.cost, w_bar, *scenarios)

    def closed_loop_cases(self, test_X, scenarios):
        x0, W = scenarios
        runs = min(self.n_closed_loop, x0.shape[0])
        return [(x0[r], W[r]) for r in range(runs)]

    def closed_loop(self, theta, w_bar, case):
        """Receding-horizon Clarabel MPC on the true plant; the preview is W̄ (zero past T) or none."""
        from ..mpc import LinearMPC, run_closed_loop

        A, B = self.model.matrices(theta)
        N = self.mpc_horizon
        n = A.shape[0]
        preview = np.zeros((self.horizon + N, n))
        if w_bar is not None:
            preview[: self.horizon] = w_bar
        mpc = LinearMPC(A, B, self.cost, N, with_bounds=self.u_bounds is not None, fast_path=self.fast_path)
        lo, hi = self.u_bounds if self.u_bounds is not None else (None, None)
        x0, W = case
        res = run_closed_loop(
            lambda policy: self.plant.simulate(x0[None, :], policy, W[None]),
            mpc,
            lambda t, x: (x, preview[t : t + N], lo, hi),
        )
        R = np.zeros_like(res.X)
        return Flight(X=res.X, U=res.U, R=R, E=res.X, dU=res.U, statuses=res.statuses, solve_time_s=res.solve_time_s)
