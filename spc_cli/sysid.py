"""Least squares (TPC), residual scenarios and the auxiliary evaluation parameter θ_emp."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import DataError
from .lq import QuadraticCost
from .model import AffineParametricModel
from .surrogates import ScenarioSet, planning_disturbance, scenario_optimal_control

__all__ = [
    "LeastSquaresFit",
    "controller_preview",
    "least_squares",
    "PooledLeastSquares",
    "prediction_mse",
    "residuals",
    "counterfactual_rollout",
    "EmpiricalParameter",
    "empirical_evaluation_parameter",
    "PredictionLoss",
    "prediction_constraint",
    "weighted_prediction_loss",
    "weighted_least_squares",
    "NoiseModelFit",
    "noise_model_loss",
    "noise_model_least_squares",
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


def prediction_constraint(loss: PredictionLoss, reference: np.ndarray, epsilon: float) -> Callable:
    """PC-DiffCtrl's constraint g(params) = L_pred(θ) / L_pred(θ_ref) − (1 + ε) ≤ 0, eq. (4)'s loss at most 1 + ε
    times the reference model's (θ_TPC's), and its gradient.

    Parameters
    ----------
    loss : eq. (4) on the training data; reference : (p,) θ_ref; epsilon : the tolerance ε ≥ 0.

    Returns
    -------
    params (p + q,) -> (g, ∇g (p + q,)): ``params`` starts with θ (p); g does not depend on the rest (DiffCtrl's
    log weights), so their gradient is 0.
    """
    p = reference.size
    scale = max(loss.value(reference), 1e-300)

    def constraint(params: np.ndarray) -> tuple[float, np.ndarray]:
        gradient = np.zeros_like(params)
        gradient[:p] = loss.gradient(params[:p]) / scale
        return loss.value(params[:p]) / scale - (1.0 + epsilon), gradient

    return constraint


@dataclass(frozen=True)
class NoiseModelFit:
    """Result of :func:`noise_model_least_squares`.

    Attributes
    ----------
    theta : (p,) the model; noise_dynamics : (n, n) Φ and intercept : (n,) c of the residuals' AR(1) model
    e_t = Φ e_{t−1} + c + ν_t (c = (I − Φ)μ for a disturbance of mean μ).
    losses : (the joint loss at the start, θ_LS with Φ = 0 and c = 0; at the end); evaluations : residual
    evaluations spent; gradient_ratio : ‖∇L‖ at the end over ‖∇L‖ at the start; converged : that ratio is at most
    the tolerance (else the evaluation limit stopped it).
    """

    theta: np.ndarray
    noise_dynamics: np.ndarray
    intercept: np.ndarray
    losses: tuple[float, float]
    evaluations: int
    gradient_ratio: float
    converged: bool


def _per_step(model: AffineParametricModel, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """eq. (4)'s regression per step: Φ (N, T, n, p) and y (N, T, n), with e_t(θ) = y_t − Φ_t θ."""
    Phi, y = model.regressors(X, U)
    N, T, n = U.shape[0], U.shape[1], model.state_dim
    return Phi.reshape(N, T, n, model.n_params), y.reshape(N, T, n)


def _innovations(Phi, y, theta, noise_dynamics, intercept) -> tuple[np.ndarray, np.ndarray]:
    """ν_t = e_t − Φ e_{t−1} − c for t ≥ 1, (N, T−1, n), and the prediction errors e (N, T, n)."""
    e = y - Phi @ theta
    return e[:, 1:] - e[:, :-1] @ noise_dynamics.T - intercept, e


