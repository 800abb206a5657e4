"""Stage refine: projected-gradient refinement per method; write refine/<method>/model.npz + trace.parquet."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from ..artifacts import write_npz, write_parquet
from ..config import resolve_box
from ..diffctrl import concatenate_windows, controller_cost, diffctrl_loss
from ..errors import ConfigError, DataError, NumericalError, raise_if_interrupted
from ..lq import lq_cost
from ..methods import LIPSCHITZ_SUFFIX, METHODS, Method, base_method, parse_method
from ..mpc import beyond_bound, divergence_bound, watching_divergence
from ..progress import Progress
from ..refine import (
    REPRODUCIBLE_RELATIVE,
    ROUNDING_PROBE_SIZE,
    Box,
    ConstrainedRun,
    OptimizerSettings,
    RefineDiverged,
    RefineResult,
    minimize_with_constraint,
    optimize,
    paired_improvement_p_value,
    trust_region,
    warm_start,
)
from ..surrogates import (
    ScenarioSet,
    augmented_lagrangian,
    cw_reg_objective,
    disturbance_spread_cost,
    plan_only_objective,
    regret_objective,
    spc_surrogate,
)
from ..sysid import (
    PooledLeastSquares,
    PredictionLoss,
    empirical_evaluation_parameter,
    noise_model_least_squares,
    prediction_constraint,
    prediction_mse,
    residuals,
    weighted_least_squares,
)
from ..theory import gradient_mapping_bound, path_diagnostics
from .common import (
    RunContext,
    check_method_names,
    controller_preview,
    deployment_scenarios,
    load_scenarios,
    load_trajectories,
    trajectories_frame,
)
from .rounding import OtherRounding

__all__ = [
    "refine_start",
    "OnPolicyData",
    "MethodSetup",
    "ConstrainedProblem",
    "RolloutFlights",
    "JudgedRound",
    "CLOSED_FORM_METHODS",
    "optimizer_settings",
    "RefineInputs",
    "refine_inputs",
    "run",
]


def _box(ctx: RunContext, theta0: np.ndarray) -> Box:
    """Θ: the config box (around θ_TPC or θ_nominal) intersected with the model's admissible range.

    A box that leaves some parameter no admissible value is a ConfigError naming ``refine.box``.
    """
    spec = ctx.config.refine.box
    model = ctx.task.model
    center = _prior(ctx) if spec.center == "nominal" else theta0
    lo, hi = resolve_box(spec, center, *model.admissible_range(), str(ctx.config_path), model.names)
    return Box(lo, hi)


def _box_membership(ctx: RunContext, box: Box, theta0: np.ndarray) -> dict:
    """Which entries of θ_TPC and of θ_nominal (where the system has one) lie outside Θ, by name ("" = none)."""
    names = np.array(ctx.task.model.names)

    def outside(theta):
        return ",".join(names[(theta < box.lower) | (theta > box.upper)])

    nominal = ctx.task.theta_nominal
    return {
        "tpc_outside_theta": outside(theta0),
        "nominal_outside_theta": None if nominal is None else outside(nominal),
    }


def _terminal_weight_text(cfg) -> str:
    return "DARE of θ_TPC (held fixed)" if cfg.cost.P == "dare" else "given in cost.P"


def refine_start(ctx: RunContext, theta0: np.ndarray) -> np.ndarray:
    """θ^(0) of every refine method: θ_TPC, or the physics prior (``refine.start: nominal``)."""
    return _prior(ctx).copy() if ctx.config.refine.start == "nominal" else theta0


def _prior(ctx: RunContext) -> np.ndarray:
    """θ_nominal of the task (the config refuses a prior-based box or start on a system without one)."""
    prior = ctx.task.theta_nominal
    if prior is None:
        raise ConfigError(f"{ctx.config_path}: refine: this system has no physics prior θ_nominal")
    return prior


class OnPolicyData:
    """Pooled training data that grows with on-policy flights (all in model coordinates).

    Each update flies ``budget`` new flights with the LQR of the current θ through the task's
    collect (the same plant code as `spc collect`), pools them, refits θ_emp by least squares on
    the pool, and refreshes the residual scenarios from the pool (residuals under θ_emp).
    """

    def __init__(self, ctx: RunContext, method: str, E: np.ndarray, U: np.ndarray, budget: int):
        self.ctx, self.task, self.budget = ctx, ctx.task, budget
        self.E, self.U = E, U
        self.least_squares = PooledLeastSquares(ctx.task.model)
        self.least_squares.add(E, U)
        self.rng = ctx.rng(f"onpolicy-{_stream(method)}")
        self.batches: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    @property
    def flights(self) -> int:
        return self.E.shape[0]

    def fly(self, theta: np.ndarray) -> None:
        X, U, R = self.task.collect(self.rng, self.budget, policy_theta=theta)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            raise NumericalError("on-policy flights with the current θ produced NaN or Inf (unstable controller)")
        grown = float(np.abs(X - R).max()) / (1.0 + float(np.abs(self.E).max()))
        if grown > 1e6:  # the current θ's LQR destabilized the plant: the pool would lose its rank to rounding
            raise NumericalError(
                f"the LQR of the current θ destabilized the plant: its flights grew to {grown:.1e} × the training data"
            )
        E, dU = self.task.model_coordinates(X, U, R)
        self.batches.append((X, U, R, theta.copy()))
        self.E, self.U = np.concatenate([self.E, E]), np.concatenate([self.U, dU])
        self.least_squares.add(E, dU)

    def refit(self):
        """(θ_emp, scenarios) from the pool: LS, then the pool's residuals under θ_emp."""
        model = self.task.model
        theta_emp = self.least_squares.fit().theta
        return theta_emp, ScenarioSet(x0=self.E[:, 0].copy(), W=residuals(model, theta_emp, self.E, self.U))


@dataclass
class MethodSetup:
    """What the projected-gradient loop needs for one method.

    ``start`` and ``box`` live in the method's own parameter space (θ, or θ plus log weights for
    DiffCtrl); ``split`` maps a point of it to (θ, controller cost or None).
    """

    objective: Callable
    start: np.ndarray
    box: Box
    split: Callable
    update_theta_emp: Callable | None = None
    tau: int = 0
    onpolicy: OnPolicyData | None = None
    #: Theorem 5 is about a fixed objective: U-SPC's changes at every θ_emp update, the on-policy ones with the data
    covered_by_theory: bool = True
    #: a method with a constraint g(θ) ≤ 0 (PC-DiffCtrl): optimized by augmented-Lagrangian rounds
    constrained: ConstrainedProblem | None = None
    #: DiffCtrl on plant rollouts: flies its own flights between trust-region rounds
    rollout: RolloutFlights | None = None
    #: a multi-start method (the ceiling): (label, start) pairs; the lowest objective among the runs that count wins
    starts: list[tuple[str, np.ndarray]] | None = None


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
class _SetupInputs:
    """What every method's setup starts from: θ_TPC (CW-Reg's scales, DiffCtrl's world model), the scenarios,
    Θ, the start, the training data (read on demand) and, for the ceiling only, the deployment scenarios."""

    ctx: RunContext
    method: Method
    scenarios: ScenarioSet
    theta0: np.ndarray
    box: Box
    start: np.ndarray
    training_data: Callable
    deployment: tuple | None


