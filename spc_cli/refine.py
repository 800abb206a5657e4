"""Refinement optimizers: Algorithm 1 (F-SPC), Remark 2 (U-SPC) and every other refine objective.

One loop, five step rules (``OptimizerSettings.rule``):

- ``lbfgs`` (the default): scipy's L-BFGS-B (a limited-memory quasi-Newton method with the box as its
  bounds, :func:`scipy.optimize.minimize`), on the exact gradient. A well-kept solver instead of a hand-written
  one: on the box-scaled surrogates it reaches the stopping test in tens to a few hundred evaluations where
  projected Armijo did not reach it in its budget (``make bench`` measures both).
- ``armijo``: projected gradient with backtracking along the projection arc,
  ``z(α) = Π(z − α g)``, accepted when ``f(z(α)) ≤ f(z) + σ gᵀ(z(α) − z)``; every accepted step
  lowers the objective. The first trial of an iteration is the last accepted α grown by 1/β.
- ``lipschitz``: ``η = 1/L̂_∇`` with L̂_∇ the largest of a few random gradient secants in Θ, the
  premise of Theorem 5 (the paper's rule; kept as the ablation ``<method>@lipschitz``).
- ``fixed``: a given step size.
- ``adam``: Adam's moments with a projection after each step (DiffCtrl-style training).

All of them work in scaled coordinates ``z = D⁻¹(θ − θ_start)``, D = diag(box half-widths)
(``scaling: box``) or D = I (``scaling: none``), so a parameter's units do not set its step.

How a run ends (:data:`STOP_REASONS`, one vocabulary for every rule; :func:`stop_counts` says which count):

- ``converged``: the projected-gradient norm in z, ``‖z − Π(z − ∇_z f)‖``, is ≤ ``tol`` × its start value;
- ``stationary``: the objective can no longer be lowered (it fell by less than ``min_relative_decrease`` of its
  magnitude over ``window`` iterations, or no trial step lowered it) **and** the projected gradient has fallen
  to ≤ ``stationary_factor`` × its start value: a stationary point of a non-smooth objective (DiffCtrl's
  active-set kinks) or one met to rounding; ``stop_detail`` says which test fired;
- ``unbounded``: the objective fell below −M·|f(θ⁰)| (M = ``unbounded_factor``): it has no minimum in Θ;
- ``stalled`` / ``no-decrease``: the first half of ``stationary`` without the second (not converged);
- ``iteration-limit`` / ``evaluation-limit``: the budget ended it (not converged).

(``diverged``, the model's controller destabilizing the true plant, is decided where the plant is flown.)

Reading of Remark 2 implemented here (U-SPC): every τ accepted iterations θ_emp is recomputed
by eq. (7) with θ^(0) replaced by the current iterate θ^(k); the residuals stay
those of eq. (5) at θ_TPC. The distance ‖θ_emp − θ^(k)‖ is recorded at every update; by
construction it is at rounding level (docs/design.md §4.1), which the trace shows. Under ``lbfgs`` each
update restarts the quasi-Newton memory (the objective changed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.stats
from scipy.optimize import minimize

from .errors import ConfigError, NumericalError, ShapeError
from .surrogates import SurrogateEvaluation, augmented_lagrangian, multiplier_update

__all__ = [
    "ROUNDING_PROBE_TRIGGER",
    "ROUNDING_PROBE_SIZE",
    "REPRODUCIBLE_RELATIVE",
    "AT_FLOOR_RELATIVE",
    "Box",
    "OptimizerSettings",
    "RefineResult",
    "RefineDiverged",
    "STEP_RULES",
    "STOP_REASONS",
    "stop_counts",
    "estimate_gradient_lipschitz",
    "optimize",
    "ConstrainedRun",
    "minimize_with_constraint",
    "paired_improvement_p_value",
    "projected_gradient_norm",
    "trust_region",
    "warm_start",
]

#: ``objective(theta, theta_emp) -> SurrogateEvaluation``
Objective = Callable[[np.ndarray, np.ndarray], SurrogateEvaluation]
STEP_RULES = ("lbfgs", "armijo", "lipschitz", "fixed", "adam")
#: every way a refine run can end, and whether its result counts (a verdict uses only those that do)
STOP_REASONS: dict[str, bool] = {
    "converged": True,
    "stationary": True,
    "unbounded": True,
    "diverged": True,
    "stalled": False,
    "no-decrease": False,
    "iteration-limit": False,
    "evaluation-limit": False,
}


def stop_counts(stop_reason: str) -> bool:
    """Whether a run that ended for ``stop_reason`` (a key of :data:`STOP_REASONS`) gives a result that counts."""
    if stop_reason not in STOP_REASONS:
        raise ValueError(f"unknown stop reason {stop_reason!r}; expected one of {', '.join(STOP_REASONS)}")
    return STOP_REASONS[stop_reason]


#: The rounding probe runs when η·(largest gradient secant on the path) exceeds this: beyond 2/L a
#: gradient step is no longer a contraction, and the iteration can amplify any perturbation.
ROUNDING_PROBE_TRIGGER = 2.0
#: Relative size of the probe's perturbation of the start and θ_emp: a few units in the last place.
ROUNDING_PROBE_SIZE = 1e-12
#: A number reproduces beyond rounding when the rounding probe moves it by at most this (relative); beyond it the
#: result is rounding-chaotic: reported, marked, and kept out of every verdict.
REPRODUCIBLE_RELATIVE = 1e-6
#: An objective within this share of its magnitude (the larger of |f| and its self cost) above its known floor
#: is at the floor: a minimizer, ``converged`` (the regret near θ_emp, whose gradient there is rounding). Near a
#: floor that a smooth objective attains, θ is fixed only to about √(this) relative, so it is far below
#: REPRODUCIBLE_RELATIVE²: at 1e-12, R-SPC stopped with θ known to ~1e-6 and its V moved by 2.9e-6 under
#: another BLAS kernel (linear-biased seed 0); at 1e-20 by 8e-10, for 9 % more evaluations.
AT_FLOOR_RELATIVE = 1e-20


@dataclass(frozen=True)
class Box:
    """The compact convex parameter set Θ = {lower ≤ θ ≤ upper} (Assumption 2).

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

    def at_bound(self, theta: np.ndarray) -> np.ndarray:
        """(p,) bool: the coordinates at a bound (to relative tolerance 1e-9 of the box width)."""
        tol = 1e-9 * np.maximum(self.upper - self.lower, 1.0)
        return (theta <= self.lower + tol) | (theta >= self.upper - tol)

    def on_boundary_fraction(self, theta: np.ndarray) -> float:
        """Share of coordinates at a bound."""
        return float(np.mean(self.at_bound(theta)))

    @property
    def width(self) -> np.ndarray:
        return self.upper - self.lower

    @property
    def half_widths(self) -> np.ndarray:
        """(p,) the box half-widths, 1 where a coordinate's box is a point: the unit of box-scaled coordinates."""
        half = 0.5 * self.width
        return np.where(half > 0, half, 1.0)


