"""Load and validate an experiment YAML into frozen, typed settings.

Every error is a :class:`~spc_cli.errors.ConfigError` that names the file, the dotted field path, the value given and
what was expected; malformed YAML gives the line and column.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union

import numpy as np
import yaml
from pydantic import Field, ValidationError, create_model

from .config_checks import check_consistency
from .errors import ConfigError
from .lq import dare_terminal_weight
from .methods import (
    LIPSCHITZ_SUFFIX,
    METHOD_UNITS,
    METHODS,
    REFINE_METHODS,
    REFINE_SECTIONS,
    base_method,
    controller_name,
    default_controllers,
    parse_method,
    split_method,
)
from .optim import PAPER_RULE, STEP_RULES
from .schema import Strict, Weight, weight_matrix
from .systems import SYSTEM_KINDS, SystemKind

__all__ = [
    "ExperimentConfig",
    "load_config",
    "apply_overrides",
    "parse_override",
    "set_field",
    "read_raw_config",
    "set_options",
    "EVALUATE_METHODS",
    "PolicyConfig",
    "DataConfig",
    "CostConfig",
    "BoxConfig",
    "CandidateGoalConfig",
    "OptimizerConfig",
    "RefineConfig",
    "ClosedLoopConfig",
    "ConditionConfig",
    "EvaluateConfig",
    "ReportConfig",
    "parse_config",
]

#: the config section of every registered system kind, one of which is ``system``
SYSTEM_CONFIG_MODELS = tuple(kind.config_model for kind in SYSTEM_KINDS.values())
SystemConfig = Union[SYSTEM_CONFIG_MODELS]  # type: ignore[valid-type]  # noqa: UP007 (built from the registry)

#: refine.methods when a config lists none: the paper's three
PAPER_METHODS = ["f-spc", "u-spc", "plan-only"]
#: the schema's placeholder for evaluate.methods; a config without the list gets what its system provides
EVALUATE_METHODS = tuple(default_controllers(PAPER_METHODS, has_prior=False, has_truth=True))
#: refine.methods entries: the registry's refine methods (:mod:`spc_cli.methods`)
RefineMethod = Literal[REFINE_METHODS]  # type: ignore[valid-type]


class PolicyConfig(Strict):
    """Data-collection policy: LQR (on the true plant for linear systems, on the nominal
    model for the quadrotor) plus white excitation (a number, or one per input)."""

    kind: Literal["lqr"] = "lqr"
    """The data policy's controller; ``lqr`` (an LQR gain plus white excitation) is the only one."""
    excitation_std: Annotated[float, Field(ge=0)] | list[Annotated[float, Field(ge=0)]] = 0.3
    """Std of the white excitation added to the LQR input, in input units: one number, or one per input (the
    linear and plugin systems apply the largest entry to every input)."""


class DataConfig(Strict):
    """The plant data: flights collected under the data policy, split into training and test flights."""

    n_trajectories: Annotated[int, Field(ge=2)] = 50
    """N: flights of the plant collected under the data policy (train and test together)."""
    train_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.8
    """Share of the flights drawn at random into the training split D_tr (round(N × fraction)); the rest are
    the test split D_te. Each split keeps at least one flight."""
    horizon: Annotated[int, Field(ge=1)]
    """T, in steps: the length of every collected flight, of the residual scenarios (eq. (5)) and of the cost
    of eq. (2) (the quadrotor: at most its flight's steps)."""
    policy: PolicyConfig = PolicyConfig()
    """The data-collection policy: an LQR plus white excitation."""


class CostConfig(Strict):
    """Weights of eq. (2): a number (× identity), a list (diagonal) or a matrix; P may be ``dare``."""

    Q: Weight
    """Q of eq. (2): the state weight, positive semidefinite (DiffCtrl's variants need a positive diagonal)."""
    R: Weight
    """R of eq. (2): the input weight, positive definite (DiffCtrl's variants need a positive diagonal)."""
    P: Weight | Literal["dare"] = "dare"
    """P of eq. (2): the terminal weight, positive semidefinite; ``dare``: the infinite-horizon Riccati solution
    of the (A, B) at hand with Q and R."""


