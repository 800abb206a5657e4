"""The shared driver of every method with a step rule: optimize, diagnose (Theorem 5, the rounding probe), trace.

A unit's ``build`` gives a :class:`~spc_cli.methods.base.Problem`; :func:`solve` runs it (one run of the
optimizer, or the problem's own ``solve``: data rounds, multiplier rounds, starts, judged rounds) and returns a
:class:`~spc_cli.methods.base.MethodResult` with the trace frame and the diagnostics the report reads.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..errors import NumericalError
from ..optim import (
    ROUNDING_CHAOTIC_ABOVE,
    ROUNDING_PROBE_SIZE,
    OptimizerSettings,
    RefineDiverged,
    RefineResult,
    optimize,
)
from ..theory import gradient_mapping_bound, path_diagnostics
from .base import MethodInputs, MethodResult, Problem, stream_of

if TYPE_CHECKING:  # pandas is imported where a frame is made (the config imports the methods: every start)
    import pandas as pd

__all__ = [
    "optimizer_settings",
    "optimize_problem",
    "solve",
    "rerun_perturbed",
    "fixed_objective",
    "rounding_probe",
    "started_rerun",
]


def optimizer_settings(inputs: MethodInputs, problem: Problem) -> OptimizerSettings:
    """The optimizer of one method: the config block with its overrides, and the method's τ.

    The @lipschitz reading of an on-policy method updates its data every max_iterations / updates steps
    (the first builds' schedule); the converged one optimizes to its stopping rule between updates.
    """
    refine = inputs.refine
    opt = refine.optimizer_for(inputs.method.model)
    tau = problem.tau
    if problem.onpolicy is not None and inputs.method.lipschitz:
        tau = opt.max_iterations // refine.n_updates
    fields = opt.model_dump()
    fields["betas"] = tuple(fields["betas"])
    return OptimizerSettings(**fields, tau=tau, deployment_trace_every=refine.deployment_trace_every)


def optimize_problem(
    inputs: MethodInputs, problem: Problem, settings: OptimizerSettings, emp0, V, progress=None
) -> RefineResult:
    """Optimize one method: Algorithm 1 as written for the @lipschitz reading (one run, data updates every τ
    steps), else the problem's own solve where it has one, else one run of the optimizer."""
    rng = inputs.rng(f"refine-{stream_of(inputs.method.model)}")
    if problem.solve is not None and not inputs.method.lipschitz:
        return problem.solve(problem, settings, emp0, V, rng, progress)
    return optimize(
        problem.objective,
        problem.start,
        emp0,
        problem.box,
        settings,
        rng,
        update_theta_emp=problem.update_theta_emp,
        deployment_cost=V,
        progress=progress,
    )


def rerun_perturbed(inputs: MethodInputs, problem: Problem, settings: OptimizerSettings, kept_start):
    """Rerun one method from its start and θ_emp each times (1 ± 1e-12), with seeded signs.

    A multi-start result is rerun from the start it kept (``kept_start``). The random streams are the run's
    (the on-policy flights are flown again, with the same noise), and nothing is written. Returns
    ``("ok", (θ, whether the rerun also found no minimum in Θ))`` or ``("failed", the reason)``.
    """
    method = inputs.method.model
    emp0 = _theta_emp0(inputs, problem)
    signs = np.where(inputs.rng(f"rounding-probe-{method}").random(problem.start.shape) < 0.5, -1.0, 1.0)
    if kept_start is not None:  # one run from the start it kept, not its way through the starts
        problem.start, problem.starts, problem.solve = kept_start, None, None
    problem.start = problem.start * (1.0 + ROUNDING_PROBE_SIZE * signs)
    emp = emp0 * (1.0 + ROUNDING_PROBE_SIZE * signs[: emp0.size])
    try:
        res = optimize_problem(inputs, problem, settings, emp, None)
        return "ok", (res.theta, res.no_minimum)
    except (RefineDiverged, NumericalError) as exc:
        return "failed", str(exc)


def fixed_objective(problem: Problem, emp0: np.ndarray, paper_reading: bool) -> Callable | None:
    """params -> the method's objective value, where one objective is minimized throughout (None where θ_emp,
    the data or the rounds change it): the probe then says whether a moved result is at an equal objective."""
    if problem.update_theta_emp is not None or not problem.fixed_objective:
        return None
    if problem.constrained is not None and not paper_reading:
        control = problem.constrained.objective
        return lambda params: control(params).value
    objective = problem.objective
    return lambda params: objective(params, emp0).value


def rounding_probe(inputs: MethodInputs, res: RefineResult, problem: Problem, V, rerun, path: str, objective=None):
    """Is this method's result reproducible beyond rounding? Rerun it on another numeric path.

    ``rerun(kept_start)`` is the outcome of :func:`rerun_perturbed` on the path ``path``: in a refine run, a worker
    process under another BLAS kernel (started before the run where it can be, :func:`started_rerun`). Returns the
    relative change of the final parameters and, where the task has V, of the final V, the path, and
    ``rounding_chaotic``: the reported number (V where the task has it, else θ) moved by more than
    :data:`~spc_cli.optim.ROUNDING_CHAOTIC_ABOVE` (a tenth of the 1e-6 a number is held to). A result that is the
    finding "no minimum in Θ" (:attr:`~spc_cli.optim.RefineResult.no_minimum`) is ``no_minimum_reproduced`` when the rerun found it too:
    the finding reproduces, though the θ at the crossing need not. With ``objective`` (:func:`fixed_objective`)
    the relative change of the objective between the two results is recorded too: a result that moved at an
    equal objective sits in a valley the objective does not resolve.
    """
    method = inputs.method.model
    status, outcome = rerun(res.thetas[0] if problem.starts is not None else None)
    if status != "ok":
        inputs.detail(f"refine {method}: rounding probe failed: {outcome}")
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
        "rounding_probe_params": outcome,
    }
    measured = change
    if V is not None:
        v, v_probe = V(res.theta), V(outcome)
        out["rounding_probe_deployment_change"] = measured = float(abs(v_probe - v) / max(abs(v), 1e-300))
    out["rounding_chaotic"] = bool(not measured <= ROUNDING_CHAOTIC_ABOVE)
    out["no_minimum_reproduced"] = bool(res.no_minimum and rerun_no_minimum)
    if objective is not None:
        f, f_probe = objective(res.theta), objective(outcome)
        out["rounding_probe_objective_change"] = float(abs(f_probe - f) / max(abs(f), 1e-300))
    inputs.detail(
        f"refine {method}: rounding probe ({path}, start ×(1 ± {ROUNDING_PROBE_SIZE:g})) moved the result by "
        f"{change:.1e}" + (f" and V by {out['rounding_probe_deployment_change']:.1e}" if V is not None else "")
    )
    return out


