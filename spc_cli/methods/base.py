"""What every method shares: its facts, the inputs its setup reads, the problem it builds, its result.

A method is one :class:`MethodUnit` in a module of this package (``spc.py``, ``cw_reg.py``, ``diffctrl.py``,
``least_squares.py``, ``onpolicy.py``, ``ceiling.py``, ``references.py``); :mod:`spc_cli.methods` registers them.
No file is read or written here: the refine stage reads the artifacts into :class:`MethodInputs`, hands them to
a unit's ``build`` and ``solve``, and writes the :class:`MethodResult`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ConfigError
from ..mpc import watching_divergence
from ..optim import Box, ConstrainedRun, resolve_box
from ..surrogates import ScenarioSet

if TYPE_CHECKING:  # pandas is imported where a frame is made (the config imports the methods: every start)
    import pandas as pd

__all__ = [
    "LIPSCHITZ_SUFFIX",
    "DISTURBANCE_TREATMENTS",
    "TREATMENT_SUMMARIES",
    "MethodInfo",
    "Method",
    "MethodInputs",
    "Problem",
    "ConstrainedProblem",
    "MethodResult",
    "MethodUnit",
    "DescriptionInputs",
    "labelled_item",
    "split_method",
    "controller_name",
    "base_method",
    "uses_lipschitz_rule",
    "theta_only",
    "stream_of",
]

#: the suffix of a refine method run with the paper's step rule η = 1/L̂_∇ (the inert reading)
LIPSCHITZ_SUFFIX = "@lipschitz"
#: the disturbance treatments of a controller, the suffix of its name (a plain name: none):
#: ``+preview`` plans with the wind rows of the mean training residual W̄ (the rows the task's
#: disturbance enters), ``+preview-full`` with all rows of W̄, ``+dob`` with an online observer
#: how a controller's MPC treats the disturbance (a ``+<treatment>`` suffix; a plain name plans with none): each
#: in plain words, for ``--help`` and the config reference
TREATMENT_SUMMARIES = {
    "preview": "plans with the mean training residual W̄ of its own model in the rows the disturbance enters",
    "preview-full": "plans with every row of W̄",
    "dob": "plans with an online disturbance observer's estimate (offset-free MPC)",
}
DISTURBANCE_TREATMENTS = tuple(TREATMENT_SUMMARIES)


@dataclass(frozen=True)
class MethodInfo:
    """What one model of a controller is and needs.

    Attributes
    ----------
    name : its name in configs and artifacts; label : its name in reports (the paper's where it has one).
    summary : what it is, in one line of plain words (``--help`` lists it).
    refined : produced by ``spc refine`` (else: TPC, the prior, the truth).
    step_rule : refined by a step rule (so it also runs as ``<name>@lipschitz``); iter-LS is not.
    needs_plant_data : its objective reads the training trajectories (not only the scenarios).
    onpolicy : flies new plant flights during refine.
    covered_by_theory : its objective is fixed along the path (Theorem 5's premise).
    reference : uses knowledge no method has (the truth or the physics): a † in reports.
    needs_truth, needs_prior : defined only where θ_true is in the model class / there is a physics prior.
    has_sweep : takes ``@<λ>`` points (CW-Reg's weight λ, PC-DiffCtrl's tolerance ε).
    candidate : a control-aware identification beyond the paper, reported in its own section.
    held_out_judge : chooses its θ among its rounds by held-out flights of its own deployed controller.
    learns_weights : learns the controller's diagonal weights (log diag Q, log diag R) beside θ (DiffCtrl's).
    recomputes_theta_emp : recomputes θ_emp by eq. (7) every ``refine.tau`` accepted iterations (U-SPC).
    theta_source : where a model that ``spc refine`` does not produce takes its θ: ``identify`` (θ_TPC),
        ``prior`` (θ_nominal) or ``truth`` (θ_true); empty for a refined one.
    """

    name: str
    label: str
    summary: str
    refined: bool = True
    step_rule: bool = True
    needs_plant_data: bool = False
    onpolicy: bool = False
    covered_by_theory: bool = True
    reference: bool = False
    needs_truth: bool = False
    needs_prior: bool = False
    has_sweep: bool = False
    #: a control-aware identification beyond the paper (the report's candidates section)
    candidate: bool = False
    #: chooses its θ by held-out flights of the controller it deploys (their count is in its flight budget)
    held_out_judge: bool = False
    #: learns the controller's weights log diag(Q), log diag(R) beside θ: the task weights must be diagonal
    learns_weights: bool = False
    #: also read under the paper's step rule (false where a reading would not be the same method)
    lipschitz_reading: bool = True
    recomputes_theta_emp: bool = False
    theta_source: str = ""

    @property
    def has_lipschitz_reading(self) -> bool:
        """A refine method with a step rule that is not a reference also runs as ``<name>@lipschitz``."""
        return self.refined and self.step_rule and not self.reference and self.lipschitz_reading


@dataclass(frozen=True)
class Method:
    """A controller's name, read: its model, the λ of a sweep point, the step-rule reading, the treatment."""

    base: str
    lam: float | None = None
    lipschitz: bool = False
    disturbance: str = "none"
    #: the name's model part as written (``cw-reg@0.1@lipschitz``), so names round-trip exactly
    model: str = ""

    @property
    def info(self) -> MethodInfo:
        from . import METHODS  # the registry (this package's __init__)

        return METHODS[self.base]

    @property
    def name(self) -> str:
        return controller_name(self.model or self.base, self.disturbance)


def split_method(name: str) -> tuple[str, str]:
    """``"tpc+preview"`` -> ``("tpc", "preview")``; a plain name -> ``(name, "none")``.

    ``cw-reg@<λ>`` names a point of the CW-Reg λ sweep. Raises ValueError for an unknown treatment.
    """
    model, plus, treatment = name.partition("+")
    if not plus:
        return name, "none"
    if treatment not in DISTURBANCE_TREATMENTS:
        raise ValueError(
            f"unknown disturbance treatment '+{treatment}'; expected a plain name (no disturbance model) or one of "
            + ", ".join(f"+{t}" for t in DISTURBANCE_TREATMENTS)
        )
    return model, treatment


def controller_name(model: str, treatment: str) -> str:
    """The inverse of :func:`split_method`: ``("tpc", "preview")`` -> ``"tpc+preview"``, ``("tpc", "none")`` -> ``"tpc"``."""
    return model if treatment == "none" else f"{model}+{treatment}"


def base_method(name: str) -> str:
    """The method a controller name belongs to: ``cw-reg@0.1@lipschitz+preview`` -> ``cw-reg``."""
    base, _ = split_method(name)
    return base.split("@", 1)[0]


def uses_lipschitz_rule(name: str) -> bool:
    """Whether a name is the ``@lipschitz`` ablation of a refine method."""
    return split_method(name)[0].endswith(LIPSCHITZ_SUFFIX)


def stream_of(method: str) -> str:
    """The random stream of a method: its @lipschitz reading shares the converged one's (same probes, same flights)."""
    return method.removesuffix(LIPSCHITZ_SUFFIX)


def theta_only(params: np.ndarray) -> tuple[np.ndarray, None]:
    """The split of a method whose parameters are θ alone: (θ, no learned controller cost)."""
    return params, None


@dataclass
class MethodInputs:
    """What one method's setup reads, in memory: the stage reads the artifacts, nothing here touches a file.

    Attributes
    ----------
    config : the experiment's settings (``spc_cli.config.ExperimentConfig``); source : its file, for errors.
    task : the system (:class:`~spc_cli.systems.base.Task`), built with its terminal weight; seed : the run's.
    method : the controller name, read (:class:`Method`).
    scenarios : the residual scenarios of eq. (5); theta0 : (p,) θ_TPC; theta_emp0 : (p,) θ_emp of eq. (7).
    training_data : () -> (E (N, T+1, n), U (N, T, m)), the training flights in model coordinates, read on demand.
    deployment : the deployment scenarios of Definition 1 (None where the task has no V).
    rng : stream name -> Generator (one independent, reproducible stream per name and seed).
    log, detail : a summary line, and a line shown only on a terminal.
    divergence_bound : () -> |x − r| past which the plant has diverged (evaluate's bound, of the training data).
    progress : (label, total) -> a progress bar (a context manager with ``update(k)``).
    rerun : starts the rounding probe's rerun on another numeric path (kept start or None -> a handle whose
        ``result()`` waits for its (status, outcome)), or None.
    rerun_path : the name of that path.
    box : Θ, by default the config's ``refine.box`` (around θ_TPC or θ_nominal) intersected with the model's
        admissible range (a box that leaves some parameter no admissible value is a ConfigError naming it).
    start : (p,) θ^(0), by default θ_TPC, or the physics prior with ``refine.start: nominal``.
    """

    config: Any
    source: str
    task: Any
    seed: int
    method: Method
    scenarios: ScenarioSet
    theta0: np.ndarray
    theta_emp0: np.ndarray
    training_data: Callable[[], tuple[np.ndarray, np.ndarray]]
    deployment: tuple | None
    rng: Callable[[str], np.random.Generator]
    log: Callable[[str], None]
    detail: Callable[[str], None]
    divergence_bound: Callable[[], float]
    progress: Callable[[str, int], Any]
    rerun: Callable | None = None
    rerun_path: str = ""
    box: Box = None  # type: ignore[assignment]  # set in __post_init__ where not given
    start: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.box is None:
            spec, model = self.config.refine.box, self.task.model
            center = self.prior() if spec.center == "nominal" else self.theta0
            self.box = Box(*resolve_box(spec, center, *model.admissible_range(), self.source, model.names))
        if self.start is None:
            self.start = self.prior().copy() if self.config.refine.start == "nominal" else self.theta0

    def prior(self) -> np.ndarray:
        """θ_nominal of the task (the config refuses a prior-based box or start on a system without one)."""
        prior = self.task.theta_nominal
        if prior is None:
            raise self.config_error("refine: this system has no physics prior θ_nominal")
        return prior

    def outside_theta_set(self) -> dict:
        """Which entries of θ_TPC and of θ_nominal (where the system has one) lie outside Θ, by name ("" = none)."""
        names, nominal, box = np.array(self.task.model.names), self.task.theta_nominal, self.box

        def outside(theta):
            return ",".join(names[(theta < box.lower) | (theta > box.upper)])

        return {
            "tpc_outside_theta": outside(self.theta0),
            "nominal_outside_theta": None if nominal is None else outside(nominal),
        }

    @property
    def refine(self):
        """The ``refine`` section of the config."""
        return self.config.refine

    @property
    def has_deployment(self) -> bool:
        """Whether V (eq. (3)) is defined: the task has deployment scenarios."""
        return self.deployment is not None

    def deployment_cost(self, theta: np.ndarray, controller_cost=None) -> float:
        """V(θ) of eq. (3), +inf where the plant diverges under the model's inputs (as evaluate records it).

        An analytical reference only: never seen by a method's algorithm (the ceiling's objective is V itself).
        """
        with watching_divergence(self.divergence_bound()):
            return self.task.deployment_cost(
                theta, self.scenarios.w_bar, self.deployment, controller_cost=controller_cost
            )

    def config_error(self, message: str) -> ConfigError:
        """A ConfigError naming the config file."""
        return ConfigError(f"{self.source}: {message}")


@dataclass
class ConstrainedProblem:
    """f(params) -> SurrogateEvaluation, g(params) -> (g, ∇g), and the augmented Lagrangian's settings."""

    objective: Callable
    constraint: Callable
    penalty: float
    max_rounds: int
    feasibility_tol: float
    result: ConstrainedRun | None = None


@dataclass
class Problem:
    """What the projected-gradient loop needs for one method with a step rule.

    ``start`` and ``box`` live in the method's own parameter space (θ, or θ plus log weights for DiffCtrl);
    ``split`` maps a point of it to (θ, controller cost or None). ``solve`` is the method's own way to the
    converged result where it is not one run of the optimizer (data rounds, multiplier rounds, starts, judged
    rounds): ``solve(problem, settings, emp0, V, rng, progress) -> RefineResult``; the @lipschitz reading is
    always one run (Algorithm 1 as written). ``diagnostics(problem, result)`` adds a method's own facts and
    whether its result counts; ``flights(problem, n_train, rounds)`` its plant flights (total, and behind
    each trace row, ``rounds`` the data round of each row).
    """

    objective: Callable
    start: np.ndarray
    box: Box
    split: Callable
    update_theta_emp: Callable | None = None
    tau: int = 0
    #: the growing pool of an on-policy method (its flights are written beside its model)
    onpolicy: Any = None
    #: a method with a constraint g(θ) ≤ 0 (PC-DiffCtrl): optimized by augmented-Lagrangian rounds
    constrained: ConstrainedProblem | None = None
    #: DiffCtrl on plant rollouts: its flights (training and the held-out judge)
    rollout: Any = None
    #: a multi-start method (the ceiling): (label, start) pairs; the lowest objective among the runs that count wins
    starts: list[tuple[str, np.ndarray]] | None = None
    solve: Callable | None = None
    #: what the progress bar counts where ``solve`` runs rounds: (label, total)
    rounds: tuple[str, int] | None = None
    diagnostics: Callable | None = None
    flights: Callable | None = None
    #: whether one objective is minimized throughout (no θ_emp update, no new data, no rounds of new windows)
    fixed_objective: bool = True


@dataclass
class MethodResult:
    """One refine method's result, as the stage writes it.

    Attributes
    ----------
    theta : (p,) the refined θ; controller_cost : the learned weights (a QuadraticCost) or None.
    trace : the trace frame (one row per accepted iterate, or per update); diagnostics : the manifest's facts.
    batches : an on-policy method's flights, one (X, U, R, policy θ) per update, written beside its model.
    probe : the rounding probe's rerun result, (θ, learned weights or None), where the probe ran and its rerun
        finished: the evaluate stage evaluates it too, to tell whether the reported numbers reproduce.
    """

    theta: np.ndarray
    controller_cost: Any
    trace: pd.DataFrame
    diagnostics: dict
    batches: list = field(default_factory=list)
    probe: tuple[np.ndarray, Any] | None = None


@dataclass(frozen=True)
class DescriptionInputs:
    """What a method's describing sentence reads: the config, and two facts the report supplies.

    Attributes
    ----------
    config : the experiment's settings (``spc_cli.config.ExperimentConfig``).
    prior : the system's physics prior θ_nominal in words and what uses it ('' for a system without one).
    flight_budget : the on-policy methods' plant flights: iter-LS's (mean over seeds) where it ran, else the
        config's ``n_train`` + ``flights_per_update`` × ``updates``.
    """

    config: Any
    prior: str
    flight_budget: int

    @property
    def start(self) -> str:
        """θ^(0) of the refine methods, in words."""
        return "θ_nominal (the physics prior)" if self.config.refine.start == "nominal" else "θ_TPC"


def labelled_item(label: str, text: str) -> str:
    """A list item of a report that describes a method: its label in bold, then what it is (``text``)."""
    return f"**{label}**: {text}."


@dataclass(frozen=True)
class MethodUnit:
    """One method: its facts, how the report describes it, its config section, how it builds and solves its problem.

    Attributes
    ----------
    info : what it is and needs (:class:`MethodInfo`).
    describe : DescriptionInputs -> the sentence(s) that describe it in a report, as its section prints them: a
        list item of section *Methods* (the paper's methods and the references) or of the candidates' section
        (``info.candidate``), or a clause of the on-policy section's sentence (an on-policy method of the paper).
    sections : the ``refine.<field>`` config sections it reads that it defines, (field, its model, its default).
    build : MethodInputs -> Problem (a method with a step rule), or None.
    solve : a method with a step rule: None (the shared projected-gradient driver,
        :func:`spc_cli.methods.step_rule.solve`); a closed form: MethodInputs -> MethodResult. None for the
        models ``spc refine`` does not produce (TPC, the prior, the truth).
    validate : (config, source) -> None, raising ConfigError where the config cannot run it.
    sweep : (refine section) -> (its symbol, its configured value, the sweep points), for ``has_sweep``.
    """

    info: MethodInfo
    describe: Callable[[DescriptionInputs], str]
    sections: tuple[tuple[str, type, Any], ...] = ()
    build: Callable[[MethodInputs], Problem] | None = None
    solve: Callable[[MethodInputs], MethodResult] | None = None
    validate: Callable[[Any, str], None] | None = None
    sweep: Callable[[Any], tuple[str, float, list[float]]] | None = None

    @property
    def name(self) -> str:
        return self.info.name
