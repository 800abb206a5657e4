"""Stage evaluate: V(θ) where defined, test prediction MSE and closed-loop Clarabel MPC per method.

Writes evaluate/<method>/metrics.json and rollout.parquet.

A controller that destabilizes the true plant (a run's |x − r| leaves ``DIVERGENCE_FACTOR`` × (1 + the largest
|state| of the training data, in model coordinates), or is not finite) is a result, not an error: its
metrics.json has ``"status": "diverged"``, +inf in each metric whose own flights diverged (V: the open-loop
deployment; ``rmse``, ``cl_cost``: the closed loop; written as JSON ``Infinity``, which ``json.loads`` reads back
as inf), the step and the number of runs that diverged; the other controllers go on.
Every other controller has ``"status": "ok"``. Each controller is flown once per run: a method whose θ, learned
weights and disturbance treatment equal, to the last bit, those of a method evaluated before it takes that one's V
and flights (the same numbers as flying them again) and names it (``"same_controller_as"``).

With ``refine.rounding_probe`` (the default) every controller is evaluated a second time in a worker process under
another BLAS kernel (:mod:`.rounding`), at its model's rerun θ where the refine stage's probe reran the method: the
relative change of each number a report shows (``rounding_probe_changes``) and the largest
(``rounding_probe_change``, ``rounding_probe_metric``; +inf where the second evaluation failed). A number that
moved more than :data:`~spc_cli.optim.ROUNDING_CHAOTIC_ABOVE` is not reproducible beyond rounding: a closed loop
can amplify a change of θ in its last digits, or its own rounding, far beyond what θ or V shows. The report
marks it and keeps it out of every verdict.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from ..artifacts import write_json, write_parquet
from ..errors import ArtifactError, NumericalError, SolverError, raise_if_interrupted
from ..lq import QuadraticCost
from ..methods import METHODS, base_method, split_method
from ..metrics import closed_loop_metrics
from ..mpc import DIVERGENCE_FACTOR, QP_SOLVER, UNCONSTRAINED, beyond_bound, divergence_bound, watching_divergence
from ..sysid import controller_preview, prediction_mse
from .common import (
    RunContext,
    check_method_names,
    deployment_scenarios,
    load_model,
    load_scenarios,
    load_theta,
    load_trajectories,
    worker_context,
)
from .rounding import OtherRounding, Pending

__all__ = [
    "READS",
    "method_model",
    "run",
    "write_metrics",
    "relative_changes",
    "DIVERGED",
    "DIVERGENCE_FACTOR",
    "PROBED_METRICS",
]

#: the config fields this stage reads (its manifest records them; a test makes every other field unreadable)
READS = ("system", "data", "cost", "refine", "evaluate")

#: the ``status`` of a controller that destabilized the plant (its metrics are +inf); the others are ``ok``
DIVERGED = "diverged"
OK = "ok"
INF = float("inf")


def method_model(ctx: RunContext, method: str):
    """(θ, controller cost or None, the artifacts they came from) of an evaluated method."""
    base, _ = split_method(method)
    source = METHODS[base_method(base)].theta_source  # a model spc refine does not produce: where its θ is
    if source == "truth":
        return ctx.task.theta_true, None, []
    if source == "prior":
        return ctx.task.theta_nominal, None, []
    if source == "identify":
        return load_theta(ctx, ctx.model_path, "identify"), None, [ctx.model_path]
    path = ctx.refined_model_path(base)
    arrays = load_model(ctx, path, "refine")
    return arrays["theta"], _learned_weights(ctx, arrays, ""), [path]


def _learned_weights(ctx: RunContext, arrays, suffix: str) -> QuadraticCost | None:
    """The controller's learned diagonal weights kept in model.npz (``q_diag<suffix>``, ``r_diag<suffix>``), with
    the task's terminal weight; None where the method learns none."""
    if f"q_diag{suffix}" not in arrays:
        return None
    return QuadraticCost(np.diag(arrays[f"q_diag{suffix}"]), np.diag(arrays[f"r_diag{suffix}"]), ctx.task.cost.P)