def started_rerun(inputs: MethodInputs, problem: Problem):
    """The rounding probe's rerun, started before the run where it starts where the run does (one start): it then
    computes on the other path while this process runs the method, and the probe costs the longer of the two runs,
    not their sum. None where there is no probe, and where the problem has several starts (the rerun starts from
    the one the run keeps, known only after it)."""
    if inputs.rerun is None or problem.starts is not None:
        return None
    return inputs.rerun(None)


def _theta_emp0(inputs: MethodInputs, problem: Problem) -> np.ndarray:
    """θ_emp at the start: the scenarios' (eq. (7)) where the parameters are θ, else the start itself."""
    return inputs.theta_emp0 if problem.start.size == inputs.theta0.size else problem.start


def _progress_bar(inputs: MethodInputs, problem: Problem, settings: OptimizerSettings):
    rounds = problem.rounds if not inputs.method.lipschitz else None
    label, total = rounds if rounds is not None else ("iterations", settings.max_iterations)
    return inputs.progress(f"refine {inputs.method.model}: {label}", total)


def _optimized(inputs: MethodInputs, problem: Problem, settings, emp0, V) -> tuple[RefineResult, dict, tuple]:
    """The run and its diagnostics: Theorem 5's (and its bound along the path), whether it counts (and the method's
    own facts), the probe."""
    paper_reading = inputs.method.lipschitz
    early = started_rerun(inputs, problem)
    bar = _progress_bar(inputs, problem, settings)
    with bar:
        res = optimize_problem(inputs, problem, settings, emp0, V, lambda k, _total: bar.update(k))
    # Theorem 5's bound along the path: for the diagnostics' check and the trace frame
    bound = gradient_mapping_bound(
        res.trace["loss"], res.trace["gradient_mapping_norm"], res.step_size, settings.rule, settings.sigma
    )
    diag = path_diagnostics(
        res.trace,
        res.thetas,
        res.step_size,
        res.lipschitz_estimate,
        inputs.method.info.covered_by_theory,  # Theorem 5 is about a fixed objective
        settings.rule,
        settings.sigma,
        res.stop_reason,
        bound,
    )
    diag["iterations"] = res.steps  # accepted steps (the on-policy rounds repeat their start row)
    diag.update({"result_counts": res.counts, "stop_detail": res.stop_detail})
    if problem.diagnostics is not None and not paper_reading:
        diag.update(problem.diagnostics(problem, res))
    if inputs.rerun is not None:
        objective = fixed_objective(problem, emp0, paper_reading)
        start_rerun = inputs.rerun

        def rerun(kept_start):  # the rerun started before the run, or now from the start the run kept
            return (early if early is not None else start_rerun(kept_start)).result()

        diag.update(rounding_probe(inputs, res, problem, V, rerun, inputs.rerun_path, objective))
    return res, diag, bound