def _theta_only(params):
    return params, None


def _plan_only_setup(a: _SetupInputs) -> MethodSetup:
    model, cost = a.ctx.task.model, a.ctx.task.cost
    return MethodSetup(lambda th, _emp: plan_only_objective(model, th, a.scenarios, cost), a.start, a.box, _theta_only)


def _spc_setup(a: _SetupInputs) -> MethodSetup:
    """F-SPC (θ_emp fixed) and U-SPC (θ_emp recomputed by eq. (7) every τ accepted iterations)."""
    model, cost = a.ctx.task.model, a.ctx.task.cost
    setup = MethodSetup(lambda th, emp: spc_surrogate(model, th, emp, a.scenarios, cost), a.start, a.box, _theta_only)
    if a.method.base == "u-spc":

        def update(th):
            emp = empirical_evaluation_parameter(model, th, a.scenarios, cost)
            return emp.theta_emp, emp.distance

        setup.update_theta_emp, setup.tau = update, a.ctx.config.refine.tau
    return setup


def _ceiling_setup(a: _SetupInputs) -> MethodSetup:
    """The reference argmin_Θ V, with the truth (the plant and deployment scenarios of its own).

    It minimizes V on a draw of deployment scenarios other than the one V is reported on
    (``refine.ceiling.separate_draw``), from θ_TPC, θ_true (where it is in the model class, projected onto Θ) and
    ``random_starts`` seeded points of Θ, and keeps the lowest of the runs whose result counts.
    """
    task, spec = a.ctx.task, a.ctx.config.refine.ceiling
    draw = task.deployment_scenarios(a.ctx.rng("deploy-ceiling")) if spec.separate_draw else a.deployment

    def objective(th, _emp):
        return task.deployment_objective(th, a.scenarios.w_bar, draw)

    starts: list[tuple[str, np.ndarray]] = []
    if "tpc" in spec.starts:
        starts.append(("θ_TPC" if a.ctx.config.refine.start == "tpc" else "θ_nominal", a.start))
    truth = task.theta_true
    if "truth" in spec.starts and truth is not None:
        starts.append(("θ_true", a.box.project(np.asarray(truth, dtype=float))))
    rng = a.ctx.rng("ceiling-starts")
    for j in range(spec.random_starts):
        starts.append((f"random {j + 1}", a.box.lower + rng.random(a.box.lower.shape) * a.box.width))
    if not starts:
        raise ConfigError(
            f"{a.ctx.config_path}: refine.ceiling: no start (θ_true is not in this model class); set random_starts ≥ 1"
        )
    return MethodSetup(objective, starts[0][1], a.box, _theta_only, starts=starts)


def _onpolicy_setup(a: _SetupInputs) -> MethodSetup:
    """U-SPC (on-policy) and R-SPC: new flights at each update, θ_emp refitted on the pool."""
    cfg, model, cost = a.ctx.config, a.ctx.task.model, a.ctx.task.cost
    E_tr, U_tr = a.training_data()
    pool = OnPolicyData(a.ctx, a.method.name, E_tr, U_tr, cfg.refine.onpolicy.flights_per_update)
    state = {"scenarios": a.scenarios}
    rho = cfg.refine.onpolicy.rho
    if a.method.base == "r-spc":

        def objective(th, emp):
            return regret_objective(model, th, emp, state["scenarios"], cost, a.theta0, rho)
    else:

        def objective(th, emp):
            return spc_surrogate(model, th, emp, state["scenarios"], cost)

    def update(th):
        pool.fly(th)
        emp, state["scenarios"] = pool.refit()
        return emp, float(np.linalg.norm(emp - th))

    return MethodSetup(objective, a.start, a.box, _theta_only, update, 0, pool)


def _cw_reg_setup(a: _SetupInputs) -> MethodSetup:
    """CW-Reg at the config's λ, or at a sweep point's (cw-reg@<λ>)."""
    cfg, model, cost = a.ctx.config, a.ctx.task.model, a.ctx.task.cost
    E_tr, U_tr = a.training_data()
    lam = a.method.lam if a.method.lam is not None else cfg.refine.cw_reg.lam
    pred = PredictionLoss.from_data(model, E_tr, U_tr)
    scale_pred = max(pred.value(a.theta0), 1e-300)
    scale_ctrl = plan_only_objective(model, a.theta0, a.scenarios, cost).value

    def objective(th, _emp):
        return cw_reg_objective(model, th, a.scenarios, cost, pred, lam, scale_pred, scale_ctrl)

    return MethodSetup(objective, a.start, a.box, _theta_only)


def _diffctrl_training_windows(a: _SetupInputs):
    """DiffCtrl's windows of the training flights, with θ_TPC's recorded residuals."""
    spec, E_tr = a.ctx.config.refine.diffctrl, a.training_data()[0]
    return a.ctx.task.diffctrl_windows(E_tr, a.scenarios.W, a.scenarios.w_bar, spec.window_stride, spec.disturbance)


def _diffctrl_setup(a: _SetupInputs, windows=None) -> MethodSetup:
    """θ plus log diag(Q), log diag(R), starting from the task weights; on the training windows unless given."""
    cfg, task = a.ctx.config, a.ctx.task
    model, cost = task.model, task.cost
    windows = _diffctrl_training_windows(a) if windows is None else windows
    log_w = np.log(np.concatenate([np.diag(cost.Q), np.diag(cost.R)]))
    radius = cfg.refine.diffctrl.log_weight_radius
    start = np.concatenate([a.start, log_w])
    full_box = Box(np.concatenate([a.box.lower, log_w - radius]), np.concatenate([a.box.upper, log_w + radius]))
    p, n = model.n_params, model.state_dim

    def split(params):
        return params[:p], controller_cost(params[p : p + n], params[p + n :], cost.P)

    def objective(params, _emp):
        return diffctrl_loss(model, params, a.theta0, cost, windows)

    return MethodSetup(objective, start, full_box, split)


