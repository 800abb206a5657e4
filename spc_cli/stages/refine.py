"""Stage refine: read the run's artifacts, hand each method its inputs, write refine/<method>/.

Every method is a unit of :mod:`spc_cli.methods`: this stage reads the scenarios, θ_TPC and (where a method
needs them) the training flights, builds each method's :class:`~spc_cli.methods.MethodInputs`, runs the method,
and writes its model.npz, trace.parquet, on-policy flights and manifest. Nothing here is a method's own.
"""

from __future__ import annotations

import time
from dataclasses import replace
from functools import partial

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from ..artifacts import write_npz, write_parquet
from ..errors import NumericalError, raise_if_interrupted
from ..methods import METHODS, MethodInputs, MethodResult, base_method, parse_method, unit_of
from ..methods.run import rerun_method, run_method
from ..mpc import divergence_bound
from ..optim import RefineDiverged
from .common import (
    RunContext,
    check_method_names,
    deployment_scenarios,
    load_scenarios,
    load_trajectories,
    trajectories_frame,
    worker_context,
)
from .rounding import OtherRounding

__all__ = ["READS", "method_inputs", "run"]

#: the config fields this stage reads (its manifest records them; a test makes every other field unreadable)
READS = ("system", "data", "cost", "refine", "evaluate.n_deploy", "evaluate.closed_loop")


def method_inputs(
    ctx: RunContext, method: str, rerun=None, rerun_path: str = "", like: MethodInputs | None = None
) -> MethodInputs:
    """Read what a method's setup reads (the task comes with the terminal weight of θ_TPC): the scenarios, θ_TPC, θ_emp,
    V's deployment scenarios and, on demand, the training flights in model coordinates (Θ and θ^(0) follow from
    them and the config). ``like``: another method's inputs of the same run, whose reads are shared (nothing is
    read again)."""
    if like is not None:
        return replace(like, method=parse_method(method), rerun=rerun, rerun_path=rerun_path)
    scenarios, theta0, theta_emp0 = load_scenarios(ctx)
    task = ctx.task
    cache: dict = {}

    def training_data():
        if "data" not in cache:
            cache["data"] = task.model_coordinates(*load_trajectories(ctx).split("train"))
        return cache["data"]

    def bound() -> float:
        if "bound" not in cache:
            cache["bound"] = divergence_bound(training_data()[0])
        return cache["bound"]

    return MethodInputs(
        config=ctx.config,
        source=str(ctx.config_path),
        task=task,
        seed=ctx.seed,
        method=parse_method(method),
        scenarios=scenarios,
        theta0=theta0,
        theta_emp0=theta_emp0,
        training_data=training_data,
        deployment=deployment_scenarios(ctx),
        rng=ctx.rng,
        log=ctx.log,
        detail=ctx.detail,
        divergence_bound=bound,
        progress=ctx.progress,
        rerun=rerun,
        rerun_path=rerun_path,
    )


def _rerun_in_worker(ctx: RunContext, method: str, kept_start: np.ndarray | None) -> tuple[str, object]:
    """The rounding probe's rerun (:func:`~spc_cli.methods.run.rerun_method`) in its worker process
    (:mod:`.rounding`), the run's inputs read again."""
    with threadpool_limits(limits=1):
        return rerun_method(method_inputs(ctx, method), kept_start)


def _run_one(ctx: RunContext, method: str, other: OtherRounding | None, like: MethodInputs | None):
    """One method, from its inputs to its result (and the inputs, for the next method to share); a run whose loss
    became non-finite keeps its trace."""
    rerun, path = None, ""
    if other is not None and unit_of(method).info.step_rule:
        rerun, path = partial(other.submit, _rerun_in_worker, worker_context(ctx), method), other.path
    inputs = method_inputs(ctx, method, rerun, path, like)
    try:
        return run_method(inputs), inputs
    except RefineDiverged as exc:
        # keep the path up to the failure for diagnosis; without a manifest no stage accepts it
        failed = ctx.trace_path(method).with_name("trace.failed.parquet")
        write_parquet(failed, pd.DataFrame(exc.trace))
        raise NumericalError(
            f"refine {method}, seed {ctx.seed}: {exc}; the trace of iterations 0..{exc.iteration - 1} is in "
            f"{failed} (kept for diagnosis, not an artifact)"
        ) from None


def run(ctx: RunContext, methods: list[str] | None = None) -> dict:
    cfg = ctx.config
    methods = list(methods or cfg.refine.all_methods)
    check_method_names(methods, cfg.refine.all_methods, "refine.methods")

    def inputs_of(method):
        extra = [ctx.trajectories_path] if METHODS[base_method(method)].needs_plant_data else []
        return [ctx.scenarios_path, *extra]

    todo = [
        m for m in methods if not ctx.up_to_date("refine", [ctx.refined_model_path(m), ctx.trace_path(m)], inputs_of(m))
    ]
    for m in methods:
        if m not in todo:
            ctx.log(f"refine {m}: up to date")
    if not todo:
        return {}
    inputs = None
    other = OtherRounding() if cfg.refine.rounding_probe else None
    results = {}
    # Many small (n+m)-sized solves per iteration: multithreaded BLAS on 2 cores only adds
    # synchronisation overhead (measured 15-50x slower), so pin it to one thread here.
    try:
        with threadpool_limits(limits=1):
            for method in todo:
                raise_if_interrupted()
                started = time.perf_counter()
                result, inputs = _run_one(ctx, method, other, inputs)
                # written as soon as it is done: an interrupted or failed run keeps every finished method (a rerun
                # resumes from the first method not written)
                _write_method(ctx, method, result, inputs_of(method), time.perf_counter() - started)
                results[method] = result.diagnostics
    finally:
        if other is not None:
            other.close()
    return results


def _write_flights(ctx: RunContext, method: str, batches: list, inputs: list) -> None:
    """Each on-policy update's flights as an artifact of its own (trajectories.parquet + manifest)."""
    for j, (X, U, R, theta) in enumerate(batches, start=1):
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


def _write_method(ctx: RunContext, method: str, result: MethodResult, inputs: list, wall_time_s: float) -> None:
    """refine/<method>/: model.npz, trace.parquet, the on-policy flights, and the manifest last."""
    cfg, mp, tp = ctx.config, ctx.refined_model_path(method), ctx.trace_path(method)
    _write_flights(ctx, method, result.batches, inputs)
    arrays = {"theta": result.theta, "names": np.array(ctx.task.model.names)}
    if (ctrl := result.controller_cost) is not None:
        arrays.update(q_diag=np.diag(ctrl.Q), r_diag=np.diag(ctrl.R))
    if result.probe is not None:  # the rounding probe's rerun result: the evaluate stage evaluates it too
        theta_probe, ctrl_probe = result.probe
        arrays["theta_probe"] = theta_probe
        if ctrl_probe is not None:
            arrays.update(q_diag_probe=np.diag(ctrl_probe.Q), r_diag_probe=np.diag(ctrl_probe.R))
    write_npz(mp, **arrays)
    write_parquet(tp, result.trace)
    ctx.write_manifest(
        mp.parent,
        "refine",
        inputs,
        [mp, tp],
        wall_time_s,
        {
            "method": method,
            "diagnostics": result.diagnostics,
            "box": cfg.refine.box.model_dump(exclude_none=True),
            "optimizer": cfg.refine.optimizer_for(method).model_dump() if unit_of(method).info.step_rule else None,
            "terminal_weight": "DARE of θ_TPC (held fixed)" if cfg.cost.P == "dare" else "given in cost.P",
        },
    )
    ctx.detail(f"refine {method}: wrote {mp} and {tp.name}")
