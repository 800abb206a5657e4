"""Least squares (TPC), residual scenarios and the auxiliary evaluation parameter θ_emp."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import DataError
from .lq import QuadraticCost
from .model import AffineParametricModel
from .surrogates import ScenarioSet, planning_disturbance, scenario_optimal_control

__all__ = [
    "LeastSquaresFit",
    "least_squares",
    "PooledLeastSquares",
    "prediction_mse",
    "residuals",
    "counterfactual_rollout",
    "EmpiricalParameter",
    "empirical_evaluation_parameter",
    "PredictionLoss",
]

#: ‖θ_emp − θ0‖ below this multiple of machine epsilon × (1 + ‖θ0‖) is called rounding level.
ROUNDING_LEVEL_FACTOR = 1e4


@dataclass(frozen=True)
class LeastSquaresFit:
    """Result of eq. (4).

    Attributes
    ----------
    theta : (p,) minimizer.
    rank : numerical rank of the regressor matrix.
    n_samples : number of scalar equations (N T n).
    """

    theta: np.ndarray
    rank: int
    n_samples: int


def least_squares(
    model: AffineParametricModel, X: np.ndarray, U: np.ndarray, target: np.ndarray | None = None
) -> LeastSquaresFit:
    """Eq. (4): ``argmin_θ Σ_i Σ_t ‖x_{t+1,i} - f(x_{t,i}, u_{t,i}; θ)‖²``.

    Parameters
    ----------
    model : affine parametric model (p parameters).
    X : (N, T+1, n) states; U : (N, T, m) inputs.
    target : optional (N, T, n) to replace ``x_{t+1}`` (eq. (7)
        regresses ``x̂_{t+1} - w_t``).

    Returns
    -------
    LeastSquaresFit; raises DataError if the data are non-finite or do not
    determine θ (rank-deficient regressors).
    """
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise DataError("least squares: states or inputs contain NaN or Inf")
    Phi, y = model.regressors(X, U, target)
    theta, _, rank, _ = np.linalg.lstsq(Phi, y, rcond=None)
    if rank < model.n_params:
        raise DataError(
            f"least squares: the data determine only {rank} of {model.n_params} parameters "
            "(add excitation or trajectories)"
        )
    return LeastSquaresFit(theta=theta, rank=int(rank), n_samples=y.size)


class PooledLeastSquares:
    """Eq. (4) on a pool of flights that grows batch by batch, without refitting the whole pool.

    The on-policy methods refit θ after every batch of new flights. Instead of a fresh
    ``lstsq`` over all pooled regressors (O(pool size) per refit), the pool is kept as the
    triangular factor of a QR factorization of ``[Φ y]``: a new batch updates it by one QR of
    ``[R z; Φ_new y_new]`` (O(batch size)). Both are backward-stable least-squares solvers, so
    the fits agree to a few multiples of cond(Φ)·ε (a test checks them against ``lstsq``).
    """

    def __init__(self, model: AffineParametricModel):
        self.model = model
        self._factor = np.zeros((0, model.n_params + 1))  # rows of [R z]
        self.n_samples = 0

    def add(self, X: np.ndarray, U: np.ndarray) -> None:
        """Pool flights X (N, T+1, n), U (N, T, m)."""
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            raise DataError("least squares: states or inputs contain NaN or Inf")
        Phi, y = self.model.regressors(X, U)
        stacked = np.vstack([self._factor, np.column_stack([Phi, y])])
        self._factor = np.asarray(np.linalg.qr(stacked, mode="r"))[: self.model.n_params + 1]
        self.n_samples += y.size

    def fit(self) -> LeastSquaresFit:
        """The pool's least-squares θ; DataError when the pooled data do not determine it."""
        p = self.model.n_params
        R, z = self._factor[:p, :p], self._factor[:p, p]
        singular = np.linalg.svd(R, compute_uv=False) if R.size else np.zeros(0)  # R has < p rows if few data
        # lstsq's default cut-off (rcond=None): ε · max(rows, p) relative to the largest singular value
        tol = (singular.max() if singular.size else 0.0) * max(self.n_samples, p) * np.finfo(float).eps
        rank = int(np.sum(singular > tol))
        if rank < p:
            raise DataError(
                f"least squares: the data determine only {rank} of {p} parameters (add excitation or trajectories)"
            )
        theta = scipy.linalg.solve_triangular(R, z)
        return LeastSquaresFit(theta=theta, rank=rank, n_samples=self.n_samples)