def _pc_diffctrl_setup(a: _SetupInputs) -> MethodSetup:
    """DiffCtrl's loss (normalized at its start) subject to L_pred(θ)/L_pred(θ_TPC) − (1 + ε) ≤ 0."""
    cfg, model = a.ctx.config, a.ctx.task.model
    base = _diffctrl_setup(a)
    spec = cfg.refine.pc_diffctrl
    epsilon = a.method.lam if a.method.lam is not None else spec.epsilon
    E_tr, U_tr = a.training_data()
    constraint = prediction_constraint(PredictionLoss.from_data(model, E_tr, U_tr), a.theta0, epsilon)
    scale_ctrl = max(abs(base.objective(base.start, None).value), 1e-300)

    def control(params):
        f = base.objective(params, None)
        return replace(f, value=f.value / scale_ctrl, gradient=f.gradient / scale_ctrl)

    problem = ConstrainedProblem(control, constraint, spec.penalty, spec.max_rounds, spec.feasibility_tol)

    def penalized(params, _emp):  # the @lipschitz reading: one solve of the quadratic-penalty form (λ = 0)
        return augmented_lagrangian(control(params), *constraint(params), 0.0, spec.penalty)

    return MethodSetup(penalized, base.start, base.box, base.split, constrained=problem)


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

    def __init__(self, ctx: RunContext, method: str, E: np.ndarray, U: np.ndarray, windows, theta0, scenarios, split):
        cfg = ctx.config
        self.ctx, self.task, self.split = ctx, ctx.task, split
        self.pool = OnPolicyData(ctx, method, E, U, cfg.refine.onpolicy.flights_per_update)
        self.windows, self.theta0, self.w_bar = windows, theta0, scenarios.w_bar
        self.E_train, self.U_train = E, U
        spec = cfg.refine.rollout_diffctrl
        self.cases = ctx.task.held_out_cases(ctx.rng(f"judge-{_stream(method)}"), spec.judge_flights)
        self.mode = cfg.disturbance_mode(method)
        self.bound = divergence_bound(E)
        self.budget = cfg.refine.onpolicy.flights_per_update * cfg.refine.n_updates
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
        preview = controller_preview(task, self.mode, theta, self.E_train, self.U_train, self.w_bar)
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
        cfg = self.ctx.config.refine.diffctrl
        new = task.diffctrl_windows(E, W, self.w_bar, cfg.window_stride, cfg.disturbance)
        self.windows = concatenate_windows(self.windows, new)


def _rollout_diffctrl_setup(a: _SetupInputs) -> MethodSetup:
    """DiffCtrl's parameters and loss, on windows that grow with the method's own flights."""
    task = a.ctx.task
    E_tr, U_tr = a.training_data()
    windows = _diffctrl_training_windows(a)
    base = _diffctrl_setup(a, windows)  # its parameters, start and box (the windows built once)
    flights = RolloutFlights(a.ctx, a.method.name, E_tr, U_tr, windows, a.theta0, a.scenarios, base.split)
    model, cost = task.model, task.cost

    def objective(params, _emp):
        return diffctrl_loss(model, params, a.theta0, cost, flights.windows)

    setup = MethodSetup(objective, base.start, base.box, base.split, rollout=flights)
    setup.onpolicy = flights.pool
    return setup


#: each refine method with a step rule, and how its objective, start and box are built (the registry in
#: :mod:`spc_cli.methods` says what each method is; a test holds the two to the same names)
METHOD_SETUPS: dict[str, Callable[[_SetupInputs], MethodSetup]] = {
    "f-spc": _spc_setup,
    "u-spc": _spc_setup,
    "plan-only": _plan_only_setup,
    "cw-reg": _cw_reg_setup,
    "diffctrl": _diffctrl_setup,
    "pc-diffctrl": _pc_diffctrl_setup,
    "rollout-diffctrl": _rollout_diffctrl_setup,
    "u-spc-onpolicy": _onpolicy_setup,
    "r-spc": _onpolicy_setup,
    "ceiling": _ceiling_setup,
}


def _setup(ctx: RunContext, method: str, scenarios, theta0, box, needs_data, deployment=None) -> MethodSetup:
    """The objective, start and box of one method; θ0 is θ_TPC (CW-Reg's scales, DiffCtrl's world model).

    ``deployment`` (the deployment scenarios of Definition 1) only for the ``ceiling`` reference.
    """
    parsed = parse_method(method)
    build = METHOD_SETUPS.get(parsed.base)
    if build is None:  # unreachable after run()'s check: never guess a method
        raise ConfigError(f"refine: no method {method!r} with a step rule")
    start = refine_start(ctx, theta0)
    setup = build(_SetupInputs(ctx, parsed, scenarios, theta0, box, start, needs_data, deployment))
    setup.covered_by_theory = parsed.info.covered_by_theory
    return setup


def _iter_ls(ctx: RunContext, theta0, E_tr, U_tr, V) -> tuple[np.ndarray, pd.DataFrame, dict, OnPolicyData]:
    """The `iter-ls` baseline: the same flight budget as the on-policy methods, plain repeated least squares.

    At each of the ``refine.onpolicy.updates`` updates: fly the LQR of the current θ, pool, θ ← LS(pool).
    One trace row per update; the ``flights`` column aligns it with the other on-policy methods.
    """
    cfg = ctx.config
    pool = OnPolicyData(ctx, "iter-ls", E_tr, U_tr, cfg.refine.onpolicy.flights_per_update)
    start = refine_start(ctx, theta0)
    theta, thetas, rows = start.copy(), [start.copy()], []
    for j in range(cfg.refine.n_updates + 1):
        if j > 0:
            pool.fly(theta)
            theta = pool.least_squares.fit().theta
            thetas.append(theta.copy())
        rows.append(
            {
                "iter": j,
                "loss": prediction_mse(ctx.task.model, theta, pool.E, pool.U),
                "grad_norm": np.nan,
                "gradient_mapping_norm": np.nan,
                "step": float(np.linalg.norm(thetas[-1] - thetas[-2])) if j > 0 else np.nan,
                "on_boundary_fraction": 0.0,
                "theta_emp_updated": j > 0,
                "theta_emp_distance": np.nan,
                "deployment_cost": V(theta) if V is not None else np.nan,
                "flights": pool.flights,
            }
        )
    frame = pd.DataFrame(rows)
    frame["bias"] = np.nan
    for k in range(theta.size):
        frame[f"theta{k}"] = np.array(thetas)[:, k]
    diag = _closed_form_diagnostics(
        "least squares",
        "updates done",
        cfg.refine.n_updates,
        f"{cfg.refine.n_updates} least-squares refits on the growing pool (no step rule)",
        float(frame.loss.iloc[0]),
        float(frame.loss.iloc[-1]),
        float(np.linalg.norm(theta - start)),
    )
    if V is not None:
        diag.update(_deployment_diagnostics(frame["deployment_cost"].to_numpy()))
    diag["n_plant_flights"] = pool.flights
    diag["result_counts"] = True  # a closed form at every update: its whole flight budget spent
    return theta, frame, diag, pool