def _rollout_frame(flights, state_names) -> pd.DataFrame:
    """Closed-loop runs in long format: run, t, x*, u* (NaN on the last step), r*."""
    frames = []
    for run, fl in enumerate(flights):
        T1, n = fl.X.shape
        m = fl.U.shape[1]
        frame = pd.DataFrame({"run": run, "t": np.arange(T1)})
        Upad = np.vstack([fl.U, np.full((1, m), np.nan)])
        for j in range(n):
            frame[f"x{j}"] = fl.X[:, j]
        for j in range(m):
            frame[f"u{j}"] = Upad[:, j]
        for j in range(n):
            frame[f"r{j}"] = fl.R[:, j]
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def _flights(ctx: RunContext, method: str) -> int:
    """Plant flights behind a method's model: the training flights, plus the on-policy ones it did fly.

    An on-policy method whose data updates ended early flew fewer than its budget; its refine manifest
    records the count.
    """
    from ..artifacts import read_manifest

    cfg = ctx.config
    model = split_method(method)[0]
    info = METHODS[base_method(method)]
    if info.reference and not info.refined:  # the truth, the prior: no flights
        return 0
    if not info.onpolicy:
        return cfg.n_train
    diag = read_manifest(ctx.refined_model_path(model).parent).get("diagnostics", {})
    return int(diag.get("n_plant_flights", cfg.n_train + cfg.refine.onpolicy.flights_per_update * cfg.refine.n_updates))


def _conditions(cfg, seed: int):
    from ..systems.quadrotor import WindCondition

    return [
        WindCondition(name=c.name, wind_scale=c.wind_scale, random_phase=c.random_phase, seed=seed)
        for c in cfg.evaluate.conditions
    ]


@dataclass
class _EvaluationData:
    """What every controller of one run is evaluated on: the test and training data, V's scenarios, the cases."""

    X_te: np.ndarray
    U_te: np.ndarray
    X_tr: np.ndarray
    U_tr: np.ndarray
    w_bar: np.ndarray
    deploy: tuple | None
    cases: list
    bounds: tuple[np.ndarray, np.ndarray] | None
    conditions: list
    #: |x − r| beyond which a run has diverged (:func:`~spc_cli.mpc.divergence_bound` of the training states)
    divergence_bound: float = INF
    #: what the run's controllers computed, by :func:`_controller_key` (V) and by (that key, condition name)
    #: (a batch of flights), each with the method it was computed for: a method with the same controller as one
    #: before it (u-spc where θ_u-spc = θ_f-spc to the last bit) reads them instead of flying the same flights
    #: again; the numbers are the same to the last bit
    computed: dict = field(default_factory=dict)


def _divergence(flights, bound: float) -> tuple[int, int | None]:
    """(how many of the runs diverged, the first step at which one did, or None)."""
    steps = []
    for fl in flights:
        out = beyond_bound(fl.E, bound)  # (T+1,): per step
        if out.any():
            steps.append(int(np.argmax(out)))
    return len(steps), (min(steps) if steps else None)


def _condition_metrics(batch, task, bound: float) -> dict:
    """The closed-loop metrics of one condition; +inf, with the runs and the step, where the plant diverged."""
    runs, step = _divergence(batch.flights, bound)
    if runs:
        return {
            "rmse": INF,
            "cl_cost": INF,
            "control_effort": INF,
            "status": DIVERGED,
            "diverged_runs": runs,
            "diverged_step": step,
        }
    E = np.stack([f.E for f in batch.flights])
    dU = np.stack([f.dU for f in batch.flights])
    metrics = closed_loop_metrics(E, dU, np.zeros_like(E), task.cost, task.tracked)
    return {**metrics, "status": OK, "diverged_runs": 0, "diverged_step": None}


def _infeasible_at_start(data: _EvaluationData) -> str:
    """The likely cause of a QP with no solution at the first time step, from how the training flights grew."""
    X = data.X_tr
    start = float(np.max(np.abs(X[:, 0])))
    growth = float(np.max(np.abs(X[:, -1]))) / max(start, 1e-300)
    if growth > 10.0:
        return (
            f"; likely cause: the plant or the model is unstable under the data policy (the training flights grew "
            f"{growth:.3g} x from their start), so the model's plan from the first state cannot meet the input "
            "bounds; stabilize the data policy (data.policy) or widen the bounds"
        )
    return (
        "; likely cause: the model's plan from the first state cannot meet the input bounds (the system's, or "
        "evaluate.closed_loop.u_max): the model is unstable where the plant is not, or the bounds are too tight"
    )


def _controller_key(theta: np.ndarray, ctrl: QuadraticCost | None, mode: str) -> tuple:
    """What a controller's V and flights depend on besides the run's data: its θ and weights to the last bit, and
    its disturbance treatment (its preview is its θ's)."""
    weights = None if ctrl is None else tuple(np.ascontiguousarray(a).tobytes() for a in (ctrl.Q, ctrl.R, ctrl.P))
    return np.ascontiguousarray(theta, dtype=np.float64).tobytes(), weights, mode