def _frame(res: RefineResult, bound: tuple[np.ndarray, np.ndarray], diag: dict) -> pd.DataFrame:
    """The trace frame: the optimizer's columns, Theorem 5's bound along the path (``bound``: the bound and
    min ‖G‖² up to each row, :func:`~spc_cli.theory.gradient_mapping_bound`), and θ's entries."""
    import pandas as pd

    frame = pd.DataFrame(res.trace)
    frame["gm_bound"], frame["min_gm_sq"] = bound
    for k in range(res.thetas.shape[1]):
        frame[f"theta{k}"] = res.thetas[:, k]
    updates = frame.loc[frame["theta_emp_updated"], "theta_emp_distance"]
    diag["theta_emp_update_distance_max"] = float(updates.max()) if len(updates) else None
    return frame


def _result_facts(inputs: MethodInputs, problem: Problem, theta_final: np.ndarray, diag: dict) -> None:
    """How far θ moved, from θ_TPC and from Θ (the spread term's share of F at either end is a fact of the model,
    which the report stage computes from the artifacts)."""
    theta0 = inputs.theta0
    # a start outside Θ (e.g. a physically inadmissible θ_TPC): refine starts from its projection
    start = problem.start[: theta0.size]  # θ's part (DiffCtrl's start also holds its log weights)
    diag["theta0_projection_distance"] = float(np.linalg.norm(inputs.box.project(start) - start))
    diag["theta_relative_change"] = float(np.linalg.norm(theta_final - theta0) / np.linalg.norm(theta0))


def _count_flights(inputs: MethodInputs, problem: Problem, frame: pd.DataFrame, diag: dict) -> None:
    """Cumulative plant flights behind each iterate of an on-policy method, and in all."""
    if problem.onpolicy is None:
        return
    n_train = inputs.training_data()[0].shape[0]
    rounds = np.cumsum(frame["theta_emp_updated"].to_numpy())
    if problem.flights is not None and not inputs.method.lipschitz:
        diag["n_plant_flights"], frame["flights"] = problem.flights(problem, n_train, rounds)
    else:
        diag["n_plant_flights"] = problem.onpolicy.flights
        frame["flights"] = n_train + problem.onpolicy.budget * rounds


def solve(inputs: MethodInputs, problem: Problem) -> MethodResult:
    """One method with a step rule: optimize, diagnose (Theorem 5, the rounding probe), and its trace frame.

    Raises NumericalError naming the method and seed; a run whose loss became non-finite keeps its trace up to the
    failure in ``trace.failed.parquet`` beside the method's artifacts (written by the stage: the error carries it).
    """
    method = inputs.method.model

    def V(params):
        # analytical reference only: never seen by the algorithm (the ceiling's objective is V itself)
        theta, ctrl = problem.split(params)
        return inputs.deployment_cost(theta, controller_cost=ctrl)

    settings = optimizer_settings(inputs, problem)
    V_path = V if inputs.has_deployment else None
    emp0 = _theta_emp0(inputs, problem)
    try:
        res, diag, bound = _optimized(inputs, problem, settings, emp0, V_path)
    except RefineDiverged:
        raise
    except NumericalError as exc:
        raise NumericalError(f"refine {method}, seed {inputs.seed}: {exc}") from None
    probe_params = diag.pop("rounding_probe_params", None)
    frame = _frame(res, bound, diag)
    theta_final, ctrl_final = problem.split(res.theta)
    _result_facts(inputs, problem, theta_final, diag)
    _count_flights(inputs, problem, frame, diag)
    inputs.log(
        f"refine {method}: {settings.rule}, {res.stop_reason.split('; ')[0]} after {diag['iterations']} iterations "
        f"({res.evaluations} evaluations); L̃ {diag['surrogate_initial']:.4g} -> {diag['surrogate_final']:.4g}, "
        + (
            f"V {diag['deployment_cost_initial']:.4g} -> {diag['deployment_cost_final']:.4g}, "
            if inputs.has_deployment
            else ""
        )
        + f"{diag['diagnosis']}"
    )
    batches = problem.onpolicy.batches if problem.onpolicy is not None else []
    probe = problem.split(probe_params) if probe_params is not None else None
    return MethodResult(theta_final, ctrl_final, frame, diag, batches, probe)