def noise_model_loss(
    model: AffineParametricModel,
    theta: np.ndarray,
    noise_dynamics: np.ndarray,
    X: np.ndarray,
    U: np.ndarray,
    intercept: np.ndarray | None = None,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """The one-step prediction loss with an AR(1) noise model with intercept, its value and gradients.

    .. math:: L(θ, Φ, c) = \\frac{1}{M} \\sum_i \\sum_{t ≥ 1} ‖e_{t,i}(θ) − Φ e_{t−1,i}(θ) − c‖², \\quad
              e_{t,i}(θ) = x_{t+1,i} − f(x_{t,i}, u_{t,i}; θ)

    the prediction error of the model whose disturbance is the AR(1) process e_t = Φ e_{t−1} + c + ν_t around
    the mean μ = (I − Φ)⁻¹c (the prediction-error criterion with a noise model; with Φ = 0, c = 0 it is eq. (4)'s
    loss without its first step). ``intercept`` None is c = 0.

    Returns
    -------
    value, gradient in θ (p,), in Φ (n, n), in c (n,).
    """
    Phi, y = _per_step(model, X, U)
    c = np.zeros(model.state_dim) if intercept is None else intercept
    nu, e = _innovations(Phi, y, theta, noise_dynamics, c)
    M = nu.size
    # ∂ν_t/∂θ = −(Φ_t − Φ_noise Φ_{t−1})
    whitened = Phi[:, 1:] - np.einsum("ab,ntbp->ntap", noise_dynamics, Phi[:, :-1])
    grad_theta = -2.0 * np.einsum("nta,ntap->p", nu, whitened) / M
    grad_noise = -2.0 * np.einsum("nta,ntb->ab", nu, e[:, :-1]) / M
    grad_intercept = -2.0 * nu.sum(axis=(0, 1)) / M
    return float(np.sum(nu**2) / M), grad_theta, grad_noise, grad_intercept


def _projected_gradient_norm(g: np.ndarray, z: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """‖g‖ with the components at an active bound that point out of it set to 0; at a bound means within 1e-9 of the
    box's width (the trust-region iterates stay strictly inside Θ, so a bound is approached, not met)."""
    width = np.where(np.isfinite(upper - lower), upper - lower, 1.0)
    near = 1e-9 * np.maximum(width, 1.0)
    g[(z <= lower + near) & (g > 0)] = 0.0  # at a lower bound, a descent direction pointing out of Θ
    g[(z >= upper - near) & (g < 0)] = 0.0
    return float(np.linalg.norm(g))


def _noise_model_start(Phi: np.ndarray, y: np.ndarray, n: int, p: int, bounds) -> tuple:
    """The start (θ_LS, Φ = 0, c = 0) of the noise-model fit, projected onto its bounds (θ in Θ, (Φ, c) free), and
    the bounds, each (p + n² + n,); DataError if the regressors do not determine θ."""
    theta0, _, rank, _ = np.linalg.lstsq(Phi[:, 1:].reshape(-1, p), y[:, 1:].reshape(-1), rcond=None)
    if rank < p:
        raise DataError(f"noise-model least squares: the data determine only {rank} of {p} parameters")
    free = np.full(n * n + n, np.inf)
    lower = np.concatenate([np.full(p, -np.inf) if bounds is None else bounds[0], -free])
    upper = np.concatenate([np.full(p, np.inf) if bounds is None else bounds[1], free])
    return np.clip(np.concatenate([theta0, np.zeros(n * n), np.zeros(n)]), lower, upper), lower, upper


def noise_model_least_squares(
    model: AffineParametricModel,
    X: np.ndarray,
    U: np.ndarray,
    tol: float = 1e-6,
    max_evaluations: int = 20000,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> NoiseModelFit:
    """argmin over (θ, Φ, c) of :func:`noise_model_loss`, jointly, by scipy's Levenberg–Marquardt.

    Closed-loop data under a coloured disturbance bias eq. (4): the disturbance is correlated with the states
    the feedback produced, and a disturbance mean μ the model has no term for leaves a bias of its own. Modelling
    it as AR(1) around its mean, e_t = Φ e_{t−1} + c + ν_t, removes both (the prediction-error method with a
    noise model, the closed-loop identification literature's direct method). The problem is a nonlinear least
    squares in z = (θ, Φ, c) with an exact Jacobian, solved by ``scipy.optimize.least_squares`` from
    (θ_LS, 0, 0) to its stationarity tolerances (an alternation of exact least squares in θ and in (Φ, c), the
    Cochrane–Orcutt iteration, needs hundreds of steps and still crawls): Levenberg–Marquardt (MINPACK) without
    ``bounds``, the trust-region reflective method with θ in ``bounds`` (Θ: on a misspecified model the loss can
    fall forever as θ runs off, Φ absorbing what θ leaves). It is ``converged`` when the projected gradient
    (components at an active bound that point out of it set to 0) is ≤ ``tol`` × its value at the start.

    Parameters
    ----------
    X : (N, T+1, n), U : (N, T, m) in model coordinates, T ≥ 2; tol : the gradient test;
    max_evaluations : residual evaluations at most; bounds : (lower (p,), upper (p,)) for θ, or None.

    Returns
    -------
    NoiseModelFit; DataError if the regressors do not determine θ.
    """
    from scipy.optimize import least_squares as nonlinear_least_squares

    if U.shape[1] < 2:
        raise DataError("noise-model least squares: each trajectory needs at least 2 steps")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise DataError("least squares: states or inputs contain NaN or Inf")
    Phi, y = _per_step(model, X, U)
    n, p = model.state_dim, model.n_params
    d_intercept = -np.tile(np.eye(n), (Phi.shape[0] * (Phi.shape[1] - 1), 1))  # ∂ν/∂c = −I at every row

    def split(z):
        return z[:p], z[p : p + n * n].reshape(n, n), z[p + n * n :]

    def residuals(z):
        return _innovations(Phi, y, *split(z))[0].reshape(-1)

    def jacobian(z):
        theta, F, _ = split(z)
        e = y - Phi @ theta
        d_theta = -(Phi[:, 1:] - np.einsum("ab,ntbp->ntap", F, Phi[:, :-1])).reshape(-1, p)
        d_noise = -np.einsum("ac,ntb->ntacb", np.eye(n), e[:, :-1]).reshape(-1, n * n)
        return np.hstack([d_theta, d_noise, d_intercept])

    z0, lower, upper = _noise_model_start(Phi, y, n, p, bounds)

    def projected_gradient(z, r):
        return _projected_gradient_norm(jacobian(z).T @ r, z, lower, upper)

    r0 = residuals(z0)
    g0 = projected_gradient(z0, r0)
    options = {"xtol": 1e-15, "ftol": 1e-15, "gtol": 1e-15, "max_nfev": max_evaluations}
    if bounds is None:
        fit = nonlinear_least_squares(residuals, z0, jac=jacobian, method="lm", **options)
    else:
        fit = nonlinear_least_squares(residuals, z0, jac=jacobian, method="trf", bounds=(lower, upper), **options)
    g = projected_gradient(fit.x, fit.fun)
    ratio = g / g0 if g0 > 0 else 0.0
    theta, noise, intercept = split(fit.x)
    M = r0.size
    return NoiseModelFit(
        theta=theta,
        noise_dynamics=noise,
        intercept=intercept,
        losses=(float(r0 @ r0 / M), float(fit.fun @ fit.fun / M)),
        evaluations=int(fit.nfev),
        gradient_ratio=ratio,
        converged=bool(ratio <= tol),
    )


def weighted_prediction_loss(
    model: AffineParametricModel, theta: np.ndarray, weight: np.ndarray, X: np.ndarray, U: np.ndarray
) -> tuple[float, np.ndarray]:
    """``(1/M) Σ_i Σ_t e_{t,i}(θ)ᵀ S e_{t,i}(θ)`` and its gradient (p,), e the one-step error of eq. (4), S ⪰ 0 (n, n)."""
    Phi, y = _per_step(model, X, U)
    e = y - Phi @ theta
    Se = e @ weight.T
    M = e.size
    return float(np.sum(e * Se) / M), -2.0 * np.einsum("nta,ntap->p", Se, Phi) / M


def weighted_least_squares(model: AffineParametricModel, X: np.ndarray, U: np.ndarray, weight: np.ndarray):
    """argmin_θ of :func:`weighted_prediction_loss`: eq. (4) with each one-step error weighted by S.

    With S = P, the cost-to-go of the task (the DARE), ``eᵀPe`` is what a one-step prediction error costs the
    closed loop to second order, so the fit spends its accuracy where the controller pays for errors (the
    identification-for-control weighting, in its simplest, one-step form). S = I is eq. (4).

    Returns
    -------
    LeastSquaresFit; DataError if the weighted regressors do not determine θ or S is not positive semidefinite.
    """
    sym = 0.5 * (weight + weight.T)
    eigenvalues, vectors = np.linalg.eigh(sym)
    if eigenvalues.min() < -1e-12 * max(1.0, eigenvalues.max()):
        raise DataError("weighted least squares: the weight S is not positive semidefinite")
    root = (vectors * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ vectors.T  # S^{1/2}, symmetric
    Phi, y = _per_step(model, X, U)
    p = model.n_params
    theta, _, rank, _ = np.linalg.lstsq(
        np.einsum("ab,ntbp->ntap", root, Phi).reshape(-1, p), (y @ root.T).reshape(-1), rcond=None
    )
    if rank < p:
        raise DataError(f"weighted least squares: the data determine only {rank} of {p} parameters")
    return LeastSquaresFit(theta=theta, rank=int(rank), n_samples=y.size)


def controller_preview(model, mode: str, theta: np.ndarray, E_train: np.ndarray, U_train: np.ndarray, w_bar):
    """What a controller of model θ previews under disturbance treatment ``mode``: for a preview treatment the
    mean training residual of its own model, eq. (5) with its θ (for θ_TPC exactly the scenarios' W̄), else
    ``w_bar`` (which a treatment without a preview does not read). E_train, U_train: the training flights in
    model coordinates; returns (T, n)."""
    if mode.startswith("preview"):
        return residuals(model, theta, E_train, U_train).mean(axis=0)
    return w_bar
