"""Projected-gradient refinement: Algorithm 1 (F-SPC), Remark 2 (U-SPC) and objectives like plan-only.

Reading of Remark 2 implemented here (U-SPC): every τ iterations, θ_emp is
recomputed by eq. (emp_init_revised) with θ^(0) replaced by the current
iterate θ^(k): the counterfactual rollout applies ``U_i^*(θ^(k))`` to the
model θ^(k) with the fixed residuals W_i, and least squares is refitted on it.
The residuals W_i stay those of eq. (dist_est) at θ_TPC ("computed once and
held fixed"). The distance ‖θ_emp − θ^(k)‖ is recorded at every update; by
construction it is at rounding level (docs/design.md §4.1), which the trace shows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import NumericalError, ShapeError
from .surrogates import SurrogateEvaluation

__all__ = [
    "Box",
    "RefineSettings",
    "RefineResult",
    "RefineDiverged",
    "estimate_gradient_lipschitz",
    "projected_gradient",
]

#: ``objective(theta, theta_emp) -> SurrogateEvaluation``
Objective = Callable[[np.ndarray, np.ndarray], SurrogateEvaluation]


@dataclass(frozen=True)
class Box:
    """The compact convex parameter set Θ = {lower ≤ θ ≤ upper} (Assumption 1).

    Attributes
    ----------
    lower, upper : (p,) bounds, lower ≤ upper.
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        if self.lower.shape != self.upper.shape:
            raise ShapeError(f"box bounds differ in shape: {self.lower.shape} vs {self.upper.shape}")

    @classmethod
    def around(cls, center: np.ndarray, radius: float) -> Box:
        return cls(center - radius, center + radius)

    def project(self, theta: np.ndarray) -> np.ndarray:
        """Euclidean projection Π_Θ onto the box."""
        return np.clip(theta, self.lower, self.upper)

    def on_boundary_fraction(self, theta: np.ndarray) -> float:
        """Share of coordinates at a bound (to relative tolerance 1e-9 of the box width)."""
        tol = 1e-9 * np.maximum(self.upper - self.lower, 1.0)
        at = (theta <= self.lower + tol) | (theta >= self.upper - tol)
        return float(np.mean(at))

    @property
    def width(self) -> np.ndarray:
        return self.upper - self.lower


@dataclass(frozen=True)
class RefineSettings:
    """Settings of the projected-gradient loop.

    Attributes
    ----------
    iterations : K.
    step_size : η, or None for η = 1/L̂_∇.
    tau : θ_emp update period of U-SPC (iterations); 0 means never (fixed surrogate).
    lipschitz_samples : number of random secant pairs for L̂_∇.
    lipschitz_probe : secant length as a fraction of the box width.
    """

    iterations: int
    step_size: float | None = None
    tau: int = 0
    lipschitz_samples: int = 8
    lipschitz_probe: float = 1e-2


@dataclass
class RefineResult:
    """Output of :func:`projected_gradient`.

    Attributes
    ----------
    theta : (p,) final iterate θ^(K).
    step_size : η used.
    lipschitz_estimate : L̂_∇ (NaN when η was given and no estimate was made).
    trace : column name -> (K+1,) array; row k describes θ^(k).
    thetas : (K+1, p) the iterates.
    """

    theta: np.ndarray
    step_size: float
    lipschitz_estimate: float
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    thetas: np.ndarray | None = None


class RefineDiverged(NumericalError):
    """The loss or gradient became non-finite; carries the trace of the iterations before it."""

    def __init__(self, message: str, iteration: int, trace: dict[str, np.ndarray]):
        super().__init__(message)
        self.iteration = iteration
        self.trace = trace


def _checked(evaluation: SurrogateEvaluation, iteration: int) -> SurrogateEvaluation:
    if not (np.isfinite(evaluation.value) and np.all(np.isfinite(evaluation.gradient))):
        raise NumericalError(f"refine: non-finite loss or gradient at iteration {iteration}")
    return evaluation


def estimate_gradient_lipschitz(
    objective: Objective,
    theta_emp: np.ndarray,
    box: Box,
    rng: np.random.Generator,
    samples: int,
    probe: float,
) -> float:
    """L̂_∇: the largest gradient secant ``‖∇L(a) − ∇L(b)‖ / ‖a − b‖`` over random short pairs in Θ.

    ``a`` is uniform in the box, ``b = Π(a + h d)`` with d a random unit
    direction and ``h = probe × mean box width``. A lower estimate of the
    constant L_∇ of Proposition 1 over Θ; the trace also records the secants
    along the path so a reader can see whether η ≤ 1/L_∇ held there.
    """
    h = probe * float(np.mean(box.width))
    best = 0.0
    for _ in range(samples):
        a = box.lower + rng.random(box.lower.shape) * box.width
        d = rng.standard_normal(a.shape)
        b = box.project(a + h * d / np.linalg.norm(d))
        ga = _checked(objective(a, theta_emp), -1).gradient
        gb = _checked(objective(b, theta_emp), -1).gradient
        dist = np.linalg.norm(b - a)
        if dist > 0:
            best = max(best, float(np.linalg.norm(gb - ga) / dist))
    if best <= 0.0 or not np.isfinite(best):
        raise NumericalError("refine: could not estimate the gradient Lipschitz constant (flat or non-finite)")
    return best