def _once(data: _EvaluationData, key: tuple, method: str, compute):
    """``(compute(), method)`` the first time ``key`` is asked for in the run, then what it gave and for whom."""
    if key not in data.computed:
        data.computed[key] = (compute(), method)
    return data.computed[key]


def _closed_loops(ctx: RunContext, method: str, data: _EvaluationData, theta, ctrl, mode: str, preview):
    """The controller's MPC flights under each evaluation condition: (metrics by condition, QP statuses, solve
    time, the nominal batch, the unsolved QPs, the method whose nominal flights these are)."""
    task, cfg = ctx.task, ctx.config
    by_condition: dict[str, dict] = {}
    statuses: dict[str, int] = {}
    failures: list[dict] = []
    solve_time, nominal, flown_for = 0.0, None, method
    controller = _controller_key(theta, ctrl, mode)

    def fly(condition):
        try:
            # a run the controller destabilizes is stopped where it leaves the bound, not stepped on to overflow
            with watching_divergence(data.divergence_bound):
                return task.closed_loop(
                    theta,
                    data.cases,
                    mode=mode,
                    w_bar=preview,
                    controller_cost=ctrl,
                    condition=None if condition.is_nominal else condition,
                )
        except SolverError as exc:
            hint = _infeasible_at_start(data) if exc.step == 0 and "Infeasible" in exc.status else ""
            raise SolverError(
                f"evaluate {method}, seed {ctx.seed}, condition {condition.name}: {exc}{hint}", exc.status, exc.step
            ) from None

    # the λ-sweep points and the @lipschitz readings are an appendix: nominal condition only
    for condition in data.conditions[:1] if cfg.nominal_condition_only(method) else data.conditions:
        batch, first = _once(data, (controller, condition.name), method, functools.partial(fly, condition))
        by_condition[condition.name] = _condition_metrics(batch, task, data.divergence_bound)
        solve_time += batch.solve_time_s
        failures.extend({**f, "condition": condition.name} for f in batch.failures)
        for k, v in batch.statuses.items():
            statuses[k] = statuses.get(k, 0) + v
        if nominal is None:
            nominal, flown_for = batch, first
    return by_condition, statuses, solve_time, nominal, failures, flown_for


def _evaluate(ctx: RunContext, method: str, source, data: _EvaluationData, started: float):
    """metrics.json of one controller, and its nominal batch of flights (the rollout artifact).

    A controller the run has flown already under another method's name (the same θ, weights and treatment) takes
    those flights and V, and names that method (``same_controller_as``); its QP solve time is theirs.
    """
    task, cfg = ctx.task, ctx.config
    theta, ctrl, _ = source
    mode = cfg.disturbance_mode(method)
    # a preview is the mean training residual of the controller's own model, eq. (5) with
    # its θ (for θ_TPC exactly the scenarios' W̄); V keeps Definition 1's W̄ of θ_TPC for every model
    preview = controller_preview(task.model, mode, theta, data.X_tr, data.U_tr, data.w_bar)
    V = None
    if data.deploy is not None:

        def deployment_cost():
            with watching_divergence(data.divergence_bound):  # V = +inf where the plant diverges under U*(θ)
                return task.deployment_cost(theta, data.w_bar, data.deploy, controller_cost=ctrl)

        V, _ = _once(data, _controller_key(theta, ctrl, mode), method, deployment_cost)
    by_condition, statuses, solve_time, nominal, failures, flown_for = _closed_loops(
        ctx, method, data, theta, ctrl, mode, preview
    )
    metrics = {
        "method": method,
        "disturbance_mode": mode,
        "deployment_cost": V,
        "pred_mse": prediction_mse(task.model, theta, data.X_te, data.U_te),
        "n_plant_flights": _flights(ctx, method),
        "same_controller_as": None if flown_for == method else flown_for,
    }
    first = by_condition[data.conditions[0].name]
    metrics.update({k: first[k] for k in ("rmse", "cl_cost", "control_effort")})
    # each metric is +inf where its own flights diverged (V: the open-loop deployment; the closed-loop metrics:
    # the nominal condition's runs); the status says the controller diverged anywhere, and where
    metrics.update(_status(V, by_condition, data.divergence_bound))
    U = np.stack([f.U for f in nominal.flights])
    U = U[np.all(np.isfinite(U), axis=-1)]  # the steps a run was flown (a diverged run's later inputs are NaN)
    bounds = data.bounds
    metrics.update(
        conditions=by_condition,
        solver_statuses=statuses,
        solver_failures=len(failures),
        solver_failure_policy=cfg.evaluate.closed_loop.on_solver_failure,
        solver_failure_records=failures[:50],
        qp_solves=int(sum(statuses.values())),
        qp_solver=QP_SOLVER,
        unconstrained_steps=int(statuses.get(UNCONSTRAINED, 0)),
        qp_solve_time_s=solve_time,
        n_closed_loop_runs=len(data.cases),
        mpc_horizon=cfg.evaluate.closed_loop.horizon,
        input_bound_active_fraction=(
            None
            if bounds is None or U.size == 0
            else float(np.mean(np.isclose(U, bounds[0], atol=1e-6) | np.isclose(U, bounds[1], atol=1e-6)))
        ),
        wall_time_s=time.perf_counter() - started,
    )
    return metrics, nominal, failures