def _ar_ls(ctx: RunContext, theta0, E_tr, U_tr, V) -> tuple[np.ndarray, pd.DataFrame, dict, None]:
    """The `ar-ls` candidate: least squares with an AR(1) noise model with intercept on the training flights, θ in Θ.

    :func:`~spc_cli.sysid.noise_model_least_squares` to its optimizer's ``tol`` and ``max_evaluations``;
    two trace rows (θ_TPC, the fit), no new flights.
    """
    settings, box = ctx.config.refine.optimizer_for("ar-ls"), _box(ctx, theta0)
    fit = noise_model_least_squares(
        ctx.task.model,
        E_tr,
        U_tr,
        tol=settings.tol,
        max_evaluations=settings.max_evaluations,
        bounds=(box.lower, box.upper),
    )
    frame = _closed_form_trace(theta0, fit.theta, fit.evaluations, [np.nan, fit.losses[-1]], V, E_tr.shape[0])
    stop = "converged" if fit.converged else "evaluation-limit"
    diag = _closed_form_diagnostics(
        "noise-model least squares",
        stop,
        fit.evaluations,
        f"trust-region least squares on (θ, Φ, c) jointly, θ in Θ, {fit.evaluations} evaluations ({stop}: the "
        f"projected gradient fell to {fit.gradient_ratio:.1e} × its start); {int(box.at_bound(fit.theta).sum())} of "
        f"{fit.theta.size} parameters at a bound of Θ; noise model Φ with spectral radius "
        f"{max(abs(np.linalg.eigvals(fit.noise_dynamics))):.3g}, intercept ‖c‖ = {np.linalg.norm(fit.intercept):.3g}",
        fit.losses[0],
        fit.losses[-1],
        float(np.linalg.norm(fit.theta - theta0)),
    )
    if V is not None:
        diag.update(_deployment_diagnostics(frame["deployment_cost"].to_numpy()))
    diag["n_plant_flights"] = E_tr.shape[0]
    diag["result_counts"] = fit.converged  # at its stationarity test, not its evaluation limit
    return fit.theta, frame, diag, None


def _pw_ls(ctx: RunContext, theta0, E_tr, U_tr, V) -> tuple[np.ndarray, pd.DataFrame, dict, None]:
    """The `pw-ls` candidate: eq. (4) with each one-step error weighted by the task's terminal weight P."""
    model, P = ctx.task.model, ctx.task.cost.P
    theta = weighted_least_squares(model, E_tr, U_tr, P).theta
    losses = [prediction_mse(model, th, E_tr, U_tr) for th in (theta0, theta)]
    frame = _closed_form_trace(theta0, theta, 1, losses, V, E_tr.shape[0])
    diag = _closed_form_diagnostics(
        "weighted least squares",
        "closed form",
        1,
        "one weighted least-squares solve (S = P, the task's terminal weight)",
        float(frame.loss.iloc[0]),
        float(frame.loss.iloc[1]),
        float(np.linalg.norm(theta - theta0)),
    )
    if V is not None:
        diag.update(_deployment_diagnostics(frame["deployment_cost"].to_numpy()))
    diag["n_plant_flights"] = E_tr.shape[0]
    diag["result_counts"] = True  # a closed form: its own minimizer, exactly
    return theta, frame, diag, None


def _closed_form_trace(theta0, theta, iterations: int, losses: list, V, flights: int) -> pd.DataFrame:
    """The two-row trace of a closed-form method (θ_TPC, then its θ), in the columns of the step-rule traces."""
    thetas = [theta0, theta]
    frame = pd.DataFrame(
        {
            "iter": [0, iterations],
            "loss": losses,
            "deployment_cost": [V(th) if V is not None else np.nan for th in thetas],
            "flights": [flights] * 2,
            "theta_emp_updated": [False, False],
            "theta_emp_distance": [np.nan] * 2,
            "step": [np.nan, float(np.linalg.norm(theta - theta0))],
            "grad_norm": [np.nan] * 2,
            "gradient_mapping_norm": [np.nan] * 2,
            "on_boundary_fraction": [0.0] * 2,
            "bias": [np.nan] * 2,
        }
    )
    for k in range(theta0.size):
        frame[f"theta{k}"] = np.array(thetas)[:, k]
    return frame


def _closed_form_diagnostics(rule, stop, iterations, diagnosis, initial, final, displacement) -> dict:
    """The diagnostics row of a method without a step rule (iter-LS, AR-LS): the step-rule columns empty."""
    return {
        "rule": rule,
        "stop_reason": stop,
        "iterations": iterations,
        "evaluations": float(iterations + 1),
        "displacement_box_final": np.nan,
        "diagnosis": diagnosis,
        "covered_by_theory": False,
        "step_size": np.nan,
        "lipschitz_estimate": np.nan,
        "max_path_lipschitz": np.nan,
        "eta_times_path_lipschitz": np.nan,
        "theorem1_bound_holds": None,
        "surrogate_initial": initial,
        "surrogate_final": final,
        "surrogate_decrease": initial - final,
        "surrogate_still_falling": False,
        "boundary_fraction_final": 0.0,
        "theta_displacement": displacement,
    }


def _deployment_diagnostics(Vs: np.ndarray) -> dict:
    return {
        "deployment_cost_initial": float(Vs[0]),
        "deployment_cost_final": float(Vs[-1]),
        "deployment_cost_fell": bool(Vs[-1] < Vs[0]),
        "bias_lipschitz_empirical": np.nan,
        "transfer_condition_holds": None,
    }


#: the refine methods without a step rule, each a function (ctx, θ_TPC, E_train, U_train, V) ->
#: (θ, trace frame, diagnostics, on-policy pool or None)
CLOSED_FORM_METHODS: dict[str, Callable] = {"iter-ls": _iter_ls, "ar-ls": _ar_ls, "pw-ls": _pw_ls}


def _probe_context(ctx: RunContext) -> RunContext:
    """A copy of the run's context for the probe's worker process (no task built yet, nothing printed)."""
    return RunContext(
        config=ctx.config,
        config_path=ctx.config_path,
        seed=ctx.seed,
        workdir=ctx.workdir,
        quiet=True,
        overrides=ctx.overrides,
    )


def _rerun_perturbed(ctx, method: str, setup: MethodSetup, settings, emp0, kept_start) -> tuple[str, object]:
    """Rerun one method from its start and θ_emp each times (1 ± 1e-12), with seeded signs.

    A multi-start result is rerun from the start it kept (``kept_start``). The random streams are the run's
    (the on-policy flights are flown again, with the same noise), and nothing is written. Returns
    ``("ok", (θ, whether the rerun also found no minimum in Θ))`` or ``("failed", the reason)``.
    """
    signs = np.where(ctx.rng(f"rounding-probe-{method}").random(setup.start.shape) < 0.5, -1.0, 1.0)
    if kept_start is not None:
        setup.start, setup.starts = kept_start, None
    setup.start = setup.start * (1.0 + ROUNDING_PROBE_SIZE * signs)
    emp = emp0 * (1.0 + ROUNDING_PROBE_SIZE * signs[: emp0.size])
    try:
        res = _run_method(ctx, method, setup, settings, emp, None)
        return "ok", (res.theta, res.no_minimum)
    except (RefineDiverged, NumericalError) as exc:
        return "failed", str(exc)