class BoxConfig(Strict):
    """The config box: ``radius`` around a centre c (c ± radius), ``relative`` (c ± relative·|c|), or
    ``lower``/``upper``. The centre is θ_TPC or the physics prior θ_nominal (``center``). Θ is this
    box intersected with each parameter's physically admissible range."""

    radius: Annotated[float, Field(gt=0)] | None = None
    """Half-width of the box around the centre, the same for every parameter, in θ's own units (c ± radius)."""
    relative: Annotated[float, Field(gt=0)] | None = None
    """Half-width of the box as a share of each centre entry's magnitude (c ± relative·|c|)."""
    lower: list[float] | None = None
    """Explicit lower bounds, one per parameter (p of them); given with ``upper`` and no ``center``."""
    upper: list[float] | None = None
    """Explicit upper bounds, one per parameter (p of them); given with ``lower`` and no ``center``."""
    center: Literal["tpc", "nominal"] = "tpc"
    """The centre c of a ``radius`` or ``relative`` box: θ_TPC, or the physics prior θ_nominal (systems with a
    prior only)."""


class OptimizerConfig(Strict):
    """The optimizer of every refine method with a step rule (read into :class:`spc_cli.optim.OptimizerSettings`)."""

    rule: Literal[tuple(STEP_RULES)] = next(iter(STEP_RULES))  # type: ignore[valid-type]  # the rules' names
    """The step rule: ``lbfgs`` (scipy's L-BFGS-B, the default), ``armijo``, ``lipschitz`` (η = 1/L̂_∇, the
    paper's rule of Algorithm 1), ``fixed`` or ``adam``."""
    scaling: Literal["box", "none"] = "box"
    """The coordinates the optimizer steps in: ``box``, z = D⁻¹(θ − θ_start) with D the box half-widths, or
    ``none``, z = θ − θ_start (θ's own units)."""
    max_iterations: Annotated[int, Field(ge=1)] = 5000
    """K of Algorithm 1: accepted iterations at most (an on-policy method's count is per data round); reaching
    it ends the run as ``iteration-limit``."""
    max_evaluations: Annotated[int, Field(ge=1)] = 100_000
    """Objective evaluations at most (line-search trials and Lipschitz probes count); reaching it ends the run as
    ``evaluation-limit``."""
    tol: Annotated[float, Field(gt=0)] = 1e-6
    """``converged`` when the projected-gradient (gradient-mapping) norm in z is at most tol × its start value."""
    window: Annotated[int, Field(ge=0)] = 10
    """Accepted iterations over which the decrease test looks back (with ``min_relative_decrease``); 0 turns it off."""
    min_relative_decrease: Annotated[float, Field(ge=0)] = 1e-12
    """The objective fell by less than this share of its magnitude over ``window`` iterations: ``stationary`` if
    the gradient test of ``stationary_factor`` holds too, else ``stalled``."""
    stationary_factor: Annotated[float, Field(gt=0, le=1)] = 1e-3
    """The second half of ``stationary``: the projected-gradient norm in z has fallen to at most this × its start
    value."""
    unbounded_factor: Annotated[float, Field(gt=0)] = 1e3
    """M: the run ends as ``unbounded`` (no minimum in Θ) when the objective falls below −M·|f(θ⁰)|."""
    memory: Annotated[int, Field(ge=1)] = 30
    """L-BFGS-B's number of stored correction pairs (rule ``lbfgs``)."""
    sigma: Annotated[float, Field(gt=0, lt=0.5)] = 1e-4
    """Armijo's sufficient-decrease constant σ (rule ``armijo``); it also enters that rule's Theorem 5 bound."""
    beta: Annotated[float, Field(gt=0, lt=1)] = 0.5
    """Armijo's backtracking factor β: each rejected trial step is multiplied by it (rule ``armijo``)."""
    initial_step: Annotated[float, Field(gt=0)] = 1.0
    """Armijo's first trial step, in z (rule ``armijo``); later iterations try the last accepted step / β first."""
    step_size: Annotated[float, Field(gt=0)] | None = None
    """The fixed rule's step η, in z; required with rule ``fixed``."""
    learning_rate: Annotated[float, Field(gt=0)] = 0.05
    """Adam's step size, in z (rule ``adam``)."""
    betas: Annotated[list[Annotated[float, Field(ge=0, lt=1)]], Field(min_length=2, max_length=2)] = [0.9, 0.999]
    """Adam's decay rates of the first and second moment estimates (rule ``adam``)."""
    lipschitz_samples: Annotated[int, Field(ge=1)] = 8
    """Random secant pairs in Θ whose largest gradient secant is L̂_∇ (rule ``lipschitz``; two evaluations each)."""
    lipschitz_probe: Annotated[float, Field(gt=0, le=1)] = 1e-2
    """Length of each secant of L̂_∇ as a fraction of the box width (rule ``lipschitz``)."""
    lipschitz_probe_mode: Literal["per-coordinate", "isotropic"] = "per-coordinate"
    """``per-coordinate`` scales each coordinate's secant step by its own box width; ``isotropic`` uses the mean
    width for all (the first builds' probe)."""