def _status(V: float | None, by_condition: dict, bound: float) -> dict:
    """The controller's status and where it diverged: any condition's closed loop, or V's deployment."""
    diverged = [(name, c) for name, c in by_condition.items() if c["status"] == DIVERGED]
    deployment_diverged = None if V is None else not np.isfinite(V)
    return {
        "status": DIVERGED if diverged or deployment_diverged else OK,
        "divergence_bound": bound,
        "diverged_runs": int(sum(c["diverged_runs"] for _, c in diverged)),
        "diverged_step": diverged[0][1]["diverged_step"] if diverged else None,
        "diverged_condition": diverged[0][0] if diverged else None,
        "deployment_diverged": deployment_diverged,
    }


def _diverged_line(method: str, metrics: dict, runs: int, elapsed: float) -> str:
    """The one log line of a controller that destabilized the plant: says so, and what is +inf."""
    where = []
    if metrics["diverged_runs"]:
        conditions = len(metrics["conditions"])
        where.append(
            f"{metrics['diverged_runs']} of {runs * conditions} closed-loop runs (first at step "
            f"{metrics['diverged_step']}, condition {metrics['diverged_condition']})"
        )
    if metrics["deployment_diverged"]:
        where.append("the open-loop deployment of V")
    names = {"deployment_cost": "V", "rmse": "RMSE", "cl_cost": "closed-loop cost"}
    infinite = [label for key, label in names.items() if metrics.get(key) is not None and np.isinf(metrics[key])]
    inf = ", ".join(infinite) or "no headline metric (another condition diverged)"
    return (
        f"evaluate {method}: DIVERGED: the plant left |x - r| <= {metrics['divergence_bound']:.3g} in "
        f"{' and '.join(where)}; {inf} recorded as inf (pred MSE {metrics['pred_mse']:.3g}, {elapsed:.1f} s)"
    )


def _summary_line(method: str, metrics: dict, failures: list, runs: int, elapsed: float) -> str:
    """The one log line of a controller (off a terminal, the only one)."""
    if metrics["status"] == DIVERGED:
        return _diverged_line(method, metrics, runs, elapsed)
    V = metrics["deployment_cost"]
    unsolved = (
        f"; {len(failures)} QP(s) not solved, handled by {metrics['solver_failure_policy']} (first: run "
        f"{failures[0]['run']}, step {failures[0]['step']}, status {failures[0]['status']})"
        if failures
        else ""
    )
    return (
        f"evaluate {method}: "
        + (f"V {V:.4g}, " if V is not None else "")
        + f"RMSE {metrics['rmse']:.4g}, closed-loop cost {metrics['cl_cost']:.4g}, "
        f"pred MSE {metrics['pred_mse']:.3g} ({runs} runs x {len(metrics['conditions'])} conditions, "
        f"{elapsed:.1f} s){unsolved}"
        + (
            f"; rounding probe: largest change {metrics['rounding_probe_change']:.1e} "
            f"({metrics['rounding_probe_metric']})"
            if metrics.get("rounding_probe_metric")
            else ""
        )
    )


def write_metrics(path, metrics: dict) -> None:
    """metrics.json, atomically; a diverged controller's +inf metrics stay inf (JSON ``Infinity``)."""
    write_json(path, metrics, keep_infinite=True)


#: the numbers of a controller's metrics.json a report shows, which the rounding probe evaluates again (the
#: closed-loop ones per condition too)
PROBED_METRICS = ("deployment_cost", "pred_mse", "rmse", "cl_cost", "control_effort")
_PROBED_CONDITION_METRICS = ("rmse", "cl_cost", "control_effort")