@dataclass(frozen=True)
class OptimizerSettings:
    """One refine optimizer (the ``refine.optimizer`` block of a config).

    Attributes
    ----------
    rule : lbfgs, armijo, lipschitz, fixed or adam (module docstring).
    scaling : ``box`` (z = D⁻¹(θ − θ_start), D the box half-widths) or ``none`` (z = θ − θ_start).
    max_iterations : accepted iterations at most (K).
    max_evaluations : objective evaluations at most (every call counts: line-search trials, probes).
    tol : ``converged`` when the gradient-mapping norm in z is ≤ tol × its value at the start.
    window, min_relative_decrease : the objective fell by less than this share of its magnitude over the last
        ``window`` accepted iterations (``window = 0``: never): ``stationary`` if the gradient test below also
        holds, else ``stalled``.
    stationary_factor : the gradient-mapping norm in z has fallen to ≤ this × its start value (the second
        half of ``stationary``).
    unbounded_factor : M: ``unbounded`` when the objective falls below −M·|f(θ⁰)|.
    memory : L-BFGS-B's number of stored correction pairs.
    sigma, beta : Armijo's sufficient-decrease constant σ ∈ (0, ½) and backtracking factor β ∈ (0, 1).
    initial_step : Armijo's first trial step (in z).
    max_backtracks : trials per iteration before ``no-decrease``.
    step_size : the fixed rule's step (in z).
    learning_rate, betas : Adam's step and moment decay rates (in z).
    lipschitz_samples, lipschitz_probe : the lipschitz rule's L̂_∇: random secant pairs and the secant
        length as a fraction of the box width; ``lipschitz_probe_mode`` ``per-coordinate`` scales each
        coordinate's displacement by its own width, ``isotropic`` uses the mean width for all (the
        first builds' probe).
    tau : θ_emp update period of U-SPC, in accepted iterations (0: never).
    """

    rule: str = "lbfgs"
    scaling: str = "box"
    max_iterations: int = 5000
    max_evaluations: int = 100_000
    tol: float = 1e-6
    window: int = 10
    min_relative_decrease: float = 1e-12
    stationary_factor: float = 1e-3
    unbounded_factor: float = 1e3
    memory: int = 30
    sigma: float = 1e-4
    beta: float = 0.5
    initial_step: float = 1.0
    max_backtracks: int = 40
    step_size: float | None = None
    learning_rate: float = 0.05
    betas: tuple[float, float] = (0.9, 0.999)
    lipschitz_samples: int = 8
    lipschitz_probe: float = 1e-2
    lipschitz_probe_mode: str = "per-coordinate"
    tau: int = 0

    def __post_init__(self) -> None:
        if self.rule not in STEP_RULES:
            raise ValueError(f"unknown step rule {self.rule!r}; expected one of {', '.join(STEP_RULES)}")
        if self.rule == "fixed" and (self.step_size is None or self.step_size <= 0):
            raise ValueError("the fixed rule needs a positive step_size")
        if self.max_evaluations < 1:
            raise ValueError(f"max_evaluations must be at least 1, not {self.max_evaluations}")
        if not self.unbounded_factor > 0:
            raise ValueError(f"unbounded_factor (M) must be positive, not {self.unbounded_factor}")