class _RefineSettings(Strict):
    """The ``refine`` section's own fields; :class:`RefineConfig` adds the sections the methods define."""

    methods: list[RefineMethod] = PAPER_METHODS
    """The methods ``spc refine`` runs (names from the method registry); by default the paper's three: f-spc,
    u-spc and plan-only."""
    start: Literal["tpc", "nominal"] = "tpc"
    """θ^(0), where every iterative refine method starts: θ_TPC, or the physics prior θ_nominal (systems with a
    prior)."""
    optimizer: OptimizerConfig = OptimizerConfig()
    """The optimizer every refine method with a step rule uses (the @lipschitz readings replace its rule, window
    and max_iterations, and keep its coordinates)."""
    optimizer_by_method: dict[str, dict[str, Any]] = {}
    """Per-method overrides of the optimizer's fields, {method: {field: value}}; each key must be one of
    ``refine.methods``."""
    lipschitz_ablation: bool | list[RefineMethod] = False
    """Also run every method that has the reading (true), or the methods listed, with the paper's step rule
    η = 1/L̂_∇ (in the optimizer's coordinates, no window test), as the ablation <method>@lipschitz beside the
    converged row; off unless a config asks."""
    lipschitz_iterations: Annotated[int, Field(ge=1)] = 100
    """K of Algorithm 1 in the @lipschitz reading: η = 1/L̂_∇ for this many steps (the paper states no K)."""
    deployment_trace_every: Annotated[int, Field(ge=1)] = 1
    """k: V (eq. (3)) along a refine path, a reference no method reads, is flown at every k-th iterate and the last."""
    rounding_probe: bool = True
    """Rerun every method with a step rule from a start (and θ_emp) perturbed by 1e-12 in a worker under another BLAS
    kernel, and evaluate every controller there again at it: are the per-seed numbers reproducible beyond rounding?"""
    tau: Annotated[int, Field(ge=1)] = 10
    """τ of Remark 2: U-SPC recomputes θ_emp by eq. (7) every τ accepted iterations (at most its max_iterations)."""
    box: BoxConfig = BoxConfig(radius=0.2)
    """The config box that, intersected with each parameter's admissible range, is Θ (by default θ_TPC ± 0.2 in
    θ's units)."""

    @property
    def n_updates(self) -> int:
        """Number of on-policy data updates (each flies ``onpolicy.flights_per_update`` new flights)."""
        return self.onpolicy.updates  # type: ignore[attr-defined]  # a method's section (RefineConfig)

    def reads_lipschitz(self, method: str) -> bool:
        """Does this run also give ``method`` (a base name) its @lipschitz reading?"""
        listed = self.lipschitz_ablation if isinstance(self.lipschitz_ablation, list) else self.methods
        return bool(self.lipschitz_ablation) and method in listed and METHODS[method].has_lipschitz_reading

    @property
    def all_methods(self) -> list[str]:
        """refine.methods, their @lipschitz ablations, and the CW-Reg sweep points (cw-reg@<λ>)."""
        lipschitz = [f"{m}{LIPSCHITZ_SUFFIX}" for m in self.methods if self.reads_lipschitz(m)]
        sweep = [f"{m}@{value:g}" for m in self.methods if METHODS[m].has_sweep for value in self.sweep_of(m)[2]]
        return [*self.methods, *lipschitz, *sweep]

    def sweep_of(self, method: str) -> tuple[str, float, list[float]]:
        """A method with a sweep (the registry's ``has_sweep``): (its symbol, its configured value, the points)."""
        sweep = METHOD_UNITS[method].sweep
        if sweep is None:
            raise ValueError(f"{method} has no sweep")
        return sweep(self)

    def optimizer_for(self, method: str) -> OptimizerConfig:
        """The optimizer of a refine method: the block with the method's overrides; @lipschitz: the paper's rule.

        The @lipschitz reading is Algorithm 1 as written: η = 1/L̂_∇ for ``lipschitz_iterations`` steps (its K)
        with no window test, stopping early only at the convergence test, in the optimizer's own coordinates
        (``scaling``; L̂_∇ measured in them): only the step rule changes. An on-policy method's ``max_iterations``
        counts per data round; its reading takes ``lipschitz_iterations`` in all, updating its data every
        ``lipschitz_iterations / updates`` steps (the first builds' schedule).
        """
        parsed = parse_method(method)
        fields = {**self.optimizer.model_dump(), **self.optimizer_by_method.get(parsed.base, {})}
        if parsed.lipschitz:
            fields.update(rule=PAPER_RULE, window=0, max_iterations=self.lipschitz_iterations)
        return OptimizerConfig.model_validate(fields)


