"""DiffCtrl and its two control-aware variants: PC-DiffCtrl (a prediction constraint) and DiffCtrl on plant
rollouts (its own flights, judged by held-out flights of the controller it deploys).

Each learns θ and the controller's weights log diag(Q), log diag(R) through the MPC layer
(:func:`~spc_cli.diffctrl.diffctrl_loss`); docs/design.md §6 describes the variants.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from ..diffctrl import concatenate_windows, controller_cost, diffctrl_loss
from ..errors import DataError, NumericalError
from ..lq import lq_cost
from ..mpc import beyond_bound, divergence_bound, watching_divergence
from ..optim import (
    Box,
    RefineResult,
    augmented_lagrangian,
    concatenate_rounds,
    minimize_with_constraint,
    optimize,
    paired_improvement_p_value,
    trust_region,
    warm_start,
)
from ..schema import Strict, config_error
from ..sysid import PredictionLoss, controller_preview, prediction_constraint, residuals
from .base import (
    ConstrainedProblem,
    DescriptionInputs,
    MethodInfo,
    MethodInputs,
    MethodUnit,
    Problem,
    labelled_item,
    stream_of,
)
from .onpolicy import OnPolicyConfig, OnPolicyData

__all__ = [
    "DiffCtrlConfig",
    "PCDiffCtrlConfig",
    "RolloutDiffCtrlConfig",
    "JudgedRound",
    "RolloutFlights",
    "rollout_rounds",
    "rollout_result",
    "DIFFCTRL",
    "PC_DIFFCTRL",
    "ROLLOUT_DIFFCTRL",
]


class DiffCtrlConfig(Strict):
    """DiffCtrl: learn θ and log diag(Q), log diag(R) through the MPC layer."""

    disturbance: Literal["none", "preview", "preview-full"] = "none"
    """What its controller plans with during training (evaluate it with the same suffix to match):
    none, preview (the wind rows of W̄) or preview-full (all rows of W̄)."""
    window_stride: Annotated[int, Field(ge=1)] = 100
    """Training windows start every ``window_stride`` steps of each training trajectory (tracking tasks)."""
    log_weight_radius: Annotated[float, Field(gt=0)] = 2.3
    """The log weights may move this far from log diag of cost.Q / cost.R (2.3 = a factor 10)."""


class PCDiffCtrlConfig(Strict):
    """PC-DiffCtrl: DiffCtrl's loss subject to L_pred(θ) ≤ (1 + ε) L_pred(θ_TPC), by an augmented Lagrangian."""

    epsilon: Annotated[float, Field(ge=0)] = 0.1
    """The prediction loss may exceed θ_TPC's by this share (0: only θ_TPC's loss, which least squares minimizes)."""
    sweep: list[Annotated[float, Field(ge=0)]] = []
    """Extra ε values run for the report (each becomes method pc-diffctrl@<ε>)."""
    penalty: Annotated[float, Field(gt=0)] = 10.0
    """μ of the augmented Lagrangian at the start; multiplied by 10 when a round does not cut the violation by 4."""
    max_rounds: Annotated[int, Field(ge=1)] = 6
    """Multiplier rounds, each an inner solve to the optimizer's stopping rule."""
    feasibility_tol: Annotated[float, Field(gt=0)] = 1e-4
    """The constraint counts as met when g(θ) = L_pred/L_pred(θ_TPC) − (1 + ε) ≤ this."""


class RolloutDiffCtrlConfig(Strict):
    """DiffCtrl on plant rollouts: trust-region rounds between batches of its own flights, judged by held-out
    flights of the controller it deploys, with common random numbers and a paired test."""

    trust_radius: Annotated[float, Field(gt=0)] = 0.25
    """Each round stays within this many of Θ's half-widths of where it starts, entry by entry."""
    judge_flights: Annotated[int, Field(ge=2)] = 8
    """Held-out flights that judge every round's controller (the deployed MPC): the same initial states and
    noise every round (common random numbers), never trained on; they count in the flight budget."""
    test_level: Annotated[float, Field(gt=0, lt=1)] = 0.05
    """A round's θ replaces the incumbent only if a one-sided paired t-test over the judge flights finds its
    cost lower at this level."""
    patience: Annotated[int, Field(ge=1)] = 2
    """Stop when this many rounds in a row have not replaced the incumbent."""


_DIFFCTRL_SECTION = ("diffctrl", DiffCtrlConfig, DiffCtrlConfig())