def _rerun_in_worker(ctx: RunContext, method: str, kept_start: np.ndarray | None) -> tuple[str, object]:
    """:func:`_rerun_perturbed` in the probe's worker process (:mod:`.rounding`), the run's inputs read again."""
    with threadpool_limits(limits=1):
        inputs = refine_inputs(ctx)
        setup = _setup(ctx, method, inputs.scenarios, inputs.theta0, inputs.box, inputs.training_data, inputs.deploy)
        emp0 = inputs.theta_emp0 if setup.start.size == inputs.theta0.size else setup.start
        return _rerun_perturbed(ctx, method, setup, optimizer_settings(ctx, method, setup), emp0, kept_start)


def _fixed_objective(setup: MethodSetup, emp0: np.ndarray, paper_reading: bool) -> Callable | None:
    """params -> the method's objective value, where one objective is minimized throughout (None where θ_emp,
    the data or the rounds change it): the probe then says whether a moved result is at an equal objective."""
    if setup.update_theta_emp is not None or setup.onpolicy is not None or setup.rollout is not None:
        return None
    if setup.constrained is not None and not paper_reading:
        control = setup.constrained.objective
        return lambda params: control(params).value
    objective = setup.objective
    return lambda params: objective(params, emp0).value


def _rounding_probe(ctx, method, res, setup: MethodSetup, V, rerun, path: str, objective=None) -> dict:
    """Is this method's result reproducible beyond rounding? Rerun it on another numeric path.

    ``rerun(kept_start)`` is :func:`_rerun_perturbed` on the path ``path``: in a refine run, a worker process
    under another BLAS kernel (:class:`.rounding.OtherRounding`). Returns the relative change of the final
    parameters and, where the task has V, of the final V, the path, and ``rounding_chaotic``: the reported
    number (V where the task has it, else θ) moved by more than :data:`REPRODUCIBLE_RELATIVE`. A result that
    is the finding "no minimum in Θ" (:attr:`~spc_cli.refine.RefineResult.no_minimum`) is ``no_minimum_reproduced``
    when the rerun found it too: the finding reproduces, though the θ at the crossing need not. With
    ``objective`` (:func:`_fixed_objective`) the relative change of the objective between the two results is
    recorded too: a result that moved at an equal objective sits in a valley the objective does not resolve.
    """
    status, outcome = rerun(res.thetas[0] if setup.starts is not None else None)
    if status != "ok":
        ctx.detail(f"refine {method}: rounding probe failed: {outcome}")
        return {
            "rounding_probe_parameter_change": np.inf,
            "rounding_probe_deployment_change": np.inf if V is not None else np.nan,
            "rounding_probe_path": path,
            "rounding_chaotic": True,
            "no_minimum_reproduced": False,
        }
    outcome, rerun_no_minimum = outcome
    change = float(np.linalg.norm(outcome - res.theta)) / max(float(np.linalg.norm(res.theta)), 1e-300)
    out = {
        "rounding_probe_parameter_change": change,
        "rounding_probe_deployment_change": np.nan,
        "rounding_probe_path": path,
    }
    measured = change
    if V is not None:
        v, v_probe = V(res.theta), V(outcome)
        out["rounding_probe_deployment_change"] = measured = float(abs(v_probe - v) / max(abs(v), 1e-300))
    out["rounding_chaotic"] = bool(not measured <= REPRODUCIBLE_RELATIVE)
    out["no_minimum_reproduced"] = bool(res.no_minimum and rerun_no_minimum)
    if objective is not None:
        f, f_probe = objective(res.theta), objective(outcome)
        out["rounding_probe_objective_change"] = float(abs(f_probe - f) / max(abs(f), 1e-300))
    ctx.detail(
        f"refine {method}: rounding probe ({path}, start ×(1 ± {ROUNDING_PROBE_SIZE:g})) moved the result by "
        f"{change:.1e}" + (f" and V by {out['rounding_probe_deployment_change']:.1e}" if V is not None else "")
    )
    return out


def optimizer_settings(ctx: RunContext, method: str, setup: MethodSetup) -> OptimizerSettings:
    """The optimizer of one method: the config block with its overrides, and the method's τ.

    The @lipschitz reading of an on-policy method updates its data every max_iterations / updates steps
    (the first builds' schedule); the converged one optimizes to its stopping rule between updates.
    """
    refine = ctx.config.refine
    opt = refine.optimizer_for(method)
    tau = setup.tau
    if setup.onpolicy is not None and parse_method(method).lipschitz:
        tau = opt.max_iterations // refine.n_updates
    fields = opt.model_dump()
    fields["betas"] = tuple(fields["betas"])
    return OptimizerSettings(**fields, tau=tau)


def _stream(method: str) -> str:
    """The random stream of a method: its @lipschitz reading shares the converged one's (same probes, same flights)."""
    return method.removesuffix(LIPSCHITZ_SUFFIX)


def _run_method(ctx, method, setup: MethodSetup, settings: OptimizerSettings, emp0, V, progress=None) -> RefineResult:
    """Optimize one method: a single run, or for the converged on-policy methods one run per data round."""
    rng = ctx.rng(f"refine-{_stream(method)}")
    paper_reading = parse_method(method).lipschitz  # Algorithm 1 as written: one run, data updates every τ steps
    if setup.starts is not None and not paper_reading:
        return _run_multistart(setup, settings, emp0, V, rng)
    if setup.constrained is not None and not paper_reading:
        return _run_constrained(setup, settings, V, rng, progress)
    if setup.rollout is not None and not paper_reading:
        return _run_rollout(ctx, setup, settings, V, rng, progress)
    if setup.onpolicy is None or paper_reading:
        return optimize(
            setup.objective,
            setup.start,
            emp0,
            setup.box,
            settings,
            rng,
            update_theta_emp=setup.update_theta_emp,
            deployment_cost=V,
            progress=progress,
        )
    updates = ctx.config.refine.n_updates
    theta, emp, failure = setup.start, emp0, None
    rounds: list[RefineResult] = []
    for r in range(updates + 1):
        distance = np.nan
        if r > 0:  # new flights with the current θ, θ_emp and the scenarios refitted on the pool
            if setup.update_theta_emp is None:
                raise TypeError(f"refine {method}: an on-policy setup without its data update")  # a bug, not data
            try:
                emp, distance = setup.update_theta_emp(theta)
            except (DataError, NumericalError) as exc:
                # the current θ's controller made flights least squares cannot use (it destabilized the plant):
                # the method ends here, with the θ that flew them; the flights are counted, the report says so
                failure = f"update {r} failed: {exc}"
                ctx.detail(f"refine {method}: {failure}")
                break
        # each round's line search starts from the step the previous round last accepted
        res = optimize(setup.objective, theta, emp, setup.box, warm_start(settings, rounds), rng, deployment_cost=V)
        res.trace["theta_emp_updated"][0] = r > 0
        res.trace["theta_emp_distance"][0] = distance
        rounds.append(res)
        theta = res.theta
        if progress is not None:
            progress(r, updates)
    combined = _concatenate_rounds(rounds, setup)
    if failure is not None:  # its own controller destabilized the plant: a result (the flights are counted)
        combined.stop_reason = f"{combined.stop_reason}; {failure}"
        combined.inner_reasons = (*combined.inner_reasons, "diverged")
    return combined


