"""Stage evaluate: V(θ) where defined, test prediction MSE and closed-loop Clarabel MPC per method.

Writes evaluate/<method>/metrics.json and rollout.parquet.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from ..artifacts import write_json, write_parquet
from ..errors import SolverError, raise_if_interrupted
from ..lq import QuadraticCost
from ..methods import METHODS, base_method, split_method
from ..metrics import closed_loop_metrics
from ..mpc import QP_SOLVER, UNCONSTRAINED
from ..progress import Progress
from ..sysid import prediction_mse, residuals
from .common import (
    RunContext,
    check_method_names,
    deployment_scenarios,
    load_model,
    load_scenarios,
    load_theta,
    load_trajectories,
)

__all__ = ["method_model", "run"]


def method_model(ctx: RunContext, method: str):
    """(θ, controller cost or None, the artifacts they came from) of an evaluated method."""
    base, _ = split_method(method)
    if base == "oracle":
        return ctx.task.theta_true, None, []
    if base == "nominal":
        return ctx.task.theta_nominal, None, []
    if base == "tpc":
        return load_theta(ctx, ctx.model_path, "identify"), None, [ctx.model_path]
    path = ctx.refined_model_path(base)
    arrays = load_model(ctx, path, "refine")
    ctrl = None
    if "q_diag" in arrays:
        ctrl = QuadraticCost(np.diag(arrays["q_diag"]), np.diag(arrays["r_diag"]), ctx.task.cost.P)
    return arrays["theta"], ctrl, [path]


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


def _closed_loops(ctx: RunContext, method: str, data: _EvaluationData, theta, ctrl, mode: str, preview):
    """The controller's MPC flights under each evaluation condition: (metrics by condition, QP statuses, solve
    time, the nominal batch, the unsolved QPs)."""
    task, cfg = ctx.task, ctx.config
    by_condition: dict[str, dict] = {}
    statuses: dict[str, int] = {}
    failures: list[dict] = []
    solve_time, nominal = 0.0, None
    # the λ-sweep points and the @lipschitz readings are an appendix: nominal condition only
    for condition in data.conditions[:1] if cfg.nominal_condition_only(method) else data.conditions:
        try:
            batch = task.closed_loop(
                theta,
                data.cases,
                mode=mode,
                w_bar=preview,
                controller_cost=ctrl,
                condition=None if condition.is_nominal else condition,
            )
        except SolverError as exc:
            raise SolverError(
                f"evaluate {method}, seed {ctx.seed}, condition {condition.name}: {exc}", exc.status, exc.step
            ) from None
        E = np.stack([f.E for f in batch.flights])
        dU = np.stack([f.dU for f in batch.flights])
        by_condition[condition.name] = closed_loop_metrics(E, dU, np.zeros_like(E), task.cost, task.tracked)
        solve_time += batch.solve_time_s
        failures.extend({**f, "condition": condition.name} for f in batch.failures)
        for k, v in batch.statuses.items():
            statuses[k] = statuses.get(k, 0) + v
        if nominal is None:
            nominal = batch
    return by_condition, statuses, solve_time, nominal, failures


def _evaluate(ctx: RunContext, method: str, source, data: _EvaluationData, started: float):
    """metrics.json of one controller, and its nominal batch of flights (the rollout artifact)."""
    task, cfg = ctx.task, ctx.config
    theta, ctrl, _ = source
    mode = cfg.disturbance_mode(method)
    # a preview is the mean training residual of the controller's own model, eq. (5) with
    # its θ (for θ_TPC exactly the scenarios' W̄); V keeps Definition 1's W̄ of θ_TPC for every model
    preview = (
        residuals(task.model, theta, data.X_tr, data.U_tr).mean(axis=0) if mode.startswith("preview") else data.w_bar
    )
    metrics = {
        "method": method,
        "disturbance_mode": mode,
        "deployment_cost": (
            task.deployment_cost(theta, data.w_bar, data.deploy, controller_cost=ctrl)
            if data.deploy is not None
            else None
        ),
        "pred_mse": prediction_mse(task.model, theta, data.X_te, data.U_te),
        "n_plant_flights": _flights(ctx, method),
    }
    by_condition, statuses, solve_time, nominal, failures = _closed_loops(ctx, method, data, theta, ctrl, mode, preview)
    metrics.update(by_condition[data.conditions[0].name])
    U = np.stack([f.U for f in nominal.flights])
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
            if bounds is None
            else float(np.mean(np.isclose(U, bounds[0], atol=1e-6) | np.isclose(U, bounds[1], atol=1e-6)))
        ),
        wall_time_s=time.perf_counter() - started,
    )
    return metrics, nominal, failures


def _summary_line(method: str, metrics: dict, failures: list, runs: int, elapsed: float) -> str:
    """The one log line of a controller (off a terminal, the only one)."""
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
    )


def run(ctx: RunContext, methods: list[str] | None = None) -> dict:
    """Evaluate every controller of ``methods`` (default: the config's) not up to date; write each as it is done."""
    cfg = ctx.config
    methods = list(methods or cfg.evaluated_methods)
    check_method_names(methods, cfg.evaluated_methods, "evaluate.methods")
    ctx.bind_terminal_weight(load_theta(ctx, ctx.model_path, "identify"))
    sources = {m: method_model(ctx, m) for m in methods}  # checks every input before any work
    base_inputs = [ctx.trajectories_path, ctx.scenarios_path]
    todo = [
        m
        for m in methods
        if not ctx.up_to_date([ctx.metrics_path(m), ctx.rollout_path(m)], base_inputs + sources[m][2])
    ]
    for m in methods:
        if m not in todo:
            ctx.log(f"evaluate {m}: up to date")
    if not todo:
        return {}
    task = ctx.task
    trajectories = load_trajectories(ctx)
    scenarios, _, _ = load_scenarios(ctx)
    deploy = deployment_scenarios(ctx)
    data = _EvaluationData(
        *task.model_coordinates(*trajectories.split("test")),
        *task.model_coordinates(*trajectories.split("train")),
        w_bar=scenarios.w_bar,
        deploy=deploy,
        cases=task.closed_loop_cases(trajectories.split("test")[0], deploy),
        bounds=cfg.input_bounds(),
        conditions=_conditions(cfg, ctx.seed),
    )
    results = {}
    bar = Progress("evaluate: methods", len(todo), quiet=ctx.quiet)
    with threadpool_limits(limits=1), bar:  # small dense solves: one BLAS thread is fastest (see refine)
        for done, method in enumerate(todo, start=1):
            raise_if_interrupted()
            started = time.perf_counter()
            metrics, nominal, failures = _evaluate(ctx, method, sources[method], data, started)
            elapsed = time.perf_counter() - started
            # written as soon as it is done, before it is reported: an interrupted run keeps every controller
            # it reported
            mp, rp = ctx.metrics_path(method), ctx.rollout_path(method)
            write_json(mp, metrics)
            write_parquet(rp, _rollout_frame(nominal.flights, task.state_names))
            ctx.write_manifest(
                mp.parent,
                "evaluate",
                base_inputs + sources[method][2],
                [mp, rp],
                elapsed,  # the manifest's wall time is this method's own
                {"method": method},
            )
            ctx.log(_summary_line(method, metrics, failures, len(data.cases), elapsed))
            results[method] = metrics
            bar.update(done)
    return results