if TYPE_CHECKING:  # the sections below are assembled at run time; a type checker sees any attribute

    class RefineConfig(_RefineSettings):
        def __getattr__(self, name: str) -> Any: ...

else:
    #: the ``refine`` section: its own fields and every section a method defines
    #: (:data:`spc_cli.methods.REFINE_SECTIONS`, each in the method's own module)
    RefineConfig = create_model(
        "RefineConfig",
        __base__=_RefineSettings,
        __module__=__name__,
        __doc__="How every refine method is optimized, and the sections the methods define (one per method family).",
        **{field: (model, default) for field, (model, default) in REFINE_SECTIONS.items()},
    )


class ClosedLoopConfig(Strict):
    """Receding-horizon Clarabel MPC on the true plant from the first ``n_runs`` deployment scenarios."""

    n_runs: Annotated[int, Field(ge=1)] = 20
    """Closed-loop runs per controller on the linear and plugin systems: the first n_runs deployment scenarios
    (the quadrotor flies its test flights instead)."""
    horizon: Annotated[int, Field(ge=1)] = 10
    """N, in steps: the MPC's prediction horizon (the quadrotor: shorter than data.horizon)."""
    fast_path: bool = True
    """Take the unconstrained LQ solution when it satisfies the bounds (exact); solve the QP otherwise."""
    exact_active_set: bool = False
    """With the fast path: when a bound binds, solve the QP exactly by an active-set method warm-started from the
    previous step (Clarabel only if it does not settle). Faster where bounds bind often, but the answers are
    exact instead of Clarabel's (tolerance 1e-9), which moves closed-loop metrics at the 1e-7 level; the
    experiment configs turn it on."""
    on_solver_failure: Literal["abort", "hold-last-input"] = "abort"
    """A QP Clarabel does not solve: abort the stage (exit 3), or apply the run's previous input and record the
    failure (step, status) in metrics.json."""
    u_max: Annotated[float, Field(gt=0)] | list[float] | None = None
    """Symmetric input bounds ±u_max of the closed loop, in input units (a number, or one per input), for systems
    without bounds of their own; none: unbounded."""


class ConditionConfig(Strict):
    """An evaluation condition for the wind (quadrotor); the training data are unchanged."""

    name: Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_.-]*$")]
    """The condition's label in the tables; unique among the conditions."""
    wind_scale: Annotated[float, Field(ge=0)] = 1.0
    """Factor on the plant wind's mean and gust amplitudes during evaluation."""
    random_phase: bool = False
    """Draw the gust phases of each test flight (per axis) uniformly in [0, 2π), seeded by the run's seed."""