@dataclass
class RefineResult:
    """Output of :func:`optimize`.

    Attributes
    ----------
    theta : (p,) final iterate.
    step_size : η of the lipschitz and fixed rules (θ units for lipschitz with scaling none); for
        armijo the smallest accepted step α_min (z units), for adam the learning rate.
    lipschitz_estimate : L̂_∇ (NaN unless the lipschitz rule estimated it).
    stop_reason : a key of :data:`STOP_REASONS`.
    evaluations : objective evaluations spent.
    stop_detail : which test ended the run, with its numbers (one line).
    trace : column name -> (K+1,) array; row k describes the k-th accepted iterate.
    thetas : (K+1, p) the iterates.
    scale : (p,) D, the scaling of z.
    last_step : the last accepted Armijo step (a warm start for a following run), NaN for the other rules.
    steps : accepted iterations (the trace has one more row, the start).
    """

    theta: np.ndarray
    step_size: float
    lipschitz_estimate: float
    stop_reason: str
    evaluations: int
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    thetas: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    scale: np.ndarray | None = None
    last_step: float = float("nan")
    steps: int = 0
    stop_detail: str = ""
    #: the stop reason of every inner run (rounds, starts), in order; empty for a single run
    inner_reasons: tuple[str, ...] = ()

    @property
    def counts(self) -> bool:
        """Whether the result counts: its own stop reason does, and so does every inner run's."""
        reasons = self.inner_reasons or (self.stop_reason,)
        return all(stop_counts(reason) for reason in reasons)

    @property
    def no_minimum(self) -> bool:
        """Whether the result is that the objective has no minimum in Θ: the run ended ``unbounded`` (rounds:
        every round did, an on-policy method's flights possibly ``diverged`` after it). The θ it stopped at is
        only where its path crossed the threshold; the finding itself is the result."""
        reasons = self.inner_reasons or (self.stop_reason,)
        return "unbounded" in reasons and all(reason in ("unbounded", "diverged") for reason in reasons)


class RefineDiverged(NumericalError):
    """The loss or gradient became non-finite; carries the trace of the iterations before it."""

    def __init__(self, message: str, iteration: int, trace: dict[str, np.ndarray]):
        super().__init__(message)
        self.iteration = iteration
        self.trace = trace


def _checked(evaluation: SurrogateEvaluation, where: str) -> SurrogateEvaluation:
    """The evaluation, or NumericalError naming ``where`` (an iteration, or the Lipschitz estimate) if it is not finite."""
    if not (np.isfinite(evaluation.value) and np.all(np.isfinite(evaluation.gradient))):
        raise NumericalError(f"refine: non-finite loss or gradient {where}")
    return evaluation


_ESTIMATE = "while estimating the gradient Lipschitz constant (the lipschitz step rule)"


def estimate_gradient_lipschitz(
    objective: Objective,
    theta_emp: np.ndarray,
    box: Box,
    rng: np.random.Generator,
    samples: int,
    probe: float,
    mode: str = "per-coordinate",
    scale: np.ndarray | None = None,
) -> float:
    """L̂_∇: the largest gradient secant ``‖∇L(a) − ∇L(b)‖ / ‖a − b‖`` over random short pairs in Θ.

    With ``scale`` D (p,), the secant of the gradient in z = D⁻¹θ, ``‖D(∇L(a) − ∇L(b))‖ / ‖D⁻¹(a − b)‖``:
    the constant of the coordinates the optimizer steps in (D = 1: θ's own).

    ``a`` is uniform in the box, ``b = Π(a + h ⊙ d)`` with d a random unit direction and
    ``h = probe × width`` per coordinate (``per-coordinate``) or ``probe × mean width`` for every
    coordinate (``isotropic``, which on badly scaled parameters steps far out of the narrow
    coordinates' boxes). A lower estimate of the constant L_∇ of Proposition 4 over Θ.
    """
    h = probe * (box.width if mode == "per-coordinate" else float(np.mean(box.width)))
    D = np.ones_like(box.lower) if scale is None else scale
    best = 0.0
    for _ in range(samples):
        a = box.lower + rng.random(box.lower.shape) * box.width
        d = rng.standard_normal(a.shape)
        b = box.project(a + h * d / np.linalg.norm(d))
        ga = _checked(objective(a, theta_emp), _ESTIMATE).gradient
        gb = _checked(objective(b, theta_emp), _ESTIMATE).gradient
        dist = np.linalg.norm((b - a) / D)
        if dist > 0:
            best = max(best, float(np.linalg.norm(D * (gb - ga)) / dist))
    if best <= 0.0 or not np.isfinite(best):
        raise NumericalError("refine: could not estimate the gradient Lipschitz constant (flat or non-finite)")
    return best


_COLUMNS = (
    "loss",
    "grad_norm",
    "gradient_mapping_norm",
    "gradient_mapping_z",
    "step",
    "accepted_step",
    "evaluations",
    "displacement_box",
    "on_boundary_fraction",
    "theta_emp_distance",
    "self_cost",
    "emp_cost",
    "local_lipschitz",
    "deployment_cost",
)