def _evaluation_data(ctx: RunContext) -> _EvaluationData:
    """What every controller of the run is evaluated on (read once per run, or once per worker process)."""
    task, cfg = ctx.task, ctx.config
    trajectories = load_trajectories(ctx)
    scenarios, _, _ = load_scenarios(ctx)
    deploy = deployment_scenarios(ctx)
    data = _EvaluationData(
        *task.model_coordinates(*trajectories.split("test")),
        *task.model_coordinates(*trajectories.split("train")),
        w_bar=scenarios.w_bar,
        deploy=deploy,
        cases=task.closed_loop_cases(trajectories.split("test")[0], deploy, ctx.rng("closed-loop")),
        bounds=cfg.input_bounds(),
        conditions=_conditions(cfg, ctx.seed),
    )
    data.divergence_bound = divergence_bound(data.X_tr)
    return data


def _probed_numbers(metrics: dict) -> dict[str, float]:
    """{name: value} of the numbers of a metrics.json the rounding probe compares (``rmse@<condition>`` for the
    conditions after the first; None, where a number does not exist, left out)."""
    numbers = {k: metrics[k] for k in PROBED_METRICS if metrics.get(k) is not None}
    for cond, cm in list((metrics.get("conditions") or {}).items())[1:]:
        numbers.update({f"{k}@{cond}": cm[k] for k in _PROBED_CONDITION_METRICS if cm.get(k) is not None})
    return {k: float(v) for k, v in numbers.items()}


#: the worker process's evaluation data, per run directory (read on its first controller)
_WORKER_DATA: dict[str, tuple[RunContext, _EvaluationData]] = {}


def _evaluate_in_worker(ctx: RunContext, method: str, theta: np.ndarray, ctrl) -> dict[str, float]:
    """The rounding probe's evaluation of one controller in its worker process (:mod:`.rounding`): the numbers
    :func:`_probed_numbers` compares, at the given θ and weights."""
    key = f"{ctx.workdir}:{ctx.seed}"
    if key not in _WORKER_DATA:
        _WORKER_DATA.clear()
        _WORKER_DATA[key] = (ctx, _evaluation_data(ctx))
    ctx, data = _WORKER_DATA[key]
    with threadpool_limits(limits=1):
        metrics, _, _ = _evaluate(ctx, method, (theta, ctrl, []), data, time.perf_counter())
    return _probed_numbers(metrics)


def relative_changes(numbers: dict[str, float], again: dict[str, float]) -> dict[str, float]:
    """{name: |again − value| / |value|} over the numbers both have: 0 where both are equal (two +inf: the same
    divergence), +inf where only one is infinite or one is missing."""
    out = {}
    for name, value in numbers.items():
        other = again.get(name)
        if other is None or value == other:
            out[name] = 0.0 if other is not None else INF
        elif not (np.isfinite(value) and np.isfinite(other)):
            out[name] = INF
        else:
            out[name] = abs(other - value) / max(abs(value), 1e-300)
    return out


def _probe_model(ctx: RunContext, method: str, theta, ctrl) -> tuple[np.ndarray, object, str]:
    """(θ, weights, what they are) the rounding probe evaluates a controller at: its model's rerun result where
    the refine stage's probe reran it (model.npz ``theta_probe``), else its own θ (a closed form, a given model)."""
    base, _ = split_method(method)
    if not METHODS[base_method(base)].refined:
        return theta, ctrl, "its own θ"
    path = ctx.refined_model_path(base)
    arrays = load_model(ctx, path, "refine")
    if "theta_probe" not in arrays:
        return theta, ctrl, "its own θ"
    theta_probe = arrays["theta_probe"]
    if theta_probe.shape != theta.shape or not np.all(np.isfinite(theta_probe)):
        raise ArtifactError(f"{path}: array 'theta_probe' has shape {theta_probe.shape} or non-finite entries")
    ctrl_probe = _learned_weights(ctx, arrays, "_probe")
    return theta_probe, ctrl if ctrl_probe is None else ctrl_probe, "its refine run's rerun θ"


@dataclass(frozen=True)
class _StartedProbe:
    """A controller's second evaluation, started in the worker before its first one here: the call in flight, and
    the θ it is at (:func:`_probe_model`)."""

    pending: Pending
    at: str


