"""Stage evaluate: V(θ), test prediction MSE and a bounded closed-loop MPC run per method.

Writes evaluate/<method>/metrics.json and rollout.parquet.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from ..artifacts import write_json, write_manifest, write_parquet
from ..config import REFINE_METHODS
from ..errors import SolverError
from ..metrics import closed_loop_metrics, deployment_cost
from ..mpc import LinearMPC, run_closed_loop
from ..sysid import prediction_mse
from .common import (
    RunContext,
    build_cost,
    build_model,
    build_plant,
    deployment_scenarios,
    load_scenarios,
    load_theta,
    load_trajectories,
)


def method_theta(ctx: RunContext, method: str) -> tuple[np.ndarray, list[Path]]:
    """θ of a method and the artifact it came from."""
    if method == "oracle":
        A, B = ctx.config.true_matrices()
        return np.concatenate([A.ravel(), B.ravel()]), []
    if method == "tpc":
        return load_theta(ctx, ctx.model_path, "identify"), [ctx.model_path]
    if method in REFINE_METHODS:
        path = ctx.refined_model_path(method)
        return load_theta(ctx, path, "refine"), [path]
    raise ValueError(f"unknown method {method}")


def _rollout_frame(X: np.ndarray, U: np.ndarray) -> pd.DataFrame:
    runs, T1, n = X.shape
    m = U.shape[2]
    frame = pd.DataFrame({"run": np.repeat(np.arange(runs), T1), "t": np.tile(np.arange(T1), runs)})
    Upad = np.concatenate([U, np.full((runs, 1, m), np.nan)], axis=1)
    for j in range(n):
        frame[f"x{j}"] = X[:, :, j].ravel()
    for j in range(m):
        frame[f"u{j}"] = Upad[:, :, j].ravel()
    for j in range(n):
        frame[f"r{j}"] = 0.0
    return frame


def run(ctx: RunContext, methods: list[str] | None = None) -> dict:
    cfg = ctx.config
    methods = list(methods or cfg.evaluate.methods)
    sources = {m: method_theta(ctx, m) for m in methods}  # checks every input before any work
    base_inputs = [ctx.trajectories_path, ctx.scenarios_path]
    todo = [
        m
        for m in methods
        if not ctx.up_to_date([ctx.metrics_path(m), ctx.rollout_path(m)], base_inputs + sources[m][1])
    ]
    for m in set(methods) - set(todo):
        ctx.log(f"evaluate {m}: up to date")
    if not todo:
        return {}
    data = load_trajectories(ctx)
    scenarios, _, _ = load_scenarios(ctx)
    model, cost, plant = build_model(cfg), build_cost(cfg), build_plant(cfg)
    x0_dep, W_dep = deployment_scenarios(ctx, plant)
    X_te, U_te = data.split("test")
    cl = cfg.evaluate.closed_loop
    bounds = cfg.input_bounds()
    N_mpc = cl.horizon
    w_bar = scenarios.w_bar
    w_pad = np.vstack([w_bar, np.zeros((N_mpc, w_bar.shape[1]))])
    n_runs = min(cl.n_runs, x0_dep.shape[0])

    results = {}
    with threadpool_limits(limits=1):  # small dense solves: one BLAS thread is fastest (see refine)
        for method in todo:
            started = time.perf_counter()
            theta, _ = sources[method]
            A, B = model.matrices(theta)
            metrics = {
                "method": method,
                "deployment_cost": deployment_cost(plant, A, B, cost, w_bar, x0_dep, W_dep),
                "pred_mse": prediction_mse(model, theta, X_te, U_te),
            }
            mpc = LinearMPC(A, B, cost, N_mpc, with_bounds=bounds is not None)
            lo, hi = bounds if bounds is not None else (None, None)
            Xs, Us, statuses, solve_time = [], [], {}, 0.0
            for r in range(n_runs):
                try:
                    res = run_closed_loop(
                        plant.simulate, mpc, x0_dep[r], W_dep[r], lambda t: w_pad[t : t + N_mpc], lo, hi
                    )
                except SolverError as exc:
                    raise SolverError(
                        f"evaluate {method}, seed {ctx.seed}, run {r}: {exc}", exc.status, exc.step
                    ) from None
                Xs.append(res.X)
                Us.append(res.U)
                solve_time += res.solve_time_s
                for k, v in res.statuses.items():
                    statuses[k] = statuses.get(k, 0) + v
            X, U = np.stack(Xs), np.stack(Us)
            metrics.update(closed_loop_metrics(X, U, np.zeros_like(X), cost))
            metrics.update(
                solver_statuses=statuses,
                qp_solves=int(sum(statuses.values())),
                qp_solve_time_s=solve_time,
                n_closed_loop_runs=n_runs,
                mpc_horizon=N_mpc,
                input_bound=None if bounds is None else bounds[1].tolist(),
                input_bound_active_fraction=(
                    None if bounds is None else float(np.mean(np.isclose(np.abs(U), bounds[1], rtol=1e-6)))
                ),
            )
            results[method] = (metrics, _rollout_frame(X, U), started, sources[method][1])
            ctx.log(
                f"evaluate {method}: V {metrics['deployment_cost']:.4g}, closed-loop cost {metrics['cl_cost']:.4g}, "
                f"pred MSE {metrics['pred_mse']:.3g}"
            )
    for method, (metrics, frame, started, extra_inputs) in results.items():
        mp, rp = ctx.metrics_path(method), ctx.rollout_path(method)
        write_json(mp, metrics)
        write_parquet(rp, frame)
        write_manifest(
            mp.parent, "evaluate", ctx.hash, ctx.seed, base_inputs + extra_inputs, [mp, rp], started, {"method": method}
        )
    return {m: r[0] for m, r in results.items()}