class EvaluateConfig(Strict):
    """The controllers evaluated on the true plant, and how: V on fresh deployment scenarios, the closed loop."""

    methods: list[str] = list(EVALUATE_METHODS)
    """Evaluated controllers: a model name (tpc, nominal, oracle, a refine method) with an optional disturbance
    treatment +preview, +preview-full or +dob (a plain name: no disturbance model). Left out: TPC,
    refine.methods, and the prior and the truth where the system has them."""
    n_deploy: Annotated[int, Field(ge=1)] = 400
    """N_dep of eq. (3): the deployment scenarios (x0, W_true) drawn for V on the linear and plugin systems (the
    quadrotor has no V)."""
    closed_loop: ClosedLoopConfig = ClosedLoopConfig()
    """The receding-horizon MPC every evaluated controller flies on the true plant."""
    dob_window: Annotated[int, Field(ge=1)] = 10
    """Disturbance observer window of the +dob variants (steps): the mean of this many last one-step residuals."""
    conditions: list[ConditionConfig] = [ConditionConfig(name="nominal")]
    """Evaluation conditions; the first must be the nominal one (the data's wind)."""


class CandidateGoalConfig(Strict):
    """The goal the report's section *Beyond the paper* checks each candidate against (docs/design.md §6)."""

    seeds_share: Annotated[float, Field(gt=0, le=1)] = 1.0
    """Lower than TPC, iter-LS and (where there is one) the prior on at least this share of the seeds."""
    gap_closed: Annotated[float, Field(le=1)] | None = None
    """And, where given, at least this median share of the gap to the reference closed."""
    never_worse_factor: Annotated[float, Field(ge=1)] = 1.01
    """And never worse than TPC beyond noise: V or RMSE at most this × TPC's on every seed, a result that counts."""


class ReportConfig(Strict):
    """What the report aggregates over, and the goal a control-aware candidate is held to."""

    seeds: list[Annotated[int, Field(ge=0)]] = [0, 1, 2]
    """The seeds the commands run over when neither --seed nor --seeds is given (one run folder seed-<s> each;
    every random stream derives from the seed)."""
    candidate_goal: CandidateGoalConfig = CandidateGoalConfig()
    """The goal the section *Beyond the paper* checks each candidate against."""