def _start_probe(ctx: RunContext, method: str, source, other: OtherRounding) -> _StartedProbe:
    """Start the rounding probe's evaluation of a controller in the worker: it evaluates while this process does
    (the probe costs the longer of the two evaluations, not their sum). A worker that cannot start fails the call
    where its result is taken, as a probe fails (the controller's numbers marked)."""
    theta, ctrl, _ = source
    theta_probe, ctrl_probe, at = _probe_model(ctx, method, theta, ctrl)
    return _StartedProbe(other.submit(_evaluate_in_worker, worker_context(ctx), method, theta_probe, ctrl_probe), at)


def _rounding_probe(
    ctx: RunContext, method: str, source, metrics: dict, other: OtherRounding, started: _StartedProbe | None = None
) -> dict:
    """The rounding probe of a controller's numbers: evaluated again in the worker under another BLAS kernel, at
    its model's rerun θ (:func:`_probe_model`); the largest relative change of a reported number, and which.
    ``started``: that evaluation, started before this process's (:func:`_start_probe`); else it runs now."""
    if started is None:
        theta, ctrl, _ = source
        theta_probe, ctrl_probe, at = _probe_model(ctx, method, theta, ctrl)

        def second_evaluation():
            return other.run(_evaluate_in_worker, worker_context(ctx), method, theta_probe, ctrl_probe)

    else:
        second_evaluation, at = started.pending.result, started.at
    numbers = _probed_numbers(metrics)
    failed: str | None = None
    try:
        again = second_evaluation()
    except NumericalError as exc:  # e.g. a QP the rerun's θ cannot solve: nothing of this controller reproduced
        ctx.detail(f"evaluate {method}: the rounding probe's evaluation failed: {exc}")
        again, failed = {}, str(exc)
    changes = relative_changes(numbers, again)
    largest = max(changes, key=lambda k: changes[k]) if changes else None
    return {
        "rounding_probe_change": changes[largest] if largest else 0.0,
        "rounding_probe_metric": f"the probe's evaluation failed: {failed}" if failed else largest,
        "rounding_probe_at": at,
        "rounding_probe_path": other.path,
        "rounding_probe_changes": changes,
    }


def run(ctx: RunContext, methods: list[str] | None = None) -> dict:
    """Evaluate every controller of ``methods`` (default: the config's) not up to date; write each as it is done."""
    cfg = ctx.config
    methods = list(methods or cfg.evaluated_methods)
    check_method_names(methods, cfg.evaluated_methods, "evaluate.methods")
    sources = {m: method_model(ctx, m) for m in methods}  # checks every input before any work
    base_inputs = [ctx.trajectories_path, ctx.scenarios_path]
    todo = [
        m
        for m in methods
        if not ctx.up_to_date("evaluate", [ctx.metrics_path(m), ctx.rollout_path(m)], base_inputs + sources[m][2])
    ]
    for m in methods:
        if m not in todo:
            ctx.log(f"evaluate {m}: up to date")
    if not todo:
        return {}
    data = _evaluation_data(ctx)
    results = {}
    bar = ctx.progress("evaluate: methods", len(todo))
    other = OtherRounding() if cfg.refine.rounding_probe else None
    try:
        with threadpool_limits(limits=1), bar:  # small dense solves: one BLAS thread is fastest (see refine)
            for done, method in enumerate(todo, start=1):
                raise_if_interrupted()
                probe = _start_probe(ctx, method, sources[method], other) if other is not None else None
                started = time.perf_counter()
                metrics, nominal, failures = _evaluate(ctx, method, sources[method], data, started)
                elapsed = time.perf_counter() - started
                if other is not None:
                    metrics.update(_rounding_probe(ctx, method, sources[method], metrics, other, probe))
                _write_one(ctx, method, metrics, nominal, base_inputs + sources[method][2], elapsed)
                ctx.log(_summary_line(method, metrics, failures, len(data.cases), elapsed))
                results[method] = metrics
                bar.update(done)
    finally:
        if other is not None:
            other.close()
    return results


def _write_one(ctx: RunContext, method: str, metrics: dict, nominal, inputs: list, elapsed: float) -> None:
    """One controller's metrics.json, rollout.parquet and manifest (the manifest last)."""
    # written as soon as it is done, before it is reported: an interrupted run keeps every controller it reported
    mp, rp = ctx.metrics_path(method), ctx.rollout_path(method)
    write_metrics(mp, metrics)
    write_parquet(rp, _rollout_frame(nominal.flights, ctx.task.state_names))
    ctx.write_manifest(mp.parent, "evaluate", inputs, [mp, rp], elapsed, {"method": method})
