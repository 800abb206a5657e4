"""The step rules of the refine optimizer, one object each: how it steps, what step size it records, and the
form of Theorem 5's bound on its path. :data:`STEP_RULES` is the one list of them.

- ``lbfgs`` (the default): scipy's L-BFGS-B (a limited-memory quasi-Newton method with the box as its
  bounds, :func:`scipy.optimize.minimize`), on the exact gradient; its own loop
  (the loop of :mod:`.projected_gradient`, ``iterate_lbfgs``). No bound of Theorem 5's form.
- ``armijo``: projected gradient with backtracking along the projection arc, ``z(α) = Π(z − α g)``, accepted
  when ``f(z(α)) ≤ f(z) + σ gᵀ(z(α) − z)``; the bound with the smallest accepted step α_min.
- ``lipschitz``: ``η = 1/L̂_∇`` with L̂_∇ the largest of a few random gradient secants in Θ, the premise of
  Theorem 5 (the paper's rule, :data:`PAPER_RULE`; the ``@lipschitz`` reading of a method runs it).
- ``fixed``: a given step size η.
- ``adam``: Adam's moments with a projection after each step (DiffCtrl-style training). No descent guarantee,
  no bound.

A rule steps in the optimizer's scaled coordinates z (:mod:`.projected_gradient`); ``run`` below is that
module's one run of the optimizer (its z-projection, evaluations, trace and step-size record).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import ConfigError, NumericalError
from ..surrogates import SurrogateEvaluation
from .box import Box

__all__ = [
    "StepRule",
    "ConstantStep",
    "Lipschitz",
    "Fixed",
    "Armijo",
    "Adam",
    "Lbfgs",
    "STEP_RULES",
    "PAPER_RULE",
    "checked",
    "estimate_gradient_lipschitz",
]

#: ``objective(theta, theta_emp) -> SurrogateEvaluation``
Objective = Callable[[np.ndarray, np.ndarray], SurrogateEvaluation]


def checked(evaluation: SurrogateEvaluation, where: str) -> SurrogateEvaluation:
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
        ga = checked(objective(a, theta_emp), _ESTIMATE).gradient
        gb = checked(objective(b, theta_emp), _ESTIMATE).gradient
        dist = np.linalg.norm((b - a) / D)
        if dist > 0:
            best = max(best, float(np.linalg.norm(D * (gb - ga)) / dist))
    if best <= 0.0 or not np.isfinite(best):
        raise NumericalError("refine: could not estimate the gradient Lipschitz constant (flat or non-finite)")
    return best


class StepRule:
    """One step rule. ``name`` is its key in ``refine.optimizer.rule``; ``description`` says it in words (the
    report's).

    ``constant_step``: its step η is fixed for the run (the gradient mapping is measured from its own step, and
    η·L_path against the secants met on the path is reported); ``has_bound``: Theorem 5 has a bound of its form
    (:meth:`bound`); ``needs_step_size``: the config must give ``step_size``.
    """

    name = ""
    description = ""
    constant_step = False
    has_bound = True
    needs_step_size = False

    def prepare(self, run: Any, rng: np.random.Generator) -> None:
        """Anything the rule fixes before the first step (η of the constant-step rules)."""

    def new_state(self, z: np.ndarray) -> Any:
        """The rule's own state across one run's steps (Adam's moments), or None."""
        return None

    def planned_step(self, run: Any, z: np.ndarray, g: np.ndarray) -> np.ndarray | None:
        """A constant step's z⁺, taken before the stopping test (its gradient mapping is in the trace row)."""
        return None

    def step(self, run: Any, z, g, ev, state, accepted: int, planned):
        """The next iterate from z (gradient g in z): (z⁺, its evaluation or None), or None when no step lowers
        the objective (``no-decrease``). Records the step's gradient mapping and accepted step in the trace."""
        raise NotImplementedError

    def step_size(self, run: Any) -> float:
        """The step size the result records: η of the constant steps, α_min of Armijo, Adam's rate; NaN else."""
        return float("nan")

    def bound(self, loss: np.ndarray, step_size: float, sigma: float) -> np.ndarray:
        """Theorem 5's bound along the path for k = 0..K, L̃_best (the best iterate) standing in for L̃*."""
        return np.full(loss.size, np.nan)

    def minimize(self, run: Any, update_theta_emp, progress):
        """The run to its stopping rules: projected steps of this rule (L-BFGS-B has a loop of its own)."""
        return run.iterate(update_theta_emp, progress)


class ConstantStep(StepRule):
    """A constant step η: ``bound_k = 2 (L̃(θ0) − L̃_best) / (η k)``, the telescoped descent lemma, valid
    whenever η ≤ 1/L_∇ (a violation shows η exceeded 1/L_∇)."""

    constant_step = True

    def planned_step(self, run, z, g):
        z_next = run.project(z - run.eta * g)
        run.trace.set_last("gradient_mapping_norm", float(np.linalg.norm(z - z_next) / run.eta))
        return z_next

    def step(self, run, z, g, ev, state, accepted, planned):
        run.trace.set_last("accepted_step", run.eta)
        return planned, None

    def step_size(self, run) -> float:
        return run.eta

    def bound(self, loss, step_size, sigma):
        k = np.arange(loss.size, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return 2.0 * (loss[0] - float(np.nanmin(loss))) / (step_size * k)


class Lipschitz(ConstantStep):
    name = "lipschitz"
    description = "projected gradient with η = 1/L̂_∇"

    def prepare(self, run, rng):
        """η = 1/L̂ of the z-gradient: the step is in the coordinates it was measured in."""
        s = run.s
        run.lipschitz = estimate_gradient_lipschitz(
            run.objective,
            run.theta_emp,
            run.box,
            rng,
            s.lipschitz_samples,
            s.lipschitz_probe,
            s.lipschitz_probe_mode,
            scale=run.D,
        )
        run.evaluations += 2 * s.lipschitz_samples
        run.eta = 1.0 / float(run.lipschitz)


class Fixed(ConstantStep):
    name = "fixed"
    description = "projected gradient with a fixed step"
    needs_step_size = True

    def prepare(self, run, rng):
        if run.s.step_size is None:
            raise ConfigError("refine.optimizer.step_size: got null; expected a positive step size for rule: fixed")
        run.eta = float(run.s.step_size)


class Armijo(StepRule):
    """``bound_k = (L̃(θ0) − L̃_best) / (σ α_min k)``: each step accepted with ``L̃⁺ ≤ L̃ + σ gᵀ(z⁺ − z)``,
    which with the projection gives ``L̃ − L̃⁺ ≥ σ α_j ‖G_j‖²``; it holds for any L_∇ by the line search."""

    name = "armijo"
    description = "projected gradient with Armijo backtracking along the projection arc"

    def step(self, run, z, g, ev, state, accepted, planned):
        """Backtracking along the projection arc from α/β (the first: initial_step)."""
        s = run.s
        trial = run.alphas[-1] / s.beta if run.alphas else s.initial_step
        for _ in range(s.max_backtracks):
            z_try = run.project(z - trial * g)
            if np.array_equal(z_try, z):
                return None
            ev_try = run.trial_evaluate(z_try)
            if ev_try is not None and ev_try.value <= ev.value + s.sigma * float(g @ (z_try - z)):
                run.alphas.append(trial)
                run.trace.set_last("gradient_mapping_norm", float(np.linalg.norm(z - z_try) / trial))
                run.trace.set_last("accepted_step", trial)
                return z_try, ev_try
            trial *= s.beta
        return None

    def step_size(self, run) -> float:
        return min(run.alphas) if run.alphas else float("nan")

    def bound(self, loss, step_size, sigma):
        k = np.arange(loss.size, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return (loss[0] - float(np.nanmin(loss))) / (sigma * step_size * k)


class Adam(StepRule):
    name = "adam"
    description = "projected Adam"
    has_bound = False

    def new_state(self, z):
        return [np.zeros_like(z), np.zeros_like(z)]

    def step(self, run, z, g, ev, state, accepted, planned):
        s = run.s
        b1, b2 = s.betas
        state[0] = b1 * state[0] + (1 - b1) * g
        state[1] = b2 * state[1] + (1 - b2) * g * g
        t = accepted + 1
        direction = (state[0] / (1 - b1**t)) / (np.sqrt(state[1] / (1 - b2**t)) + 1e-12)
        z_next = run.project(z - s.learning_rate * direction)
        run.trace.set_last("gradient_mapping_norm", float(np.linalg.norm(z - z_next) / s.learning_rate))
        run.trace.set_last("accepted_step", s.learning_rate)
        return z_next, None

    def step_size(self, run) -> float:
        return run.s.learning_rate


class Lbfgs(StepRule):
    name = "lbfgs"
    description = "scipy's L-BFGS-B"
    has_bound = False  # its steps are quasi-Newton, not gradient steps

    def minimize(self, run, update_theta_emp, progress):
        return run.iterate_lbfgs(update_theta_emp, progress)


#: every step rule, by its name in ``refine.optimizer.rule`` (the default first)
STEP_RULES: dict[str, StepRule] = {rule.name: rule for rule in (Lbfgs(), Armijo(), Lipschitz(), Fixed(), Adam())}
#: the paper's rule (Algorithm 1: η = 1/L̂_∇), which the ``@lipschitz`` reading of a method runs
PAPER_RULE = Lipschitz.name