def _training_windows(inputs: MethodInputs):
    """DiffCtrl's windows of the training flights, with θ_TPC's recorded residuals."""
    spec, E_tr = inputs.refine.diffctrl, inputs.training_data()[0]
    scenarios = inputs.scenarios
    return inputs.task.diffctrl_windows(E_tr, scenarios.W, scenarios.w_bar, spec.window_stride, spec.disturbance)


def _build_diffctrl(inputs: MethodInputs, windows=None) -> Problem:
    """θ plus log diag(Q), log diag(R), starting from the task weights; on the training windows unless given."""
    task = inputs.task
    model, cost, theta0 = task.model, task.cost, inputs.theta0
    windows = _training_windows(inputs) if windows is None else windows
    log_w = np.log(np.concatenate([np.diag(cost.Q), np.diag(cost.R)]))
    radius = inputs.refine.diffctrl.log_weight_radius
    start = np.concatenate([inputs.start, log_w])
    box = inputs.box
    full_box = Box(np.concatenate([box.lower, log_w - radius]), np.concatenate([box.upper, log_w + radius]))
    p, n = model.n_params, model.state_dim

    def split(params):
        return params[:p], controller_cost(params[p : p + n], params[p + n :], cost.P)

    def objective(params, _emp):
        return diffctrl_loss(model, params, theta0, cost, windows)

    return Problem(objective, start, full_box, split)


# -- PC-DiffCtrl -----------------------------------------------------------------------------------------------


def _constrained(problem: Problem, settings, emp0, V, rng, progress=None) -> RefineResult:
    """PC-DiffCtrl's augmented-Lagrangian rounds (:func:`~spc_cli.optim.minimize_with_constraint`), as one result."""
    spec = problem.constrained
    if spec is None:
        raise TypeError("PC-DiffCtrl's solve: a problem without its constraint")  # a bug, not data
    run = minimize_with_constraint(
        spec.objective,
        spec.constraint,
        problem.start,
        problem.box,
        settings,
        rng,
        penalty=spec.penalty,
        max_rounds=spec.max_rounds,
        feasibility_tol=spec.feasibility_tol,
        deployment_cost=V,
        progress=progress,
    )
    spec.result = run
    combined = concatenate_rounds(run.rounds, problem.start, problem.box)
    met = "met" if run.met else "violated"
    numbers = f"g = {run.constraint_value:.2e}, λ = {run.multiplier:.3g}, μ = {run.penalty:g}"
    stationary = f"projected ∇(f + λg) {run.stationarity:.1e} × f's at the start"
    if run.kkt:
        how = f"KKT test: feasible, complementary and stationary ({numbers}; {stationary} ≤ {settings.stationary_factor:g})"
    elif run.complementary:
        how = f"KKT test, not stationary ({numbers}; {stationary} > {settings.stationary_factor:g})"
    else:
        how = f"round limit ({numbers}; {stationary})"
    combined.stop_reason = f"{combined.stop_reason}; constraint {met} at the {how}"
    return combined


def _constrained_diagnostics(problem: Problem, res: RefineResult) -> dict:
    """PC-DiffCtrl counts only with its KKT test met: feasibility, complementary slackness, stationarity in Θ."""
    run = problem.constrained.result if problem.constrained is not None else None
    if run is None:
        raise TypeError("PC-DiffCtrl's diagnostics before its solve")  # a bug, not data
    return {
        "result_counts": bool(res.counts and run.kkt and run.met),
        "constraint_value": run.constraint_value,
        "constraint_met": run.met,
        "multiplier": run.multiplier,
        "penalty": run.penalty,
        "constraint_rounds": len(run.rounds),
    }


def _build_pc_diffctrl(inputs: MethodInputs) -> Problem:
    """DiffCtrl's loss (normalized at its start) subject to L_pred(θ)/L_pred(θ_TPC) − (1 + ε) ≤ 0."""
    model = inputs.task.model
    base = _build_diffctrl(inputs)
    spec = inputs.refine.pc_diffctrl
    epsilon = inputs.method.lam if inputs.method.lam is not None else spec.epsilon
    E_tr, U_tr = inputs.training_data()
    constraint = prediction_constraint(PredictionLoss.from_data(model, E_tr, U_tr), inputs.theta0, epsilon)
    scale_ctrl = max(abs(base.objective(base.start, None).value), 1e-300)

    def control(params):
        f = base.objective(params, None)
        return replace(f, value=f.value / scale_ctrl, gradient=f.gradient / scale_ctrl)

    constrained = ConstrainedProblem(control, constraint, spec.penalty, spec.max_rounds, spec.feasibility_tol)

    def penalized(params, _emp):  # the @lipschitz reading: one solve of the quadratic-penalty form (λ = 0)
        return augmented_lagrangian(control(params), *constraint(params), 0.0, spec.penalty)

    return Problem(
        penalized,
        base.start,
        base.box,
        base.split,
        constrained=constrained,
        solve=_constrained,
        rounds=("multiplier rounds", spec.max_rounds),
        diagnostics=_constrained_diagnostics,
    )