def _run_multistart(setup: MethodSetup, settings, emp0, V, rng) -> RefineResult:
    """The ceiling: one run from each start; the lowest final objective among the runs that count (else of all)."""
    runs = []
    for label, point in setup.starts or []:
        res = optimize(setup.objective, point, emp0, setup.box, settings, rng, deployment_cost=V)
        runs.append((label, res))
    pool = [(label, res) for label, res in runs if res.counts] or runs
    label, best = min(pool, key=lambda run: float(run[1].trace["loss"][-1]))
    summary = "; ".join(f"{lab}: {res.stop_reason}, {float(res.trace['loss'][-1]):.8g}" for lab, res in runs)
    best.stop_detail = f"{best.stop_detail}; lowest of {len(runs)} starts from {label} ({summary})"
    return best


def _run_constrained(setup: MethodSetup, settings, V, rng, progress=None) -> RefineResult:
    """PC-DiffCtrl's augmented-Lagrangian rounds (:func:`~spc_cli.refine.minimize_with_constraint`), as one result."""
    problem = setup.constrained
    if problem is None:
        raise TypeError("_run_constrained: a setup without a constraint")  # a bug, not data
    run = minimize_with_constraint(
        problem.objective,
        problem.constraint,
        setup.start,
        setup.box,
        settings,
        rng,
        penalty=problem.penalty,
        max_rounds=problem.max_rounds,
        feasibility_tol=problem.feasibility_tol,
        deployment_cost=V,
        progress=progress,
    )
    problem.result = run
    combined = _concatenate_rounds(run.rounds, setup)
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


