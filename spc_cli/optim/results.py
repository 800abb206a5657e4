"""What a run of the refine optimizer returns, how it can end, and which ends give a result that counts.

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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import NumericalError

__all__ = [
    "STOP_REASONS",
    "stop_counts",
    "ROUNDING_PROBE_TRIGGER",
    "ROUNDING_PROBE_SIZE",
    "REPRODUCIBLE_RELATIVE",
    "PROBE_MARGIN",
    "ROUNDING_CHAOTIC_ABOVE",
    "AT_FLOOR_RELATIVE",
    "RefineResult",
    "RefineDiverged",
]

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
#: The probe's one rerun estimates how far another machine's rounding moves a number only to within a few times
#: (the Gymnasium cart-pole, seed 0, its whole run under the Prescott kernel against this one: up to 2.8× the
#: probe's change), so a number is marked rounding-chaotic when the probe moved it by more than this share of
#: REPRODUCIBLE_RELATIVE: a number that counts then stays within REPRODUCIBLE_RELATIVE on another machine.
PROBE_MARGIN = 10.0
ROUNDING_CHAOTIC_ABOVE = REPRODUCIBLE_RELATIVE / PROBE_MARGIN
#: An objective within this share of its magnitude (the larger of |f| and its self cost) above its known floor
#: is at the floor: a minimizer, ``converged`` (the regret near θ_emp, whose gradient there is rounding). Near a
#: floor that a smooth objective attains, θ is fixed only to about √(this) relative, so it is far below
#: REPRODUCIBLE_RELATIVE²: at 1e-12, R-SPC stopped with θ known to ~1e-6 and its V moved by 2.9e-6 under
#: another BLAS kernel (linear-biased seed 0); at 1e-20 by 8e-10, for 9 % more evaluations.
AT_FLOOR_RELATIVE = 1e-20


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