def _pc_sweep(refine) -> tuple[str, float, list[float]]:
    return "ε", refine.pc_diffctrl.epsilon, list(refine.pc_diffctrl.sweep)


# -- DiffCtrl on plant rollouts --------------------------------------------------------------------------------


@dataclass
class JudgedRound:
    """One controller the held-out judge flew: its parameters, its judge flights' costs (K,), the one-sided paired
    test's p-value against the incumbent it challenged (NaN for round 0, θ_TPC's own), and whether it won."""

    params: np.ndarray
    costs: np.ndarray
    p_value: float
    adopted: bool


class RolloutFlights:
    """DiffCtrl (plant rollouts)'s flights: training flights, and a held-out judge of the controller it deploys.

    Each round first flies ``refine.onpolicy.flights_per_update`` training flights with the LQR of the incumbent
    θ (the collect code); their windows (residuals under θ_TPC, the world model DiffCtrl scores plans with) join
    the training windows. The judge is ``judge_flights`` closed-loop runs drawn once from the method's own stream
    (:meth:`~spc_cli.systems.base.Task.held_out_cases`: the same initial states and noise for every controller it
    judges, common random numbers), flown by the MPC evaluate would deploy: θ, the learned weights, the evaluated
    disturbance treatment, no excitation; each run is scored by the task's cost eq. (2), as evaluate's
    closed-loop cost is. Nothing trains on the judge's flights, and neither the test flights of collect nor the
    deployment scenarios are read. Every flight counts in the budget (iter-LS's: flights_per_update × updates).
    """

    def __init__(self, inputs: MethodInputs, E: np.ndarray, U: np.ndarray, windows, split):
        refine = inputs.refine
        self.task, self.split = inputs.task, split
        self.pool = OnPolicyData(inputs, E, U, refine.onpolicy.flights_per_update)
        self.windows, self.theta0, self.w_bar = windows, inputs.theta0, inputs.scenarios.w_bar
        self.E_train, self.U_train = E, U
        self.diffctrl = refine.diffctrl
        spec = refine.rollout_diffctrl
        self.cases = inputs.task.held_out_cases(
            inputs.rng(f"judge-{stream_of(inputs.method.model)}"), spec.judge_flights
        )
        self.mode = inputs.config.disturbance_mode(inputs.method.model)
        self.bound = divergence_bound(E)
        self.budget = refine.onpolicy.flights_per_update * refine.n_updates
        self.flown = 0  # flights of its own so far: training and judge
        self.judged: list[JudgedRound] = []
        self.chosen: int | None = None  # the judged round it keeps (0: θ_TPC's own controller)
        self.stopped = False
        self.failure: str | None = None  # why a round's training flights could not be used, where one failed

    @property
    def round_cost(self) -> int:
        """Flights one more round costs: its training flights and the judge."""
        return self.pool.budget + len(self.cases)

    def judge(self, params: np.ndarray) -> np.ndarray:
        """(K,) the task's cost eq. (2) of each judge flight flown by params' deployed MPC; +inf where it diverged."""
        task = self.task
        theta, ctrl = self.split(params)
        preview = controller_preview(task.model, self.mode, theta, self.E_train, self.U_train, self.w_bar)
        with watching_divergence(self.bound):
            batch = task.closed_loop(theta, self.cases, mode=self.mode, w_bar=preview, controller_cost=ctrl)
        self.flown += len(self.cases)
        costs = np.array([float(lq_cost(f.E[None], f.dU[None], task.cost)[0]) for f in batch.flights])
        diverged = np.array([bool(beyond_bound(f.E, self.bound).any()) for f in batch.flights])
        return np.where(diverged, np.inf, costs)

    def train(self, params: np.ndarray, p: int) -> None:
        """Fly one batch of training flights with the LQR of params' θ; pool them as windows."""
        pool, task = self.pool, self.task
        before = pool.E.shape[0]
        pool.fly(params[:p])
        self.flown += pool.budget
        E, dU = pool.E[before:], pool.U[before:]
        W = residuals(task.model, self.theta0, E, dU)
        cfg = self.diffctrl
        new = task.diffctrl_windows(E, W, self.w_bar, cfg.window_stride, cfg.disturbance)
        self.windows = concatenate_windows(self.windows, new)