class ExperimentConfig(Strict):
    """A whole experiment. ``source`` is the file it was read from (not part of the hash)."""

    experiment: Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]*$")]
    """The experiment's name: its folder <data-root>/<experiment>, which holds its runs and its report."""
    description: str = ""
    """Free text the report prints under its title (nothing when empty)."""
    system: Annotated[SystemConfig, Field(discriminator="kind")]
    """One section per registered system kind (:data:`spc_cli.systems.SYSTEM_KINDS`), chosen by its ``kind``."""
    data: DataConfig
    """The collected data: how many flights, their length, the train/test split and the data policy."""
    cost: CostConfig
    """The weights Q, R, P of the cost of eq. (2)."""
    refine: RefineConfig = RefineConfig()
    """The refine stage: its methods, their start, Θ, the optimizer and each method's own section."""
    evaluate: EvaluateConfig = EvaluateConfig()
    """The evaluate stage: the controllers, V's deployment scenarios, the closed loop and the conditions."""
    report: ReportConfig = ReportConfig()
    """The report: its seeds and the candidates' goal."""

    # -- resolved arrays -------------------------------------------------
    @property
    def system_kind(self) -> SystemKind:
        """The registered kind of this config's system (what it tracks, whether V and a truth exist, ...)."""
        return SYSTEM_KINDS[self.system.kind]  # type: ignore[attr-defined]  # every kind's section has a kind

    @property
    def dims(self) -> tuple[int, int, int]:
        """(n, m, p): state and input sizes of the model, number of parameters."""
        return self.system_kind.dims(self.system)

    def weights(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Q, R, P); P = ``dare`` is the infinite-horizon Riccati solution of the given (A, B)."""
        n, m = B.shape
        Q = weight_matrix(self.cost.Q, n)
        R = weight_matrix(self.cost.R, m)
        if self.cost.P == "dare":
            P = dare_terminal_weight(A, B, Q, R)
        else:
            P = weight_matrix(self.cost.P, n)
        return Q, R, P

    def input_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Input bounds of the closed loop (lower, upper), each (m,): the system's own, else evaluate.closed_loop.u_max."""
        own = self.system_kind.input_bounds(self.system)
        if own is not None:
            return own
        u_max = self.evaluate.closed_loop.u_max
        if u_max is None:
            return None
        m = self.dims[1]
        hi = np.broadcast_to(np.asarray(u_max, dtype=float), (m,)).copy()
        return -hi, hi

    def disturbance_mode(self, method: str) -> str:
        """How the MPC of an evaluated controller treats the disturbance: none, preview, preview-full or dob."""
        return split_method(method)[1]

    @property
    def sweep_points(self) -> list[str]:
        """The CW-Reg λ sweep's refine methods, cw-reg@<λ> (an appendix)."""
        return [m for m in self.refine.all_methods if parse_method(m).lam is not None]

    @property
    def evaluated_methods(self) -> list[str]:
        """evaluate.methods, then the @lipschitz reading of each evaluated refine controller, then the λ sweep."""
        out = list(self.evaluate.methods)
        if self.refine.lipschitz_ablation:
            for name in self.evaluate.methods:
                model, treatment = split_method(name)
                if model in METHODS and self.refine.reads_lipschitz(model):
                    reading = controller_name(model + LIPSCHITZ_SUFFIX, treatment)
                    if reading not in out:
                        out.append(reading)
        return out + [m for m in self.sweep_points if m not in out]

    @staticmethod
    def nominal_condition_only(method: str) -> bool:
        """The appendix controllers (λ sweep points, @lipschitz readings) and the candidates beyond the paper
        (their section compares at the nominal condition) are evaluated under the nominal wind only."""
        model = split_method(method)[0]
        return "@" in model or METHODS[base_method(model)].candidate

    @property
    def has_truth(self) -> bool:
        """Whether θ_true lies in the model class (a linear benchmark; a plugin that sets theta_true)."""
        return self.system_kind.has_truth(self.system)

    @property
    def has_prior(self) -> bool:
        """Whether the system has a physics prior θ_nominal (the quadrotor; a plugin's nominal_theta)."""
        return self.system_kind.has_prior(self.system)

    @property
    def n_train(self) -> int:
        """Number of training trajectories (the rest are the test split)."""
        return int(round(self.data.n_trajectories * self.data.train_fraction))