def projected_gradient(
    objective: Objective,
    theta0: np.ndarray,
    theta_emp: np.ndarray,
    box: Box,
    settings: RefineSettings,
    rng: np.random.Generator,
    update_theta_emp: Callable[[np.ndarray], tuple[np.ndarray, float]] | None = None,
    deployment_cost: Callable[[np.ndarray], float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RefineResult:
    """Algorithm 1: ``θ^(k+1) = Π_Θ[θ^(k) − η ∇L(θ^(k); θ_emp)]``, with diagnostics.

    Parameters
    ----------
    objective : ``(θ, θ_emp) -> SurrogateEvaluation``.
    theta0 : (p,) start θ^(0) = θ_TPC.
    theta_emp : (p,) initial auxiliary parameter.
    box : Θ.
    settings : K, η, τ.
    rng : used only for the L̂_∇ estimate.
    update_theta_emp : for U-SPC, ``θ -> (θ_emp_new, ‖θ_emp_new − θ‖)``,
        called at every k > 0 with k mod τ = 0.
    deployment_cost : optional ``θ -> V(θ)`` (Definition 1); an analytical
        reference that the algorithm never uses, recorded for the theory
        diagnostics.
    progress : optional ``(k, K)`` callback.

    Returns
    -------
    RefineResult. Trace columns: iter, loss, grad_norm, gradient_mapping_norm,
    step, on_boundary_fraction, theta_emp_updated, theta_emp_distance,
    self_cost, emp_cost, local_lipschitz, deployment_cost, bias.
    """
    K = settings.iterations
    theta = box.project(np.asarray(theta0, dtype=float))
    if settings.step_size is None:
        lipschitz = estimate_gradient_lipschitz(
            objective, theta_emp, box, rng, settings.lipschitz_samples, settings.lipschitz_probe
        )
        eta = 1.0 / lipschitz
    else:
        lipschitz = float("nan")
        eta = float(settings.step_size)
    cols = {
        name: np.full(K + 1, np.nan)
        for name in (
            "loss",
            "grad_norm",
            "gradient_mapping_norm",
            "step",
            "on_boundary_fraction",
            "theta_emp_distance",
            "self_cost",
            "emp_cost",
            "local_lipschitz",
            "deployment_cost",
        )
    }
    updated = np.zeros(K + 1, dtype=bool)
    thetas = np.empty((K + 1, theta.size))
    prev_grad = None
    for k in range(K + 1):
        if update_theta_emp is not None and settings.tau > 0 and k > 0 and k % settings.tau == 0:
            theta_emp, distance = update_theta_emp(theta)
            updated[k] = True
            cols["theta_emp_distance"][k] = distance
        try:
            ev = _checked(objective(theta, theta_emp), k)
        except NumericalError as exc:
            partial = {"iter": np.arange(k), **{name: col[:k] for name, col in cols.items()}}
            partial["theta_emp_updated"] = updated[:k]
            for j in range(theta.size):
                partial[f"theta{j}"] = thetas[:k, j]
            raise RefineDiverged(str(exc), k, partial) from None
        grad = ev.gradient
        nxt = box.project(theta - eta * grad)
        thetas[k] = theta
        cols["loss"][k] = ev.value
        cols["self_cost"][k] = ev.self_cost
        cols["emp_cost"][k] = ev.emp_cost
        cols["grad_norm"][k] = np.linalg.norm(grad)
        cols["gradient_mapping_norm"][k] = np.linalg.norm(theta - nxt) / eta
        cols["on_boundary_fraction"][k] = box.on_boundary_fraction(theta)
        if prev_grad is not None:
            dist = np.linalg.norm(theta - thetas[k - 1])
            if dist > 0:
                cols["local_lipschitz"][k] = np.linalg.norm(grad - prev_grad) / dist
        if deployment_cost is not None:
            cols["deployment_cost"][k] = deployment_cost(theta)
        if k < K:
            cols["step"][k] = np.linalg.norm(nxt - theta)
            prev_grad = grad
            theta = nxt
        if progress is not None:
            progress(k, K)
    cols["bias"] = cols["deployment_cost"] - cols["loss"]
    trace = {"iter": np.arange(K + 1), **cols, "theta_emp_updated": updated}
    return RefineResult(theta=theta, step_size=eta, lipschitz_estimate=lipschitz, trace=trace, thetas=thetas)
