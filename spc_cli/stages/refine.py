"""Stage refine: projected-gradient refinement per method; write refine/<method>/model.npz + trace.parquet."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from ..artifacts import write_manifest, write_npz, write_parquet
from ..refine import Box, RefineSettings, projected_gradient
from ..surrogates import disturbance_spread_cost, plan_only_objective, spc_surrogate
from ..sysid import empirical_evaluation_parameter
from ..theory import gradient_mapping_bound, path_diagnostics
from .common import RunContext, deployment_scenarios, load_scenarios


def _box(ctx: RunContext, theta0: np.ndarray) -> Box:
    """Θ from the config, intersected with the model's physically admissible range."""
    spec = ctx.config.refine.box
    if spec.radius is not None:
        lo, hi = theta0 - spec.radius, theta0 + spec.radius
    elif spec.relative is not None:
        half = spec.relative * np.abs(theta0)
        lo, hi = theta0 - half, theta0 + half
    else:
        lo, hi = np.array(spec.lower, dtype=float), np.array(spec.upper, dtype=float)
    adm_lo, adm_hi = ctx.task.model.admissible_range()
    lo, hi = np.maximum(lo, adm_lo), np.minimum(hi, adm_hi)
    # where the config box misses the admissible range entirely, Θ is the admissible value nearest θ_TPC
    empty = lo > hi
    nearest = np.clip(theta0, adm_lo, adm_hi)
    lo, hi = np.where(empty, nearest, lo), np.where(empty, nearest, hi)
    return Box(lo, hi)


def run(ctx: RunContext, methods: list[str] | None = None) -> dict:
    cfg = ctx.config
    methods = list(methods or cfg.refine.methods)
    inputs = [ctx.scenarios_path]
    todo = [m for m in methods if not ctx.up_to_date([ctx.refined_model_path(m), ctx.trace_path(m)], inputs)]
    for m in set(methods) - set(todo):
        ctx.log(f"refine {m}: up to date")
    if not todo:
        return {}
    scenarios, theta0, theta_emp0 = load_scenarios(ctx)
    task = ctx.task
    model, cost = task.model, task.cost
    box = _box(ctx, theta0)
    deploy = deployment_scenarios(ctx)
    w_bar = scenarios.w_bar

    def V(theta: np.ndarray) -> float:
        # analytical reference only: never seen by the algorithm
        return task.deployment_cost(theta, w_bar, deploy)

    results = {}
    # Many small (n+m)-sized solves per iteration: multithreaded BLAS on 2 cores only adds
    # synchronisation overhead (measured 15-50x slower), so pin it to one thread here.
    with threadpool_limits(limits=1):
        for method in todo:
            started = time.perf_counter()
            if method == "plan-only":

                def objective(th, _emp):
                    return plan_only_objective(model, th, scenarios, cost)
            else:

                def objective(th, emp):
                    return spc_surrogate(model, th, emp, scenarios, cost)

            update = None
            if method == "u-spc":

                def update(th):
                    emp = empirical_evaluation_parameter(model, th, scenarios, cost)
                    return emp.theta_emp, emp.distance

            settings = RefineSettings(
                iterations=cfg.refine.iterations,
                step_size=cfg.refine.step_size,
                tau=cfg.refine.tau if method == "u-spc" else 0,
                lipschitz_samples=cfg.refine.lipschitz_samples,
            )
            K = settings.iterations
            every = max(1, K // 5)

            def progress(k, total, method=method, every=every):
                if k % every == 0 or k == total:
                    ctx.log(f"refine {method}: iteration {k}/{total}")

            res = projected_gradient(
                objective,
                theta0,
                theta_emp0,
                box,
                settings,
                ctx.rng(f"refine-{method}"),
                update_theta_emp=update,
                deployment_cost=V if deploy is not None else None,
                progress=progress,
            )
            diag = path_diagnostics(res.trace, res.thetas, res.step_size, res.lipschitz_estimate, method != "u-spc")
            bound, min_gm_sq = gradient_mapping_bound(
                res.trace["loss"], res.trace["gradient_mapping_norm"], res.step_size
            )
            frame = pd.DataFrame(res.trace)
            frame["gm_bound"] = bound
            frame["min_gm_sq"] = min_gm_sq
            for k in range(res.thetas.shape[1]):
                frame[f"theta{k}"] = res.thetas[:, k]
            updates = frame.loc[frame["theta_emp_updated"], "theta_emp_distance"]
            diag["theta_emp_update_distance_max"] = float(updates.max()) if len(updates) else None
            # share of the self-evaluation F that is the input-independent spread term c(A) (DESIGN §4.2)
            for label, th, k in (("initial", theta0, 0), ("final", res.theta, K)):
                c, _ = disturbance_spread_cost(model.matrices(th)[0], scenarios.deviations, cost)
                diag[f"spread_share_{label}"] = c / float(res.trace["self_cost"][k])
            # θ_TPC outside Θ (physically inadmissible): refine starts from its projection
            diag["theta0_projection_distance"] = float(np.linalg.norm(box.project(theta0) - theta0))
            diag["elapsed_s"] = time.perf_counter() - started
            results[method] = (res, frame, diag, time.perf_counter() - started)
            ctx.log(
                f"refine {method}: L̃ {diag['surrogate_initial']:.4g} -> {diag['surrogate_final']:.4g}, "
                + (
                    f"V {diag['deployment_cost_initial']:.4g} -> {diag['deployment_cost_final']:.4g}, "
                    if deploy
                    else ""
                )
                + f"boundary {diag['boundary_fraction_final']:.0%}"
            )
    # write only after every method succeeded
    for method, (res, frame, diag, elapsed) in results.items():
        mp, tp = ctx.refined_model_path(method), ctx.trace_path(method)
        write_npz(mp, theta=res.theta, names=np.array(model.names))
        write_parquet(tp, frame)
        write_manifest(
            mp.parent,
            "refine",
            ctx.hash,
            ctx.seed,
            inputs,
            [mp, tp],
            time.perf_counter() - elapsed,  # this method's own wall time
            {"method": method, "diagnostics": diag, "box": cfg.refine.box.model_dump(exclude_none=True)},
        )
        ctx.log(f"refine {method}: wrote {mp} and {tp.name}")
    return {m: r[2] for m, r in results.items()}