def _format_validation_error(source: str, exc: ValidationError, raw: Any) -> ConfigError:
    err = exc.errors()[0]
    parts = [p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
    if len(parts) > 1 and parts[0] == "system" and parts[1] in SYSTEM_KINDS:
        del parts[1]  # the discriminator tag is not a key the user wrote
    loc = ".".join(str(p) for p in parts)
    kind = err["type"]
    if kind == "extra_forbidden":
        if len(parts) == 2 and parts[0] == "system":
            kinds = [
                name for name, k in SYSTEM_KINDS.items() if parts[1] in getattr(k.config_model, "model_fields", {})
            ]
            given = raw.get("system", {}).get("kind") if isinstance(raw.get("system"), dict) else None
            if kinds and isinstance(given, str):
                owners = ", ".join(f"kind: {name}" for name in kinds)
                return ConfigError(
                    f"{source}: {loc}: the {given} kind has no {parts[1]} block ({owners} has one); remove it"
                )
        return ConfigError(f"{source}: {loc}: unknown key; remove it or check its spelling")
    if kind == "missing":
        return ConfigError(f"{source}: {loc}: required field is missing")
    value = err.get("input")
    try:
        shown = json.dumps(value)
    except TypeError:
        shown = repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return ConfigError(f"{source}: {loc}: got {shown}; {err['msg']}")


def parse_config(raw: Any, source: str = "<config>") -> ExperimentConfig:
    """Validate an already-parsed mapping (used by tests and sweeps)."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(raw).__name__}")
    try:
        cfg = ExperimentConfig.model_validate(raw)
    except ValidationError as exc:
        raise _format_validation_error(source, exc, raw) from None
    cfg.system_kind.load(cfg.system, source)  # first, with the config's path (a plugin beside its config)
    if "methods" not in cfg.evaluate.model_fields_set:
        cfg = cfg.model_copy(
            update={
                "evaluate": cfg.evaluate.model_copy(
                    update={"methods": default_controllers(cfg.refine.methods, cfg.has_prior, cfg.has_truth)}
                )
            }
        )
    check_consistency(cfg, source)
    return cfg


def _top_level_split(text: str) -> list[str]:
    """Split at the commas outside brackets: ``"[10,1],[1,1]"`` -> ``["[10,1]", "[1,1]"]``."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    return [*parts, current]


def parse_override(item: str) -> tuple[str, list[Any]]:
    """``"refine.tau=5,10"`` -> ``("refine.tau", [5, 10])``; ``"cost.Q=[10,1]"`` -> ``("cost.Q", [[10, 1]])``.

    The values are YAML; commas inside brackets belong to a value (a list or a mapping).

    Raises
    ------
    ConfigError naming the ``--set`` item when it is not ``field.path=value`` or a value is not YAML.
    """
    key, sep, values = item.partition("=")
    if not sep or not key.strip() or not values:
        raise ConfigError(f"--set: got {item!r}; expected field.path=value, e.g. refine.tau=10")
    parsed = []
    for value in _top_level_split(values):
        try:
            parsed.append(yaml.safe_load(value))
        except yaml.YAMLError:
            raise ConfigError(
                f"--set: got {item!r}; {value!r} is not a YAML value (a list is written [10,1], a grid of "
                "lists [10,1],[1,1])"
            ) from None
    return key.strip(), parsed


def set_field(raw: dict, path: str, value: Any, source: str) -> None:
    """Set the dotted field ``path`` of a raw (not yet validated) config mapping to ``value``, in place."""
    node = raw
    keys = path.split(".")
    for key in keys[:-1]:
        if not isinstance(node.get(key, {}), dict):
            raise ConfigError(f"{source}: --set {path}: {key} is not a section")
        node = node.setdefault(key, {})
    node[keys[-1]] = value


def apply_overrides(raw: dict, overrides: list[str] | tuple[str, ...], source: str) -> dict:
    """``raw`` with every ``--set field.path=value`` applied in order (one value each; a grid is `spc sweep`)."""
    for item in overrides:
        key, values = parse_override(item)
        if len(values) != 1:
            raise ConfigError(
                f"--set: got {item!r}; one value per --set here (a list value is written in brackets, e.g. "
                "cost.Q=[10,1]; a grid of values to run one after another is `spc sweep --set`)"
            )
        set_field(raw, key, values[0], source)
    return raw


def set_options(overrides) -> str:
    """The ``--set`` items as they are written on a command line: `` --set 'a=1' --set 'b=[1,2]'`` ('' for none)."""
    return "".join(f" --set '{item}'" for item in overrides)


def read_raw_config(path: str | Path) -> dict:
    """The YAML mapping of a config file, unvalidated.

    Raises
    ------
    ConfigError naming the file (and the line and column of a YAML error).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    text = path.read_text()
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: invalid YAML at {where}{problem}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(raw).__name__}")
    return raw


def load_config(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> ExperimentConfig:
    """Read and validate a YAML experiment config, with ``--set field.path=value`` overrides applied.

    Parameters
    ----------
    path : the YAML file.
    overrides : items ``field.path=value`` (YAML values), applied in order before validation; the
        effective config is what the stages hash, so an override makes a run of its own.

    Raises
    ------
    ConfigError naming the file, the field path, the value and what was expected.
    """
    raw = apply_overrides(read_raw_config(path), overrides, str(path))
    try:
        return parse_config(raw, str(path))
    except ConfigError as exc:
        if not overrides:
            raise
        # the field may come from the command line: say so where the message names the file
        sets = " ".join(f"--set {item}" for item in overrides)
        raise ConfigError(str(exc).replace(f"{path}: ", f"{path} (with {sets}): ", 1)) from None