def rollout_rounds(problem: Problem, settings, V, rng, progress, *, spec, p: int, detail) -> RefineResult:
    """DiffCtrl on plant rollouts: trust-region rounds, each on its new training flights, each judged.

    Round 0 is θ_TPC's own controller (the start), flown by the judge like every round. Round r flies its
    training flights with the incumbent's LQR, optimizes the loss on the windows so far inside
    Θ ∩ (incumbent ± Δ·D) to the stopping rule, and flies the judge with the result; the result replaces the
    incumbent only if a one-sided paired t-test over the judge's common flights finds its cost lower at
    ``test_level`` (:func:`~spc_cli.optim.paired_improvement_p_value`). Rounds stop when ``patience`` of them in a
    row have not won, or when the flight budget has no room for another; every round optimized is judged. The
    result is the incumbent, and its trace ends there (the rounds after the last win are left out of it).
    """
    flights = problem.rollout
    most = max((flights.budget - len(flights.cases)) // flights.round_cost, 1)
    incumbent = problem.start
    incumbent_costs = flights.judge(incumbent)
    flights.judged.append(JudgedRound(incumbent.copy(), incumbent_costs, float("nan"), True))
    flights.chosen = 0
    rounds: list[RefineResult] = []
    waited = 0
    while flights.flown + flights.round_cost <= flights.budget:
        try:
            flights.train(incumbent, p)
        except (DataError, NumericalError) as exc:
            flights.failure = f"the training flights of round {len(rounds) + 1} failed: {exc}"
            detail(flights.failure)
            break
        region = trust_region(problem.box, incumbent, spec.trust_radius)
        res = optimize(
            problem.objective, incumbent, incumbent, region, warm_start(settings, rounds), rng, deployment_cost=V
        )
        res.trace["theta_emp_updated"][0] = True  # the round trains on windows that grew by its new flights
        rounds.append(res)
        costs = flights.judge(res.theta)
        p_value = paired_improvement_p_value(costs, incumbent_costs)
        won = p_value < spec.test_level
        flights.judged.append(JudgedRound(res.theta.copy(), costs, p_value, won))
        if progress is not None:
            progress(len(rounds), most)
        if won:
            incumbent, incumbent_costs, waited = res.theta, costs, 0
            flights.chosen = len(flights.judged) - 1
        else:
            waited += 1
        if waited >= spec.patience:
            flights.stopped = True
            break
    if not rounds:
        raise NumericalError("rollout-diffctrl: no round was flown (its first training flights failed)")
    return rollout_result(rounds, problem, flights, spec)


def rollout_result(rounds: list[RefineResult], problem: Problem, flights: RolloutFlights, spec) -> RefineResult:
    """The rounds as one result that ends at the kept θ: the trace up to its round (θ_TPC's: the start row alone),
    each row's boundary share against Θ, the judge's mean cost at each judged round's last row, and the stop."""
    combined = concatenate_rounds(rounds, problem.start, problem.box)
    chosen = flights.chosen or 0
    ends = np.cumsum([res.trace["loss"].size for res in rounds]) - 1
    keep = int(ends[chosen - 1]) + 1 if chosen > 0 else 1
    judged_cost = np.full(combined.trace["loss"].size, np.nan)
    p_values = np.full(combined.trace["loss"].size, np.nan)
    judged_cost[0] = float(np.mean(flights.judged[0].costs))
    for r, end in enumerate(ends, start=1):
        judged_cost[end], p_values[end] = float(np.mean(flights.judged[r].costs)), flights.judged[r].p_value
    combined.trace["held_out_cost"] = judged_cost
    combined.trace["held_out_p_value"] = p_values
    combined.trace["on_boundary_fraction"] = np.array([problem.box.on_boundary_fraction(th) for th in combined.thetas])
    combined.trace = {name: column[:keep] for name, column in combined.trace.items()}
    combined.thetas = combined.thetas[:keep]
    combined.theta = flights.judged[chosen].params
    combined.steps = int(sum(res.steps for res in rounds[:chosen]))
    why = f"{spec.patience} rounds in a row did not win" if flights.stopped else "no flights left for another round"
    if flights.failure is not None:
        why = flights.failure
    kept = (
        f"round {chosen} of {len(rounds)} kept (p = {flights.judged[chosen].p_value:.2g} against its incumbent)"
        if chosen
        else f"θ_TPC's own controller kept: no round of {len(rounds)} beat it"
    )
    combined.stop_reason += (
        f"; held-out rule: {kept}, one-sided paired t-test over {len(flights.cases)} common judge flights at level "
        f"{spec.test_level:g} ({why})"
    )
    return combined


def _rollout_diagnostics(problem: Problem, res: RefineResult) -> dict:
    """The held-out rule's choice: the kept round, its p-value, its judge cost against θ_TPC's, the closest round."""
    flights = problem.rollout
    chosen = flights.chosen or 0  # the rounds judge round 0 first: a choice is always made
    kept, own = flights.judged[chosen], float(np.mean(flights.judged[0].costs))
    diag = {
        "held_out_round": chosen,
        "held_out_stopped": flights.stopped,
        "held_out_rounds": len(flights.judged) - 1,
        "held_out_p_value": kept.p_value,  # NaN where it kept θ_TPC's own controller (round 0)
        "held_out_cost_ratio": float(np.mean(kept.costs) / own),
    }
    challengers = flights.judged[1:]
    if challengers:  # the closest any round came, won or not: its judge cost over round 0's, its p-value
        best = min(challengers, key=lambda r: float(np.mean(r.costs)))
        diag.update(
            held_out_best_round_ratio=float(np.mean(best.costs) / own),
            held_out_min_p_value=float(min(r.p_value for r in challengers)),
        )
    return diag


def _rollout_flights(problem: Problem, n_train: int, rounds: np.ndarray) -> tuple[int, np.ndarray]:
    """Its plant flights, the judge's too: round r's iterates were trained on its flights; before them flew
    round 0's judge and r − 1 rounds."""
    flights = problem.rollout
    return n_train + flights.flown, n_train + flights.round_cost * rounds


def _build_rollout(inputs: MethodInputs) -> Problem:
    """DiffCtrl's parameters and loss, on windows that grow with the method's own flights."""
    task, refine = inputs.task, inputs.refine
    E_tr, U_tr = inputs.training_data()
    windows = _training_windows(inputs)
    base = _build_diffctrl(inputs, windows)  # its parameters, start and box (the windows built once)
    flights = RolloutFlights(inputs, E_tr, U_tr, windows, base.split)
    model, cost, theta0 = task.model, task.cost, inputs.theta0

    def objective(params, _emp):
        return diffctrl_loss(model, params, theta0, cost, flights.windows)

    spec, p, method = refine.rollout_diffctrl, model.n_params, inputs.method.model

    def solve(problem, settings, emp0, V, rng, progress=None):
        def detail(message):
            inputs.detail(f"refine {method}, seed {inputs.seed}: {message}")

        return rollout_rounds(problem, settings, V, rng, progress, spec=spec, p=p, detail=detail)

    return Problem(
        objective,
        base.start,
        base.box,
        base.split,
        onpolicy=flights.pool,
        rollout=flights,
        solve=solve,
        rounds=("data rounds", refine.n_updates),
        diagnostics=_rollout_diagnostics,
        flights=_rollout_flights,
        fixed_objective=False,
    )


def _check_judge_budget(cfg, source: str) -> None:
    """The judge of its start and, per round, new training flights and the judge again, within the on-policy
    budget (iter-LS's): at least one round must fit."""
    refine = cfg.refine
    budget = refine.onpolicy.flights_per_update * refine.n_updates
    judge = refine.rollout_diffctrl.judge_flights
    one_round = 2 * judge + refine.onpolicy.flights_per_update
    if budget < one_round:
        raise config_error(
            source,
            "refine.rollout_diffctrl.judge_flights",
            judge,
            f"a flight budget of at least one round for {ROLLOUT_DIFFCTRL.name}: the judge of its start and of one "
            f"round ({judge} flights each) plus one round's {refine.onpolicy.flights_per_update} training flights "
            f"make {one_round}, more than refine.onpolicy's budget of {budget} (flights_per_update × updates); lower "
            "judge_flights or raise refine.onpolicy.updates",
        )


def _describe_diffctrl(about: DescriptionInputs) -> str:
    settings = about.config.refine.diffctrl
    plans = {"none": "no disturbance model", "preview": "the +preview rows of W̄", "preview-full": "all rows of W̄"}
    return (
        "**DiffCtrl** (Amos et al., 2018): learns θ and log diag(Q), log diag(R) (within "
        f"±{settings.log_weight_radius:g} of the task weights' logs) by back-propagating through the "
        "MPC layer the loss mean_s J_task(x_{0,s}, U_s*(θ, Q, R); θ_TPC, W_s): each window s starts at a recorded "
        "state of a training trajectory, U_s* is the controller's QP solution there (input bounds included; it "
        f"plans with {plans[settings.disturbance]}), and the plan is scored with the task weights under "
        "θ_TPC driven by that window's recorded residuals W_s (the data SPC uses, no more). Gradients by implicit "
        "differentiation of the QP's KKT conditions at the solution with the active bounds held. Its controller "
        "keeps the learned weights at evaluation."
    )


def _describe_pc_diffctrl(about: DescriptionInputs) -> str:
    return labelled_item(
        PC_DIFFCTRL.info.label,
        "DiffCtrl's loss subject to L_pred(θ) ≤ (1 + ε)·L_pred(θ_TPC), the ε-constraint form of "
        "CW-Reg (bounded by construction), solved by augmented-Lagrangian rounds (each an inner solve to the "
        "optimizer's stopping rule, then λ ← max(0, λ + μg)); DiffCtrl's loss in place of R-SPC's regret, whose "
        "minimizer is θ_emp, the least-squares fit (so it would return iter-LS)",
    )


def _describe_rollout(about: DescriptionInputs) -> str:
    return labelled_item(
        ROLLOUT_DIFFCTRL.info.label,
        "DiffCtrl trained on its own plant rollouts: each round first flies training "
        "flights with the LQR of its incumbent θ (the collect policy), whose windows join the training windows, then "
        "optimizes inside a trust region of Θ's half-widths around the incumbent; a held-out judge flies the "
        "controller it would deploy (its MPC with the learned weights, as evaluate flies it, without a disturbance "
        "preview: its +preview row deploys the θ this plain judge chose) on the same held-out flights every round "
        "(common random numbers), θ_TPC's own controller first (round 0), and a round replaces the incumbent only if "
        "a one-sided paired t-test over those flights finds its cost (eq. (2)) lower at "
        "`refine.rollout_diffctrl.test_level`; every flight, the judge's included, counts in the budget (iter-LS's)",
    )


DIFFCTRL = MethodUnit(
    MethodInfo(
        "diffctrl",
        "DiffCtrl",
        "θ and the controller's diagonal weights learned through the MPC layer (Amos et al., 2018)",
        needs_plant_data=True,
        learns_weights=True,
    ),
    _describe_diffctrl,
    sections=(_DIFFCTRL_SECTION,),
    build=_build_diffctrl,
)
PC_DIFFCTRL = MethodUnit(
    MethodInfo(
        "pc-diffctrl",
        "PC-DiffCtrl",
        "DiffCtrl's loss subject to L_pred(θ) ≤ (1 + ε) L_pred(θ_TPC), by an augmented Lagrangian (@<ε>: one ε)",
        needs_plant_data=True,
        covered_by_theory=False,
        has_sweep=True,
        candidate=True,
        learns_weights=True,
        lipschitz_reading=False,  # the step-rule reading is the paper's methods' question, not this one's
    ),
    _describe_pc_diffctrl,
    sections=(_DIFFCTRL_SECTION, ("pc_diffctrl", PCDiffCtrlConfig, PCDiffCtrlConfig())),
    build=_build_pc_diffctrl,
    sweep=_pc_sweep,
)
ROLLOUT_DIFFCTRL = MethodUnit(
    MethodInfo(
        "rollout-diffctrl",
        "DiffCtrl (plant rollouts)",
        "DiffCtrl on its own plant flights in trust-region rounds, each kept only if held-out flights say it is better",
        needs_plant_data=True,
        onpolicy=True,
        covered_by_theory=False,
        candidate=True,
        held_out_judge=True,
        learns_weights=True,
        lipschitz_reading=False,  # its rounds fly between trust-region solves: a constant step is not it
    ),
    _describe_rollout,
    sections=(
        _DIFFCTRL_SECTION,
        ("rollout_diffctrl", RolloutDiffCtrlConfig, RolloutDiffCtrlConfig()),
        ("onpolicy", OnPolicyConfig, OnPolicyConfig()),
    ),
    build=_build_rollout,
    validate=_check_judge_budget,
)