class _Trace:
    """Rows of the accepted iterates, grown as the loop goes (its length is not known in advance)."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {name: [] for name in _COLUMNS}
        self.updated: list[bool] = []
        self.thetas: list[np.ndarray] = []

    def add(self, theta, updated, **values) -> None:
        for name in _COLUMNS:
            self.rows[name].append(values.get(name, np.nan))
        self.updated.append(updated)
        self.thetas.append(np.array(theta, dtype=float))

    def set_last(self, name: str, value: float) -> None:
        self.rows[name][-1] = value

    def columns(self) -> dict[str, np.ndarray]:
        cols = {name: np.array(values, dtype=float) for name, values in self.rows.items()}
        out = {"iter": np.arange(len(self.updated)), **cols, "theta_emp_updated": np.array(self.updated, dtype=bool)}
        out["bias"] = out["deployment_cost"] - out["loss"]
        return out

    def partial(self) -> dict[str, np.ndarray]:
        out = self.columns()
        for j, col in enumerate(np.array(self.thetas).T if self.thetas else []):
            out[f"theta{j}"] = col
        return out


def _scale(box: Box, scaling: str) -> np.ndarray:
    """D: the box half-widths, or ones."""
    return np.ones_like(box.lower) if scaling == "none" else box.half_widths


def optimize(
    objective: Objective,
    theta0: np.ndarray,
    theta_emp: np.ndarray,
    box: Box,
    settings: OptimizerSettings,
    rng: np.random.Generator,
    update_theta_emp: Callable[[np.ndarray], tuple[np.ndarray, float]] | None = None,
    deployment_cost: Callable[[np.ndarray], float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RefineResult:
    """Minimize ``objective(θ, θ_emp)`` over Θ from θ0 by the configured rule, with diagnostics.

    Parameters
    ----------
    objective : ``(θ, θ_emp) -> SurrogateEvaluation``.
    theta0 : (p,) start θ^(0) (projected onto Θ).
    theta_emp : (p,) initial auxiliary parameter.
    box : Θ.
    settings : rule, scaling, stopping rule, τ.
    rng : used only for the L̂_∇ estimate of the lipschitz rule.
    update_theta_emp : for U-SPC, ``θ -> (θ_emp_new, ‖θ_emp_new − θ‖)``, called after every
        τ accepted iterations.
    deployment_cost : optional ``θ -> V(θ)`` (Definition 1); an analytical reference the
        algorithm never uses, recorded for the theory diagnostics.
    progress : optional ``(k, K)`` callback.

    Returns
    -------
    RefineResult. Trace columns: iter, loss, grad_norm, gradient_mapping_norm (of the step the
    rule took, ``‖z − z⁺‖/η``; with scaling none ``‖θ − θ⁺‖/η``), gradient_mapping_z (unit step in z: the stopping
    measure), step (‖θ⁺ − θ‖), accepted_step (α or η), evaluations (cumulative), displacement_box
    (‖z‖∞: θ's displacement from the start in box half-widths), on_boundary_fraction,
    theta_emp_updated, theta_emp_distance, self_cost, emp_cost, local_lipschitz, deployment_cost, bias.
    """
    run = _Optimization(objective, theta0, theta_emp, box, settings, deployment_cost)
    run.updates_scheduled = update_theta_emp is not None and settings.tau > 0
    if settings.rule == "lbfgs":
        return run.iterate_lbfgs(update_theta_emp, progress)
    run.choose_step_size(rng)
    return run.iterate(update_theta_emp, progress)


class _Unbounded(Exception):
    """Raised out of scipy's solver at an evaluation below the unbounded threshold (its point and evaluation)."""

    def __init__(self, z: np.ndarray, evaluation: SurrogateEvaluation):
        super().__init__("the objective fell below the unbounded threshold")
        self.z, self.evaluation = z, evaluation


@dataclass
class _LbfgsState:
    """What L-BFGS-B's callback carries between iterations: the iterate, its counters, the last evaluation."""

    z: np.ndarray
    ev: SurrogateEvaluation
    accepted: int = 0
    last_update: int = 0
    updated: bool = False
    distance: float = float("nan")
    gm: float = float("nan")
    previous: tuple[np.ndarray, np.ndarray] | None = None
    last: tuple[np.ndarray, SurrogateEvaluation] | None = None
    ended: tuple[str, str] | None = None
    #: L-BFGS-B restarts after a failed line search, and the iteration of the last one
    restarts: int = 0
    restarted_at: int = 0


class _Optimization:
    """One run of :func:`optimize`: the box-scaled coordinates z = D⁻¹(θ − origin), the trace, the counters.

    The origin is θ_start when scaled; unscaled, z is θ itself, so the lipschitz rule takes exactly the steps
    Π(θ − η∇L) of Algorithm 1 (bit for bit, as the first builds did).
    """

    def __init__(self, objective, theta0, theta_emp, box: Box, settings: OptimizerSettings, deployment_cost):
        self.objective, self.theta_emp, self.box, self.s = objective, theta_emp, box, settings
        self.deployment_cost = deployment_cost
        self.start = box.project(np.asarray(theta0, dtype=float))
        self.D = _scale(box, settings.scaling)
        self.origin = self.start if settings.scaling == "box" else np.zeros_like(self.start)
        self.z_lo, self.z_hi = (box.lower - self.origin) / self.D, (box.upper - self.origin) / self.D
        self.evaluations = 0
        self.trace = _Trace()
        self.eta: float = float("nan")
        self.lipschitz: float | None = None
        self.alphas: list[float] = []
        #: θ_emp updates every τ iterations are to come in this run (set by :func:`optimize`): the objective will change
        self.updates_scheduled = False

    def theta_of(self, z):
        return self.origin + self.D * z if self.s.scaling == "box" else z

    def project(self, z):
        return np.clip(z, self.z_lo, self.z_hi)

    def evaluate(self, z, k):
        self.evaluations += 1
        try:
            return _checked(self.objective(self.theta_of(z), self.theta_emp), f"at iteration {k}")
        except NumericalError as exc:
            raise RefineDiverged(str(exc), k, self.trace.partial()) from None

    def trial_evaluate(self, z):
        """A line-search trial; a non-finite one (the model left where the objective is defined) is rejected."""
        self.evaluations += 1
        try:
            ev = self.objective(self.theta_of(z), self.theta_emp)
        except NumericalError:
            return None
        return ev if np.isfinite(ev.value) and np.all(np.isfinite(ev.gradient)) else None

    def choose_step_size(self, rng) -> None:
        """η of the constant-step rules: 1/L̂ for lipschitz (L̂ of the z-gradient: the step is in the
        coordinates it was measured in), the configured step for fixed."""
        s = self.s
        if s.rule == "lipschitz":
            self.lipschitz = estimate_gradient_lipschitz(
                self.objective,
                self.theta_emp,
                self.box,
                rng,
                s.lipschitz_samples,
                s.lipschitz_probe,
                s.lipschitz_probe_mode,
                scale=self.D,
            )
            self.evaluations += 2 * s.lipschitz_samples
            self.eta = 1.0 / float(self.lipschitz)
        elif s.rule == "fixed":
            if s.step_size is None:
                raise ConfigError("refine.optimizer.step_size: got null; expected a positive step size for rule: fixed")
            self.eta = float(s.step_size)

    def record(self, z, theta, ev, gm_z, updated, distance, previous) -> None:
        """One row of the trace for the accepted iterate z = θ's coordinates (``previous``: the last (∇L, θ) or None)."""
        D = self.D
        local = np.nan  # the secant of the z-gradient since the last iterate (θ's own when unscaled)
        if previous is not None:
            prev_grad_theta, prev_theta = previous
            dist = np.linalg.norm((theta - prev_theta) / D)
            if dist > 0:
                local = float(np.linalg.norm(D * (ev.gradient - prev_grad_theta)) / dist)
        self.trace.add(
            theta,
            updated,
            loss=ev.value,
            grad_norm=float(np.linalg.norm(ev.gradient)),
            gradient_mapping_z=gm_z,
            evaluations=self.evaluations,
            displacement_box=float(np.max(np.abs((theta - self.start) / self.box.half_widths))) if z.size else 0.0,
            on_boundary_fraction=self.box.on_boundary_fraction(theta),
            theta_emp_distance=distance if updated else np.nan,
            self_cost=ev.self_cost,
            emp_cost=ev.emp_cost,
            local_lipschitz=local,
            deployment_cost=self.deployment_cost(theta) if self.deployment_cost is not None else np.nan,
        )

    def stalled(self, accepted: int, last_update: int) -> float | None:
        """The objective's relative decrease over the window when it is ≤ min_relative_decrease, else None (within
        one objective: a θ_emp update changes it, so the window counts from the last one)."""
        s, losses = self.s, self.trace.rows["loss"]
        if s.window > 0 and accepted - last_update >= s.window:
            old = losses[-1 - s.window]
            decrease = (old - losses[-1]) / max(abs(old), 1e-300)
            if decrease <= s.min_relative_decrease:
                return float(decrease)
        return None

    def stationary_or(
        self, reason: str, gm_z: float, gm_z0: float, what: str, at_start: bool = False
    ) -> tuple[str, str]:
        """``stationary`` when the projected gradient has also fallen by ``stationary_factor``, else ``reason``.

        ``at_start``: no step at all lowered the objective from the start (a descent direction with steps down
        to rounding size): the start itself is stationary to rounding, whatever its gradient's size.
        """
        if at_start:
            return "stationary", f"{what}, from the start: the start is stationary to rounding"
        ratio = gm_z / gm_z0 if gm_z0 > 0 else 0.0
        fallen = ratio <= self.s.stationary_factor
        detail = f"{what}; projected gradient {ratio:.1e} × its start ({'≤' if fallen else '>'} {self.s.stationary_factor:g})"
        return ("stationary" if fallen else reason), detail

    def stop_test(self, accepted, last_update, gm_z, gm_z0, ev, f0) -> tuple[str, str] | None:
        """(stop reason, detail) when a stopping rule holds at this iterate ``ev``, else None (module docstring)."""
        s, value = self.s, ev.value
        if gm_z <= s.tol * gm_z0:
            ratio = gm_z / gm_z0 if gm_z0 > 0 else 0.0
            return "converged", f"projected gradient {ratio:.1e} × its start (≤ tol {s.tol:g})"
        at_floor = ev.floor is not None and value - ev.floor <= AT_FLOOR_RELATIVE * max(
            abs(value), abs(ev.self_cost), 1e-300
        )
        if at_floor and not self.updates_scheduled:  # (a θ_emp update to come changes the objective and its floor)
            return "converged", f"objective {value:.3g} at its known lower bound {ev.floor:g} (a minimizer)"
        if value < -s.unbounded_factor * abs(f0):
            return (
                "unbounded",
                f"objective {value:.4g} < −{s.unbounded_factor:g} × |f(θ⁰)| = {-s.unbounded_factor * abs(f0):.4g}",
            )
        if accepted >= s.max_iterations:
            return "iteration-limit", f"{accepted} iterations (max_iterations)"
        if self.evaluations >= s.max_evaluations:
            return "evaluation-limit", f"{self.evaluations} evaluations (max_evaluations)"
        decrease = self.stalled(accepted, last_update)
        if decrease is not None:
            what = f"relative decrease {decrease:.1e} over {s.window} iterations (≤ {s.min_relative_decrease:g})"
            return self.stationary_or("stalled", gm_z, gm_z0, what)
        return None

    def armijo_step(self, z, g, ev, alpha):
        """Backtracking along the projection arc from α/β (the first: initial_step); (α, z⁺, L(z⁺)) or None."""
        s = self.s
        trial = alpha / s.beta if self.alphas else s.initial_step
        for _ in range(s.max_backtracks):
            z_try = self.project(z - trial * g)
            if np.array_equal(z_try, z):
                return None
            ev_try = self.trial_evaluate(z_try)
            if ev_try is not None and ev_try.value <= ev.value + s.sigma * float(g @ (z_try - z)):
                return trial, z_try, ev_try
            trial *= s.beta
        return None

    def iterate(self, update_theta_emp, progress) -> RefineResult:
        """Accepted steps of the rule until a stopping rule holds; the result with its trace."""
        s, K, trace = self.s, self.s.max_iterations, self.trace
        z = (self.start - self.origin) / self.D
        ev = self.evaluate(z, 0)
        f0 = ev.value
        alpha = s.initial_step
        m1 = np.zeros_like(z)
        m2 = np.zeros_like(z)
        gm_z0 = None
        stop, detail = "iteration-limit", ""
        previous = None
        accepted, updated, distance, last_update = 0, False, np.nan, 0
        while True:
            theta = self.theta_of(z)
            g = self.D * ev.gradient  # ∇_z f
            gm_z = float(np.linalg.norm(z - self.project(z - g)))
            gm_z0 = gm_z if gm_z0 is None else gm_z0
            self.record(z, theta, ev, gm_z, updated, distance, previous)
            if progress is not None:
                progress(accepted, K)
            if s.rule in ("lipschitz", "fixed"):  # the rule's own step, from which its gradient mapping is measured
                z_next = self.project(z - self.eta * g)
                trace.set_last("gradient_mapping_norm", float(np.linalg.norm(z - z_next) / self.eta))
            ended = self.stop_test(accepted, last_update, gm_z, gm_z0, ev, f0)
            if ended is not None:
                stop, detail = ended
                break
            ev_next = None
            if s.rule == "armijo":
                found = self.armijo_step(z, g, ev, alpha)
                if found is None:
                    stop, detail = self.stationary_or(
                        "no-decrease", gm_z, gm_z0, "no trial step lowered the objective", at_start=accepted == 0
                    )
                    break
                alpha, z_next, ev_next = found
                self.alphas.append(alpha)
                trace.set_last("gradient_mapping_norm", float(np.linalg.norm(z - z_next) / alpha))
                trace.set_last("accepted_step", alpha)
            elif s.rule == "adam":
                b1, b2 = s.betas
                m1 = b1 * m1 + (1 - b1) * g
                m2 = b2 * m2 + (1 - b2) * g * g
                t = accepted + 1
                direction = (m1 / (1 - b1**t)) / (np.sqrt(m2 / (1 - b2**t)) + 1e-12)
                z_next = self.project(z - s.learning_rate * direction)
                trace.set_last("gradient_mapping_norm", float(np.linalg.norm(z - z_next) / s.learning_rate))
                trace.set_last("accepted_step", s.learning_rate)
            else:
                trace.set_last("accepted_step", self.eta)
            trace.set_last("step", float(np.linalg.norm(self.theta_of(z_next) - theta)))
            previous = (ev.gradient, theta)
            z = z_next
            accepted += 1
            updated = update_theta_emp is not None and s.tau > 0 and accepted % s.tau == 0
            if updated and update_theta_emp is not None:
                self.theta_emp, distance = update_theta_emp(self.theta_of(z))
                last_update = accepted
                ev_next = None  # the objective changed: evaluate the new one at the iterate
            ev = ev_next if ev_next is not None else self.evaluate(z, accepted)
        if progress is not None:
            progress(K, K)
        return self.result(stop, accepted, detail)

    def iterate_lbfgs(self, update_theta_emp, progress) -> RefineResult:
        """L-BFGS-B (scipy) in z with Θ's bounds, to this module's stopping rules; one trace row per iteration.

        scipy's own tests are off (``ftol = gtol = 0``): the run ends on :meth:`stop_test` at scipy's callback, on
        an objective below the unbounded threshold at any evaluation, or when scipy can lower the objective no
        further (``stationary`` or ``no-decrease`` by the gradient test). A θ_emp update (U-SPC, every τ
        iterations) changes the objective: the solver restarts from the iterate with an empty memory. So does a
        failed line search while the projected gradient has not fallen (the quasi-Newton model, not the descent,
        failed: a kink, a stale curvature pair), as long as the previous restart accepted an iteration; a
        restart that accepts none ends the run as ``no-decrease``.
        """
        s, K = self.s, self.s.max_iterations
        z = (self.start - self.origin) / self.D
        ev = self.evaluate(z, 0)
        f0 = ev.value
        st = _LbfgsState(z=z, ev=ev)
        self.lbfgs_record(st)
        gm0 = st.gm
        ended = self.stop_test(0, 0, st.gm, gm0, ev, f0)
        bounds = list(zip(self.z_lo, self.z_hi, strict=True))

        def fun(x):
            ev_x = self.trial_evaluate(x)
            if ev_x is None:  # the model left where the objective is defined: a line search backs off
                return np.inf, np.zeros_like(x)
            st.last = (x.copy(), ev_x)
            if ev_x.value < -s.unbounded_factor * abs(f0):
                raise _Unbounded(x.copy(), ev_x)
            return ev_x.value, self.D * ev_x.gradient

        def callback(intermediate_result):
            x = np.asarray(intermediate_result.x, dtype=float).copy()
            last_x, last_ev = st.last if st.last is not None else (None, None)
            ev_x = last_ev if last_x is not None and np.array_equal(last_x, x) else self.evaluate(x, st.accepted + 1)
            st.accepted += 1
            st.z, st.ev, st.updated = x, ev_x, False
            if update_theta_emp is not None and self.updates_scheduled and st.accepted % s.tau == 0:
                self.theta_emp, st.distance = update_theta_emp(self.theta_of(x))
                st.last_update, st.updated = st.accepted, True
                st.ev = self.evaluate(x, st.accepted)  # the objective changed: evaluate the new one at the iterate
            self.lbfgs_record(st)
            if progress is not None:
                progress(st.accepted, K)
            st.ended = self.stop_test(st.accepted, st.last_update, st.gm, gm0, st.ev, f0)
            if st.ended is not None or st.updated:
                raise StopIteration

        while ended is None:
            st.last = (st.z.copy(), st.ev)
            try:
                out = minimize(
                    fun,
                    st.z,
                    jac=True,
                    method="L-BFGS-B",
                    bounds=bounds,
                    callback=callback,
                    options={
                        "maxiter": K - st.accepted + 1,
                        "maxfun": max(s.max_evaluations - self.evaluations, 1),
                        "ftol": 0.0,
                        "gtol": 0.0,
                        "maxcor": s.memory,
                    },
                )
            except _Unbounded as found:
                st.z, st.ev, st.updated = found.z, found.evaluation, False
                st.accepted += 1
                self.lbfgs_record(st)
                ended = self.stop_test(st.accepted, st.last_update, st.gm, gm0, st.ev, f0)
                break
            if st.ended is not None:
                ended = st.ended
            elif not st.updated:  # scipy ended by itself: no lower point, or its own budget
                if out.status == 1:
                    ended = ("evaluation-limit", f"{self.evaluations} evaluations (max_evaluations)")
                else:
                    ended = self.stationary_or(
                        "no-decrease", st.gm, gm0, f"L-BFGS-B: {out.message}", at_start=st.accepted == 0
                    )
                    if ended[0] == "no-decrease" and st.accepted > st.restarted_at:
                        # the quasi-Newton model failed, not the descent (a kink of a non-smooth objective, a
                        # stale curvature pair): restart from the iterate with an empty memory, as long as the
                        # last restart made progress
                        st.restarts += 1
                        st.restarted_at = st.accepted
                        ended = None
        if ended is not None and st.restarts:
            ended = (ended[0], f"{ended[1]} (after {st.restarts} restart{'s' if st.restarts > 1 else ''} of L-BFGS-B)")
        if progress is not None:
            progress(K, K)
        stop, detail = ended if ended is not None else ("iteration-limit", "")
        return self.result(stop, st.accepted, detail)

    def lbfgs_record(self, st: _LbfgsState) -> None:
        """The trace row of L-BFGS-B's iterate ``st.z`` (its gradient mapping is the unit-step one in z)."""
        theta = self.theta_of(st.z)
        g = self.D * st.ev.gradient
        st.gm = float(np.linalg.norm(st.z - self.project(st.z - g)))
        if st.previous is not None:
            self.trace.set_last("step", float(np.linalg.norm(theta - st.previous[1])))
        self.record(st.z, theta, st.ev, st.gm, st.updated, st.distance, st.previous)
        self.trace.set_last("gradient_mapping_norm", st.gm)
        st.previous = (st.ev.gradient, theta)

    def result(self, stop: str, accepted: int, detail: str = "") -> RefineResult:
        s, alphas = self.s, self.alphas
        rule_step = {
            "armijo": min(alphas) if alphas else float("nan"),
            "adam": s.learning_rate,
            "lbfgs": float("nan"),
        }.get(s.rule, self.eta)
        thetas = np.array(self.trace.thetas)
        return RefineResult(
            theta=thetas[-1],
            step_size=rule_step,
            lipschitz_estimate=float("nan") if self.lipschitz is None else float(self.lipschitz),
            stop_reason=stop,
            evaluations=self.evaluations,
            trace=self.trace.columns(),
            thetas=thetas,
            scale=self.D,
            last_step=alphas[-1] if alphas else float("nan"),
            steps=accepted,
            stop_detail=detail,
        )


def warm_start(settings: OptimizerSettings, rounds: list[RefineResult]) -> OptimizerSettings:
    """The settings of a run that continues ``rounds``: Armijo's first trial step is the step the last round
    accepted last (the settings unchanged before the first round, or when that round took no Armijo step)."""
    if not rounds or not np.isfinite(rounds[-1].last_step):
        return settings
    return replace(settings, initial_step=rounds[-1].last_step)


@dataclass
class ConstrainedRun:
    """Output of :func:`minimize_with_constraint`.

    Attributes
    ----------
    rounds : one RefineResult per multiplier round (the last one's θ is the solution).
    constraint_value : g at the solution; multiplier : λ after the last update; penalty : μ at the end.
    met : g ≤ the feasibility tolerance.
    complementary : the rounds stopped feasible and complementary (λ = 0 or |g| ≤ the tolerance), not at the
        round limit.
    stationarity : the Lagrangian's projected gradient, :func:`projected_gradient_norm` of ∇f + λ∇g at the
        solution, as a share of f's at the start.
    kkt : the KKT test held: complementary, and stationary (stationarity ≤ the optimizer's ``stationary_factor``).
    """

    rounds: list[RefineResult]
    constraint_value: float
    multiplier: float
    penalty: float
    met: bool
    complementary: bool
    stationarity: float
    kkt: bool


def projected_gradient_norm(gradient: np.ndarray, theta: np.ndarray, box: Box, scale: np.ndarray) -> float:
    """‖z − Π(z − ∇_z f)‖ at ``theta`` in box-scaled coordinates (z = D⁻¹θ, D = ``scale``, ∇_z f = D ∇f): the
    unit-step projected gradient the optimizer's stopping rules measure. ``gradient``, ``theta``, ``scale``: (p,)."""
    step = np.clip(-scale * gradient, (box.lower - theta) / scale, (box.upper - theta) / scale)
    return float(np.linalg.norm(step))


def minimize_with_constraint(
    objective: Callable[[np.ndarray], SurrogateEvaluation],
    constraint: Callable[[np.ndarray], tuple[float, np.ndarray]],
    theta0: np.ndarray,
    box: Box,
    settings: OptimizerSettings,
    rng: np.random.Generator,
    penalty: float = 10.0,
    max_rounds: int = 6,
    feasibility_tol: float = 1e-4,
    deployment_cost: Callable[[np.ndarray], float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ConstrainedRun:
    """``min f(θ) s.t. g(θ) ≤ 0`` over Θ by augmented-Lagrangian rounds (Powell–Hestenes–Rockafellar).

    Each round minimizes L_A(·; λ, μ) (:func:`~spc_cli.surrogates.augmented_lagrangian`) by :func:`optimize` to
    its stopping rule from the previous round's θ, then λ ← max(0, λ + μ g(θ)); μ grows tenfold when a round
    does not cut the violation max(g, 0) by 4. Stops when g ≤ ``feasibility_tol`` and λ = 0 or |g| ≤ the
    tolerance (feasibility and complementary slackness; stationarity is the inner stopping rule's), or after
    ``max_rounds``. The KKT test at that point also asks stationarity of the Lagrangian f + λg in Θ: its projected
    gradient (:func:`projected_gradient_norm`, λ the updated multiplier) at most ``stationary_factor`` × f's at the
    start, the optimizer's own "fallen by a stated factor"; a solution that fails it is not ``kkt``.

    Parameters
    ----------
    objective : θ -> f and ∇f; constraint : θ -> (g, ∇g (p,)); the rest as for :func:`optimize`.
    """
    if max_rounds < 1:
        raise ValueError(f"minimize_with_constraint: max_rounds must be at least 1, not {max_rounds}")
    state = {"multiplier": 0.0, "penalty": penalty}
    scale = _scale(box, settings.scaling)
    start = box.project(np.asarray(theta0, dtype=float))
    start_gradient = projected_gradient_norm(objective(start).gradient, start, box, scale)

    def lagrangian(theta, _emp):
        g, dg = constraint(theta)
        return augmented_lagrangian(objective(theta), g, dg, state["multiplier"], state["penalty"])

    theta, violation, complementary = theta0, np.inf, False
    rounds: list[RefineResult] = []
    for r in range(max_rounds):
        res = optimize(
            lagrangian, theta, theta, box, warm_start(settings, rounds), rng, deployment_cost=deployment_cost
        )
        rounds.append(res)
        theta = res.theta
        g = float(constraint(theta)[0])
        state["multiplier"] = multiplier_update(state["multiplier"], state["penalty"], g)
        if progress is not None:
            progress(r + 1, max_rounds)
        if g <= feasibility_tol and (state["multiplier"] == 0.0 or -g <= feasibility_tol):
            complementary = True
            break
        if max(g, 0.0) > 0.25 * violation:
            state["penalty"] *= 10.0
        violation = max(g, 0.0)
    lagrangian_gradient = objective(theta).gradient + state["multiplier"] * constraint(theta)[1]
    stationarity = projected_gradient_norm(lagrangian_gradient, theta, box, scale) / max(start_gradient, 1e-300)
    kkt = complementary and stationarity <= settings.stationary_factor
    met = bool(g <= feasibility_tol)
    return ConstrainedRun(rounds, g, state["multiplier"], state["penalty"], met, complementary, stationarity, kkt)


def paired_improvement_p_value(candidate: np.ndarray, incumbent: np.ndarray) -> float:
    """The p-value of a one-sided paired t-test that ``candidate``'s mean cost is below ``incumbent``'s.

    Both (K,) are costs of the same K flights (common random numbers: the same initial states and noise),
    so the test is on the K differences d = candidate − incumbent (scipy's ``ttest_rel``, ``alternative =
    'less'``). A flight the candidate diverged on (+inf) and the incumbent did not makes it worse (p = 1); one
    only the incumbent diverged on is a win (p = 0 when the candidate is finite everywhere). Identical costs give
    p = 1, differences of one sign and no spread p = 0 (below) or 1.
    """
    candidate, incumbent = np.asarray(candidate, dtype=float), np.asarray(incumbent, dtype=float)
    if candidate.shape != incumbent.shape or candidate.ndim != 1 or candidate.size < 2:
        raise ValueError(
            f"a paired test needs two (K,) cost arrays with K ≥ 2; got {candidate.shape}, {incumbent.shape}"
        )
    if not np.all(np.isfinite(candidate)):
        return 1.0
    if not np.all(np.isfinite(incumbent)):
        return 0.0
    d = candidate - incumbent
    if np.ptp(d) == 0.0:
        return 0.0 if d[0] < 0 else 1.0
    return float(scipy.stats.ttest_rel(candidate, incumbent, alternative="less").pvalue)


def trust_region(box: Box, center: np.ndarray, radius: float) -> Box:
    """Θ ∩ {θ : |θ − center| ≤ radius · D} in box-scaled coordinates (D: Θ's half-widths), entry by entry."""
    reach = radius * box.half_widths
    return Box(np.maximum(box.lower, center - reach), np.minimum(box.upper, center + reach))