def _run_rollout(ctx: RunContext, setup: MethodSetup, settings, V, rng, progress=None) -> RefineResult:
    """DiffCtrl on plant rollouts: trust-region rounds, each on its new training flights, each judged.

    Round 0 is θ_TPC's own controller (the start), flown by the judge like every round. Round r flies its
    training flights with the incumbent's LQR, optimizes the loss on the windows so far inside
    Θ ∩ (incumbent ± Δ·D) to the stopping rule, and flies the judge with the result; the result replaces the
    incumbent only if a one-sided paired t-test over the judge's common flights finds its cost lower at
    ``test_level`` (:func:`~spc_cli.refine.paired_improvement_p_value`). Rounds stop when ``patience`` of them in a
    row have not won, or when the flight budget has no room for another; every round optimized is judged. The
    result is the incumbent, and its trace ends there (the rounds after the last win are left out of it).
    """
    flights = setup.rollout
    if flights is None:
        raise TypeError("_run_rollout: a setup without flights")  # a bug, not data
    spec = ctx.config.refine.rollout_diffctrl
    p = ctx.task.model.n_params
    most = max((flights.budget - len(flights.cases)) // flights.round_cost, 1)
    incumbent = setup.start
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
            ctx.detail(f"refine rollout-diffctrl, seed {ctx.seed}: {flights.failure}")
            break
        region = trust_region(setup.box, incumbent, spec.trust_radius)
        res = optimize(
            setup.objective, incumbent, incumbent, region, warm_start(settings, rounds), rng, deployment_cost=V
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
    return _rollout_result(rounds, setup, flights, spec)


def _rollout_result(rounds: list[RefineResult], setup: MethodSetup, flights: RolloutFlights, spec) -> RefineResult:
    """The rounds as one result that ends at the kept θ: the trace up to its round (θ_TPC's: the start row alone),
    each row's boundary share against Θ, the judge's mean cost at each judged round's last row, and the stop."""
    combined = _concatenate_rounds(rounds, setup)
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
    combined.trace["on_boundary_fraction"] = np.array([setup.box.on_boundary_fraction(th) for th in combined.thetas])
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


def _concatenate_rounds(rounds: list[RefineResult], setup: MethodSetup) -> RefineResult:
    """One result of the on-policy rounds: their traces end to end, evaluations and displacement from the start."""
    trace = {}
    offset = 0
    for res in rounds:
        res.trace["evaluations"] = res.trace["evaluations"] + offset
        offset = res.trace["evaluations"][-1]
    for name in rounds[0].trace:
        trace[name] = np.concatenate([res.trace[name] for res in rounds])
    trace["iter"] = np.arange(trace["loss"].size)
    trace["round"] = np.concatenate([np.full(res.trace["loss"].size, r) for r, res in enumerate(rounds)])
    thetas = np.concatenate([res.thetas for res in rounds])
    trace["displacement_box"] = np.max(np.abs(thetas - setup.start) / setup.box.half_widths, axis=1)
    steps = [res.step_size for res in rounds if np.isfinite(res.step_size)]
    reasons = [res.stop_reason for res in rounds]
    summary = ", ".join(f"{reason} ×{reasons.count(reason)}" for reason in dict.fromkeys(reasons))
    return RefineResult(
        theta=rounds[-1].theta,
        step_size=min(steps) if steps else float("nan"),
        lipschitz_estimate=float("nan"),
        stop_reason=f"{len(rounds)} rounds: {summary}",
        evaluations=int(offset),
        trace=trace,
        thetas=thetas,
        scale=rounds[0].scale,
        steps=sum(res.steps for res in rounds),
        stop_detail="; ".join(f"round {r + 1}: {res.stop_detail}" for r, res in enumerate(rounds) if res.stop_detail),
        inner_reasons=tuple(reasons),
    )


def _write_flights(ctx: RunContext, method: str, pool: OnPolicyData, inputs: list) -> list:
    """Each on-policy update's flights as an artifact of its own (trajectories.parquet + manifest)."""
    paths = []
    for j, (X, U, R, theta) in enumerate(pool.batches, start=1):
        started = time.perf_counter()
        path = ctx.workdir / "refine" / method / "flights" / f"update-{j}" / "trajectories.parquet"
        tracking = ctx.config.system_kind.tracks_reference
        write_parquet(path, trajectories_frame(X, U, np.ones(X.shape[0], dtype=bool), R if tracking else None))
        ctx.write_manifest(
            path.parent,
            "onpolicy-collect",
            inputs,
            [path],
            time.perf_counter() - started,
            {"method": method, "update": j, "n_flights": int(X.shape[0]), "policy_theta": theta},
        )
        paths.append(path)
    return paths


@dataclass
class RefineInputs:
    """What every method of one run shares: the scenarios, θ_TPC, θ_emp, Θ and, where defined, V's scenarios."""

    scenarios: ScenarioSet
    theta0: np.ndarray
    theta_emp0: np.ndarray
    box: Box
    deploy: tuple | None
    training_data: Callable
    membership: dict
    #: the rounding probe's worker (None where refine.rounding_probe is off, and in the worker itself)
    other_rounding: OtherRounding | None = None
    _divergence_bound: float | None = None

    def divergence_bound(self) -> float:
        """|x − r| past which the plant has diverged under a model's inputs (evaluate's bound, of the training data;
        computed once per run)."""
        if self._divergence_bound is None:
            self._divergence_bound = divergence_bound(self.training_data()[0])
        return self._divergence_bound


def _watched_deployment_cost(task, theta, w_bar, deploy, inputs: RefineInputs, controller_cost=None) -> float:
    """V(θ), +inf where the plant diverges (as evaluate records it)."""
    with watching_divergence(inputs.divergence_bound()):
        return task.deployment_cost(theta, w_bar, deploy, controller_cost=controller_cost)


def _counting_diagnostics(setup: MethodSetup, res: RefineResult, paper_reading: bool) -> dict:
    """Whether the result counts (one rule, :attr:`~spc_cli.refine.RefineResult.counts`), with a candidate's own facts.

    A single run counts at converged, stationary, unbounded or diverged; rounds and starts when every inner run
    does. PC-DiffCtrl also needs its KKT test met (feasibility, complementary slackness, and stationarity of the
    Lagrangian in Θ), rollout-DiffCtrl a round chosen by its held-out rule.
    """
    diag: dict = {"result_counts": res.counts, "stop_detail": res.stop_detail}
    run = setup.constrained.result if setup.constrained is not None and not paper_reading else None
    if run is not None:
        diag["result_counts"] = bool(res.counts and run.kkt and run.met)
        diag.update(
            constraint_value=run.constraint_value,
            constraint_met=run.met,
            multiplier=run.multiplier,
            penalty=run.penalty,
            constraint_rounds=len(run.rounds),
        )
    if setup.rollout is not None and not paper_reading:  # its θ is chosen by a rule on its own held-out flights
        flights = setup.rollout
        chosen = flights.chosen or 0  # _run_rollout judges round 0 first: a choice is always made
        kept, own = flights.judged[chosen], float(np.mean(flights.judged[0].costs))
        diag.update(
            held_out_round=chosen,
            held_out_stopped=flights.stopped,
            held_out_rounds=len(flights.judged) - 1,
            held_out_p_value=kept.p_value,  # NaN where it kept θ_TPC's own controller (round 0)
            held_out_cost_ratio=float(np.mean(kept.costs) / own),
        )
        challengers = flights.judged[1:]
        if challengers:  # the closest any round came, won or not: its judge cost over round 0's, its p-value
            best = min(challengers, key=lambda r: float(np.mean(r.costs)))
            diag.update(
                held_out_best_round_ratio=float(np.mean(best.costs) / own),
                held_out_min_p_value=float(min(r.p_value for r in challengers)),
            )
    return diag


def _refine_gradient_method(ctx: RunContext, method: str, inputs: RefineInputs):
    """One method with a step rule: optimize, diagnose (Theorem 5, the rounding probe), and its trace frame."""
    task = ctx.task
    model, cost = task.model, task.cost
    scenarios, theta0, box, deploy = inputs.scenarios, inputs.theta0, inputs.box, inputs.deploy

    setup = _setup(ctx, method, scenarios, theta0, box, inputs.training_data, deploy)

    def V(params):
        # analytical reference only: never seen by the algorithm (the ceiling's objective is V itself); +inf where
        # the plant diverges under the iterate's inputs, as evaluate records it
        theta, ctrl = setup.split(params)
        return _watched_deployment_cost(task, theta, scenarios.w_bar, deploy, inputs, controller_cost=ctrl)

    settings = optimizer_settings(ctx, method, setup)
    V_path = V if deploy is not None else None
    emp0 = inputs.theta_emp0 if setup.start.size == theta0.size else setup.start
    paper_reading = parse_method(method).lipschitz
    total = ctx.config.refine.n_updates if setup.onpolicy is not None and not paper_reading else None
    if setup.constrained is not None and not paper_reading:
        total = setup.constrained.max_rounds
    bar = Progress(
        f"refine {method}: "
        + (("multiplier rounds" if setup.constrained else "data rounds") if total else "iterations"),
        total or settings.max_iterations,
        ctx.quiet,
    )
    try:
        with bar:
            res = _run_method(ctx, method, setup, settings, emp0, V_path, lambda k, _total: bar.update(k))
        diag = path_diagnostics(
            res.trace,
            res.thetas,
            res.step_size,
            res.lipschitz_estimate,
            setup.covered_by_theory,
            settings.rule,
            settings.sigma,
            res.stop_reason,
        )
        diag["iterations"] = res.steps  # accepted steps (the on-policy rounds repeat their start row)
        diag.update(_counting_diagnostics(setup, res, paper_reading))
        other = inputs.other_rounding
        if other is not None:

            def rerun(kept_start):
                return other.run(_rerun_in_worker, _probe_context(ctx), method, kept_start)

            objective = _fixed_objective(setup, emp0, paper_reading)
            diag.update(_rounding_probe(ctx, method, res, setup, V_path, rerun, other.path, objective))
    except RefineDiverged as exc:
        # keep the path up to the failure for diagnosis; without a manifest no stage accepts it
        failed = ctx.trace_path(method).with_name("trace.failed.parquet")
        write_parquet(failed, pd.DataFrame(exc.trace))
        raise NumericalError(
            f"refine {method}, seed {ctx.seed}: {exc}; the trace of iterations 0..{exc.iteration - 1} is in "
            f"{failed} (kept for diagnosis, not an artifact)"
        ) from None
    except NumericalError as exc:
        raise NumericalError(f"refine {method}, seed {ctx.seed}: {exc}") from None
    bound, min_gm_sq = gradient_mapping_bound(
        res.trace["loss"], res.trace["gradient_mapping_norm"], res.step_size, settings.rule, settings.sigma
    )
    frame = pd.DataFrame(res.trace)
    frame["gm_bound"] = bound
    frame["min_gm_sq"] = min_gm_sq
    for k in range(res.thetas.shape[1]):
        frame[f"theta{k}"] = res.thetas[:, k]
    updates = frame.loc[frame["theta_emp_updated"], "theta_emp_distance"]
    diag["theta_emp_update_distance_max"] = float(updates.max()) if len(updates) else None
    theta_final, ctrl_final = setup.split(res.theta)
    # share of the self-evaluation F that is the input-independent spread term c(A) (docs/design.md §4.2)
    for label, th in (("initial", theta0), ("final", theta_final)):
        c, _ = disturbance_spread_cost(model.matrices(th)[0], scenarios.deviations, cost)
        self_cost = plan_only_objective(model, th, scenarios, cost).value
        diag[f"spread_share_{label}"] = c / self_cost
    # a start outside Θ (e.g. a physically inadmissible θ_TPC): refine starts from its projection
    start = setup.start[: theta0.size]  # θ's part (DiffCtrl's start also holds its log weights)
    diag["theta0_projection_distance"] = float(np.linalg.norm(box.project(start) - start))
    diag["theta_relative_change"] = float(np.linalg.norm(theta_final - theta0) / np.linalg.norm(theta0))
    pool = setup.onpolicy
    if pool is not None:  # cumulative plant flights behind each iterate
        n_train = inputs.training_data()[0].shape[0]
        rounds = np.cumsum(frame["theta_emp_updated"].to_numpy())
        if setup.rollout is not None and not paper_reading:  # the judge's flights count too
            diag["n_plant_flights"] = n_train + setup.rollout.flown
            # round r's iterates were trained on its flights; before them flew round 0's judge and r − 1 rounds
            frame["flights"] = n_train + setup.rollout.round_cost * rounds
        else:
            diag["n_plant_flights"] = pool.flights
            frame["flights"] = n_train + pool.budget * rounds
    ctx.log(
        f"refine {method}: {settings.rule}, {res.stop_reason.split('; ')[0]} after {diag['iterations']} iterations "
        f"({res.evaluations} evaluations); L̃ {diag['surrogate_initial']:.4g} -> {diag['surrogate_final']:.4g}, "
        + (f"V {diag['deployment_cost_initial']:.4g} -> {diag['deployment_cost_final']:.4g}, " if deploy else "")
        + f"{diag['diagnosis']}"
    )
    return theta_final, ctrl_final, frame, diag, pool


def _refine_closed_form(ctx: RunContext, method: str, inputs: RefineInputs):
    """One least-squares method (no step rule): its θ, trace frame, diagnostics and flights."""
    task, scenarios, deploy = ctx.task, inputs.scenarios, inputs.deploy
    V_ls = (lambda th: _watched_deployment_cost(task, th, scenarios.w_bar, deploy, inputs)) if deploy else None
    try:
        E_tr, U_tr = inputs.training_data()
        theta, frame, diag, pool = CLOSED_FORM_METHODS[base_method(method)](ctx, inputs.theta0, E_tr, U_tr, V_ls)
    except (NumericalError, DataError) as exc:
        raise NumericalError(f"refine {method}, seed {ctx.seed}: {exc}") from None
    diag["spread_share_initial"] = np.nan
    diag["theta_relative_change"] = float(np.linalg.norm(theta - inputs.theta0) / np.linalg.norm(inputs.theta0))
    ctx.log(
        f"refine {method}: {diag['n_plant_flights']} flights, {diag['stop_reason']}, "
        f"‖Δθ‖/‖θ‖ {diag['theta_relative_change']:.2e}"
    )
    return theta, None, frame, diag, pool


def refine_inputs(ctx: RunContext) -> RefineInputs:
    """Read what every method of the run shares (the task comes with the terminal weight of θ_TPC)."""
    scenarios, theta0, theta_emp0 = load_scenarios(ctx)
    task = ctx.task
    box = _box(ctx, theta0)
    cache = {}

    def training_data():
        if "data" not in cache:
            data = load_trajectories(ctx)
            cache["data"] = task.model_coordinates(*data.split("train"))
        return cache["data"]

    return RefineInputs(
        scenarios, theta0, theta_emp0, box, deployment_scenarios(ctx), training_data, _box_membership(ctx, box, theta0)
    )


def run(ctx: RunContext, methods: list[str] | None = None) -> dict:
    cfg = ctx.config
    methods = list(methods or cfg.refine.all_methods)
    check_method_names(methods, cfg.refine.all_methods, "refine.methods")

    def inputs_of(method):
        extra = [ctx.trajectories_path] if METHODS[base_method(method)].needs_plant_data else []
        return [ctx.scenarios_path, *extra]

    todo = [m for m in methods if not ctx.up_to_date([ctx.refined_model_path(m), ctx.trace_path(m)], inputs_of(m))]
    for m in methods:
        if m not in todo:
            ctx.log(f"refine {m}: up to date")
    if not todo:
        return {}
    inputs = refine_inputs(ctx)
    if cfg.refine.rounding_probe:
        inputs.other_rounding = OtherRounding()
    results = {}
    # Many small (n+m)-sized solves per iteration: multithreaded BLAS on 2 cores only adds
    # synchronisation overhead (measured 15-50x slower), so pin it to one thread here.
    try:
        with threadpool_limits(limits=1):
            for method in todo:
                raise_if_interrupted()
                started = time.perf_counter()
                if METHODS[base_method(method)].step_rule:
                    theta, ctrl, frame, diag, pool = _refine_gradient_method(ctx, method, inputs)
                else:  # iter-LS, AR-LS, PW-LS: least squares, no step rule
                    theta, ctrl, frame, diag, pool = _refine_closed_form(ctx, method, inputs)
                diag.update(inputs.membership)
                # written as soon as it is done: an interrupted or failed run keeps every finished method (a rerun
                # resumes from the first method not written)
                wall = time.perf_counter() - started
                _write_method(ctx, method, theta, ctrl, frame, diag, pool, inputs_of(method), wall)
                results[method] = diag
    finally:
        if inputs.other_rounding is not None:
            inputs.other_rounding.close()
    return results


def _write_method(ctx: RunContext, method, theta, ctrl, frame, diag, pool, inputs: list, wall_time_s: float) -> None:
    """refine/<method>/: model.npz, trace.parquet, the on-policy flights, and the manifest last."""
    cfg = ctx.config
    mp, tp = ctx.refined_model_path(method), ctx.trace_path(method)
    if pool is not None:
        _write_flights(ctx, method, pool, inputs)
    arrays = {"theta": theta, "names": np.array(ctx.task.model.names)}
    if ctrl is not None:
        arrays.update(q_diag=np.diag(ctrl.Q), r_diag=np.diag(ctrl.R))
    write_npz(mp, **arrays)
    write_parquet(tp, frame)
    ctx.write_manifest(
        mp.parent,
        "refine",
        inputs,
        [mp, tp],
        wall_time_s,
        {
            "method": method,
            "diagnostics": diag,
            "box": cfg.refine.box.model_dump(exclude_none=True),
            "optimizer": cfg.refine.optimizer_for(method).model_dump()
            if METHODS[base_method(method)].step_rule
            else None,
            "terminal_weight": _terminal_weight_text(cfg),
        },
    )
    ctx.detail(f"refine {method}: wrote {mp} and {tp.name}")