def prediction_mse(model: AffineParametricModel, theta: np.ndarray, X: np.ndarray, U: np.ndarray) -> float:
    """One-step prediction MSE, mean over trajectories, steps and state components."""
    return float(np.mean((X[:, 1:] - model.predict(theta, X, U)) ** 2))


def residuals(model: AffineParametricModel, theta0: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Eq. (5): ``w_{t,i} = x_{t+1,i} - f(x_{t,i}, u_{t,i}; θ0)``, shape (N, T, n).

    For a tracking model f includes the reference propagation term d_t(θ0).
    """
    return X[:, 1:] - model.predict(theta0, X, U)


def counterfactual_rollout(
    model: AffineParametricModel, theta0: np.ndarray, scenarios: ScenarioSet, cost: QuadraticCost
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (6): apply ``U_i^*(θ0)`` to the model θ0 with each scenario's own W_i.

    Returns
    -------
    X_hat : (N, T+1, n) counterfactual states; U_star : (N, T, m) the optimized inputs.
    """
    A, B = model.matrices(theta0)
    U_star, _ = scenario_optimal_control(A, B, cost, planning_disturbance(model, A, B, scenarios), scenarios.x0)
    N, T, n = scenarios.W.shape
    drift = model.drift(A, B, T)
    W = scenarios.W if drift is None else scenarios.W + drift  # the model's own reference propagation term
    X_hat = np.empty((N, T + 1, n))
    X_hat[:, 0] = scenarios.x0
    for t in range(T):
        X_hat[:, t + 1] = X_hat[:, t] @ A.T + U_star[:, t] @ B.T + W[:, t]
    return X_hat, U_star


@dataclass(frozen=True)
class EmpiricalParameter:
    """θ_emp of eq. (7) with the diagnostic the design asks for.

    Attributes
    ----------
    theta_emp : (p,).
    distance : ‖θ_emp − θ_ref‖ (θ_ref is the model the counterfactual data came from).
    at_rounding_level : True when the distance is indistinguishable from rounding error.
    """

    theta_emp: np.ndarray
    distance: float
    at_rounding_level: bool


def empirical_evaluation_parameter(
    model: AffineParametricModel, theta_ref: np.ndarray, scenarios: ScenarioSet, cost: QuadraticCost
) -> EmpiricalParameter:
    """Eq. (7): least squares on the counterfactual rollout of θ_ref.

    The counterfactual states satisfy ``x̂_{t+1} = f(x̂_t, u_t^*; θ_ref) + w_t``
    exactly, so θ_ref fits them with zero residual and θ_emp equals θ_ref up
    to rounding whenever the regressors have full rank (docs/design.md §4.1). This
    function computes it anyway and reports the distance.
    """
    X_hat, U_star = counterfactual_rollout(model, theta_ref, scenarios, cost)
    fit = least_squares(model, X_hat, U_star, target=X_hat[:, 1:] - scenarios.W)
    distance = float(np.linalg.norm(fit.theta - theta_ref))
    threshold = ROUNDING_LEVEL_FACTOR * np.finfo(float).eps * (1.0 + float(np.linalg.norm(theta_ref)))
    return EmpiricalParameter(theta_emp=fit.theta, distance=distance, at_rounding_level=bool(distance <= threshold))


@dataclass(frozen=True)
class PredictionLoss:
    """The one-step prediction loss of eq. (4) as a quadratic in θ: ``(θᵀGθ − 2bᵀθ + c) / M``.

    Attributes
    ----------
    gram : (p, p) ΦᵀΦ; moment : (p,) Φᵀy; offset : yᵀy; n_samples : M (scalar equations).
    """

    gram: np.ndarray
    moment: np.ndarray
    offset: float
    n_samples: int

    @classmethod
    def from_data(cls, model: AffineParametricModel, X: np.ndarray, U: np.ndarray) -> PredictionLoss:
        Phi, y = model.regressors(X, U)
        return cls(gram=Phi.T @ Phi, moment=Phi.T @ y, offset=float(y @ y), n_samples=y.size)

    def value(self, theta: np.ndarray) -> float:
        return float((theta @ self.gram @ theta - 2 * self.moment @ theta + self.offset) / self.n_samples)

    def gradient(self, theta: np.ndarray) -> np.ndarray:
        return 2.0 * (self.gram @ theta - self.moment) / self.n_samples
