"""`make bench`: side-by-side timings of the hot paths, as ratios measured in one run.

Run as ``python -m tests.support.benchmarks [--out reports/bench] [--quick]`` from the repository root (``make bench``
does). Every figure is the median of repeated runs. The machine (cores, BLAS and its threads) is printed at
the top of the report. Nothing here asserts a time; the tests check correctness. Not part of the runtime
package: the CLI never imports it.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_info, threadpool_limits

from spc_cli.lq import QuadraticCost
from spc_cli.surrogates import (
    ScenarioSet,
    scenario_objective,
    scenario_objective_bruteforce,
    spc_surrogate,
)
from spc_cli.systems.quadrotor import nominal_theta, quadrotor_error_model

__all__ = ["run_benchmarks", "main"]

from .bench_gym import bench_gym_plant_steps, bench_trace_cadence, gym_section
from .bench_probe import bench_probe_beside, probe_section
from .reference_implementations import dense_reference_gradient, numpy_loop_gradient, numpy_rk4_step


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _slope(x, y) -> float:
    """Least-squares slope of log y against log x."""
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def _quadrotor_problem(horizon: int, count: int, seed: int = 0):
    model = quadrotor_error_model()
    theta = nominal_theta(1.0, 0.15, 0.02)
    rng = np.random.default_rng(seed)
    cost = QuadraticCost(np.diag([100, 100, 100, 4, 4, 4, 25, 25.0]), np.diag([11.1, 11.1, 0.04]), np.eye(8) * 50)
    scenarios = ScenarioSet(x0=0.1 * rng.normal(size=(count, 8)), W=1e-3 * rng.normal(size=(count, horizon, 8)))
    theta_emp = theta * (1 + 0.01 * rng.normal(size=theta.size))
    return model, theta, theta_emp, scenarios, cost


def bench_kernels(config_path: Path, horizon: int, count: int, repeats: int) -> list[dict]:
    """Compiled kernels against the NumPy loops they replaced: one refine gradient, one plant flight batch."""
    from spc_cli.config import load_config
    from spc_cli.systems import build_task

    args = _quadrotor_problem(horizon, count)
    compiled = _median_time(lambda: spc_surrogate(*args), repeats)
    loops = _median_time(lambda: numpy_loop_gradient(*args), repeats)
    plant = build_task(load_config(config_path)).plant
    x0 = np.tile(np.array([0.0, 0, 0, 0, 0, 0, 0.01, -0.01]), (8, 1))
    u = np.array([[0.01, -0.02, 9.9]] * 8)

    def fly(step):
        x = x0
        for t in range(horizon):
            x = step(x, u, t * plant.params.dt_s)
        return x

    compiled_plant = _median_time(lambda: fly(plant.step), repeats)
    loops_plant = _median_time(lambda: fly(lambda x, u, t: numpy_rk4_step(plant, x, u, t)), repeats)
    return [
        {
            "benchmark": "kernels",
            "variant": "refine gradient",
            "size": horizon,
            "fast_s": compiled,
            "reference_s": loops,
            "ratio": loops / compiled,
        },
        {
            "benchmark": "kernels",
            "variant": "plant, 8 flights",
            "size": horizon,
            "fast_s": compiled_plant,
            "reference_s": loops_plant,
            "ratio": loops_plant / compiled_plant,
        },
    ]


def bench_refine_gradient(horizons, count: int, dense_max: int, repeats: int) -> list[dict]:
    rows = []
    for T in horizons:
        model, theta, theta_emp, sc, cost = _quadrotor_problem(T, count)
        args = (model, theta, theta_emp, sc, cost)
        fast = _median_time(lambda args=args: spc_surrogate(*args), repeats)
        row = {"benchmark": "refine_gradient", "size": T, "fast_s": fast, "reference_s": np.nan, "ratio": np.nan}
        if T <= dense_max:
            row["reference_s"] = _median_time(lambda args=args: dense_reference_gradient(*args), max(1, repeats // 2))
            row["ratio"] = row["reference_s"] / fast
        rows.append(row)
    return rows


def bench_scenario_objective(counts, horizon: int, repeats: int) -> list[dict]:
    rows = []
    for N in counts:
        model, theta, _, sc, cost = _quadrotor_problem(horizon, N)
        A, B = model.matrices(theta)
        U = 0.01 * np.random.default_rng(1).normal(size=(N, horizon, 3))
        args = (A, B, U, sc, cost)
        fast = _median_time(lambda args=args: scenario_objective(*args), repeats)
        brute = _median_time(lambda args=args: scenario_objective_bruteforce(*args), max(1, repeats // 2))
        rows.append(
            {"benchmark": "scenario_objective", "size": N, "fast_s": fast, "reference_s": brute, "ratio": brute / fast}
        )
    return rows


def bench_mpc_step(config_path: Path, repeats: int) -> list[dict]:
    """A 1200-step quadrotor closed loop three ways: a new Clarabel solver per step, one solver with
    ``update``, and the exact fast path (Clarabel only when a bound binds)."""
    from spc_cli.config import load_config
    from spc_cli.mpc import UNCONSTRAINED, LinearMPC
    from spc_cli.systems import build_task

    task = build_task(load_config(config_path))
    theta = task.theta_nominal
    A, B = task.model.matrices(theta)
    N, T = task.mpc_horizon, task.horizon
    x0 = task.r[0] + 0.05

    def fly(kind: str):
        persistent = LinearMPC(A, B, task.cost, N, with_bounds=True, fast_path=(kind == "fast path"))
        solve_time, qp_steps = [0.0], [0]

        def policy(t, X):
            mpc = LinearMPC(A, B, task.cost, N, with_bounds=True) if kind == "new solver per step" else persistent
            lo, hi = task.u_lower - task.u_ff[t : t + N], task.u_upper - task.u_ff[t : t + N]
            sol = mpc.solve(X[0] - task.r[t], None, lo, hi)
            solve_time[0] += sol.solver_wall_s
            qp_steps[0] += sol.status != UNCONSTRAINED
            return np.clip(task.u_ff[t] + sol.U[:1], task.u_lower, task.u_upper)

        X, U = task.plant.simulate(x0[None], policy, T)
        return U[0], solve_time[0], qp_steps[0]

    # the plant alone (feedforward only): every variant pays this
    plant_s = _median_time(lambda: task.plant.simulate(x0[None], lambda t, X: task.u_ff[t][None], T), repeats)
    rows, inputs = [], {}
    for kind in ("new solver per step", "clarabel update", "fast path"):
        times, result = [], None
        for _ in range(repeats):
            t0 = time.perf_counter()
            result = fly(kind)
            times.append(time.perf_counter() - t0)
        total = float(np.median(times))
        U, solver_s, qp_steps = result
        inputs[kind] = U
        rows.append(
            {
                "benchmark": "mpc_step",
                "variant": kind,
                "size": T,
                "fast_s": total / T,
                "closed_loop_s": total,
                "clarabel_share": solver_s / total,
                "python_overhead_share": 1 - solver_s / total,
                "overhead_excluding_plant_share": (total - solver_s - plant_s) / (total - plant_s),
                "plant_s": plant_s,
                "qp_step_share": qp_steps / T,
            }
        )
    ref = inputs["clarabel update"]
    for row in rows:
        row["max_du_vs_update"] = float(np.abs(inputs[row["variant"]] - ref).max())
    base = rows[1]["fast_s"]
    for row in rows:
        row["ratio"] = row["fast_s"] / base  # time per step relative to "clarabel update"
    return rows


def _quadrotor_qp_states(config_path: Path, count: int):
    """The bounded-QP benchmarks' problems: the task, its nominal (A, B), horizon N, the input bounds about the
    feedforward, and ``count`` seeded error states of 1–2 m (most leave the bounds)."""
    from spc_cli.config import load_config
    from spc_cli.systems import build_task

    task = build_task(load_config(config_path))
    A, B = task.model.matrices(task.theta_nominal)
    N = task.mpc_horizon
    lo, hi = task.u_lower - task.u_ff[:N], task.u_upper - task.u_ff[:N]
    errors = np.random.default_rng(0).normal(size=(count, 8)) * np.array([1.5, 1.5, 1.5, 0.5, 0.5, 0.5, 0.1, 0.1])
    return task, A, B, N, lo, hi, errors


def bench_bounded_qp(config_path: Path, count: int, repeats: int) -> list[dict]:
    """QPs whose bounds bind (quadrotor, horizon 50, errors of 1–2 m): Clarabel against the opt-in
    exact active-set step (``evaluate.closed_loop.exact_active_set``), cold-started from the bounds
    the unconstrained plan violates (a closed loop warm-starts it from the previous step)."""
    from spc_cli.mpc import ACTIVE_SET, LinearMPC

    task, A, B, N, lo, hi, errors = _quadrotor_qp_states(config_path, count)
    clarabel_mpc = LinearMPC(A, B, task.cost, N, with_bounds=True)
    exact_mpc = LinearMPC(A, B, task.cost, N, with_bounds=True, fast_path=True, active_set=True)
    exact = [exact_mpc.solve(e, None, lo, hi) for e in errors]
    binding = [i for i, sol in enumerate(exact) if sol.status == ACTIVE_SET]
    H, gain_x0 = exact_mpc._fast.H, exact_mpc._fast.gain_x0
    du, not_higher = 0.0, 0
    for i in binding:
        theirs = clarabel_mpc.solve(errors[i], None, lo, hi).U.ravel()
        ours = exact[i].U.ravel()
        g = -H @ (gain_x0 @ errors[i])  # the QP's linear term: the unconstrained plan is −H⁻¹g
        cost = [0.5 * u @ H @ u + g @ u for u in (ours, theirs)]
        du = max(du, float(np.abs(ours - theirs).max()))
        not_higher += cost[0] <= cost[1] + 1e-12 * abs(cost[1])
    per_qp = {}
    for name, mpc in (("clarabel update", clarabel_mpc), ("exact active set", exact_mpc)):
        total = _median_time(lambda mpc=mpc: [mpc.solve(errors[i], None, lo, hi) for i in binding], repeats)
        per_qp[name] = total / len(binding)
    return [
        {
            "benchmark": "bounded_qp",
            "variant": name,
            "size": len(binding),
            "fast_s": t,
            "ratio": per_qp["clarabel update"] / t,
            "max_du_vs_update": du if name != "clarabel update" else 0.0,
            "exact_cost_not_higher_share": not_higher / len(binding),
        }
        for name, t in per_qp.items()
    ]


def bench_box_qp_loop(config_path: Path, count: int, repeats: int) -> list[dict]:
    """The box-QP active-set method itself, compiled against its NumPy loop, on the QPs of
    :func:`bench_bounded_qp` whose bounds bind (quadrotor, d = N·m = 150), each from the bounds the unconstrained
    plan violates."""
    from spc_cli.box_qp import ACTIVE_SET_ITERATIONS, box_qp_active_set
    from spc_cli.lq import dense_lq_matrices

    from .reference_implementations import numpy_box_qp_active_set

    task, A, B, N, lo, hi, errors = _quadrotor_qp_states(config_path, count)
    lo = np.ravel(np.broadcast_to(lo, (N, B.shape[1])))
    hi = np.ravel(np.broadcast_to(hi, (N, B.shape[1])))
    H, Gx, Phi, _Ew, Qbar = dense_lq_matrices(A, B, task.cost, N)
    problems = []
    for e in errors:
        g = 2.0 * Gx.T @ (Qbar @ (Phi @ e))
        u = -np.linalg.solve(H, g)
        if np.any(u < lo) or np.any(u > hi):
            problems.append((g, u < lo, u > hi))
    compiled = [box_qp_active_set(H, g, lo, hi, a, b, ACTIVE_SET_ITERATIONS) for g, a, b in problems]
    loop = [numpy_box_qp_active_set(H, g, lo, hi, a, b, ACTIVE_SET_ITERATIONS) for g, a, b in problems]
    settled = [(c, r) for c, r in zip(compiled, loop, strict=True) if c is not None and r is not None]
    du = max((float(np.abs(c[0] - r[0]).max()) for c, r in settled), default=0.0)
    same_sets = sum(bool(np.array_equal(c[1], r[1]) and np.array_equal(c[2], r[2])) for c, r in settled)
    times = {
        "compiled (Cholesky)": _median_time(
            lambda: [box_qp_active_set(H, g, lo, hi, a, b, ACTIVE_SET_ITERATIONS) for g, a, b in problems], repeats
        )
        / max(len(problems), 1),
        "NumPy loop (LU)": _median_time(
            lambda: [numpy_box_qp_active_set(H, g, lo, hi, a, b, ACTIVE_SET_ITERATIONS) for g, a, b in problems],
            repeats,
        )
        / max(len(problems), 1),
    }
    return [
        {
            "benchmark": "box_qp_loop",
            "variant": name,
            "size": len(problems),
            "fast_s": t,
            "ratio": times["NumPy loop (LU)"] / t,
            "max_du_vs_update": du,
            "same_active_set_share": same_sets / max(len(settled), 1),
        }
        for name, t in times.items()
    ]


def stage_times(data_root: Path) -> list[dict]:
    """Wall time per stage from the manifests of the last `make reproduce` (sum over seeds and methods)."""
    rows = []
    for manifest in sorted(data_root.glob("*/seed-*/**/manifest.json")):
        d = json.loads(manifest.read_text())
        experiment = manifest.relative_to(data_root).parts[0]
        rows.append(
            {
                "experiment": experiment,
                "stage": d["stage"],
                "wall_time_s": d["wall_time_s"],
                "code": d["code_hash"][:12],
            }
        )
    if not rows:
        return []
    grouped = pd.DataFrame(rows).groupby(["experiment", "stage"], sort=False)
    frame = grouped["wall_time_s"].sum().reset_index()
    frame["code"] = grouped["code"].agg(lambda codes: ",".join(sorted(set(codes)))).to_numpy()
    return frame.to_dict("records")


def refine_rule_costs(data_root: Path) -> pd.DataFrame:
    """Per experiment and refine method: the converged rule beside @lipschitz, from the last run's manifests.

    Columns: experiment, method, rule, iterations, evaluations (objective evaluations, including the L̂_∇
    probe and line-search trials), wall_time_s (the method's own), seeds; medians over seeds except the
    time, which is summed.
    """
    rows = []
    for manifest in sorted(data_root.glob("*/seed-*/refine/*/manifest.json")):
        d = json.loads(manifest.read_text())
        diag = d.get("diagnostics") or {}
        method = d.get("method", manifest.parent.name)
        if method == "iter-ls" or "evaluations" not in diag:
            continue
        rows.append(
            {
                "experiment": manifest.relative_to(data_root).parts[0],
                "method": method.removesuffix("@lipschitz"),
                "reading": "@lipschitz" if method.endswith("@lipschitz") else "converged",
                "rule": diag.get("rule"),
                "iterations": diag.get("iterations"),
                "evaluations": diag.get("evaluations"),
                "wall_time_s": d["wall_time_s"],
            }
        )
    if not rows:
        return pd.DataFrame()
    frame = pd.DataFrame(rows)
    keys = ["experiment", "method", "reading", "rule"]
    out = frame.groupby(keys, sort=False).agg(
        iterations=("iterations", "median"),
        evaluations=("evaluations", "median"),
        wall_time_s=("wall_time_s", "sum"),
        seeds=("wall_time_s", "size"),
    )
    return out.reset_index()


def candidate_costs(data_root: Path) -> pd.DataFrame:
    """Per experiment: each candidate beyond the paper's refine time and flights beside DiffCtrl's and TPC's.

    Columns: experiment, method, wall_time_s (summed over seeds), per_seed_s, vs_diffctrl (its time over
    DiffCtrl's, the same loss without a constraint or flights), flights (median over seeds).
    """
    from spc_cli.methods import METHODS, base_method

    rows = []
    for manifest in sorted(data_root.glob("*/seed-*/refine/*/manifest.json")):
        d = json.loads(manifest.read_text())
        method = d.get("method", manifest.parent.name)
        if method != "diffctrl" and not METHODS[base_method(method)].candidate:
            continue
        diag = d.get("diagnostics") or {}
        rows.append(
            {
                "experiment": manifest.relative_to(data_root).parts[0],
                "method": method,
                "wall_time_s": d["wall_time_s"],
                "flights": diag.get("n_plant_flights", np.nan),
            }
        )
    if not rows:
        return pd.DataFrame()
    frame = pd.DataFrame(rows).groupby(["experiment", "method"], sort=False)
    out = frame.agg(wall_time_s=("wall_time_s", "sum"), seeds=("wall_time_s", "size"), flights=("flights", "median"))
    out = out.reset_index()
    out["per_seed_s"] = out.wall_time_s / out.seeds
    diffctrl = out[out.method == "diffctrl"].set_index("experiment").per_seed_s
    out["vs_diffctrl"] = out.per_seed_s / out.experiment.map(diffctrl)
    return out


def _candidate_section(costs: pd.DataFrame) -> list[str]:
    """What each candidate beyond the paper costs in refine (from the manifests of `make reproduce`)."""
    if not len(costs):
        return []
    md = [
        "## Candidates beyond the paper: refine cost (from the manifests of `make reproduce`)",
        "",
        "Refine wall time per seed (median flights); the ratio is to DiffCtrl's time on the same experiment, whose "
        "loss PC-DiffCtrl and DiffCtrl (plant rollouts) optimize with a constraint or with flights of their own.",
        "",
        "| experiment | method | time per seed (s) | × DiffCtrl's | plant flights |",
        "|---|---|---|---|---|",
    ]
    for r in costs.itertuples():
        flights = "" if not np.isfinite(r.flights) else f"{r.flights:.0f}"
        md.append(f"| {r.experiment} | {r.method} | {r.per_seed_s:.2f} | {r.vs_diffctrl:.2g} | {flights} |")
    return [*md, ""]


LINEAR_LAG_CONFIG = Path("configs/linear-lag.yaml")
#: the sweep benchmark's config (tiny: the stages' cost, not the methods', is what sharing saves)
SMOKE_CONFIG = Path("configs/smoke.yaml")
#: the Gymnasium section's system (Pendulum-v1; its plant-step rows replace the environment)
GYM_SMOKE_CONFIG = Path("configs/smoke-gym.yaml")
#: max_evaluations of each step-rule run (the same for both rules). Linear-lag: above what every run that stops by
#: its own test needs (about 2100 at most); the runs past it are Armijo's on DiffCtrl and the ceiling, which 5000
#: iterations do not stop either (the ceiling's would cost a minute). Quadrotor (30-45 ms an evaluation): 500,
#: 1.25-3x what L-BFGS-B needs there; Armijo stops on none of them within 5000 iterations (5 minutes a method).
STEP_RULE_EVALUATIONS = {"linear": 2500, "quadrotor": 500, "quick": 500}
#: the refine methods with a step rule that one optimize() call runs (the on-policy ones, u-spc-onpolicy, r-spc,
#: rollout-diffctrl, and the constrained pc-diffctrl, need the stage's round logic between calls: not here)
STEP_RULE_METHODS = ("f-spc", "u-spc", "plan-only", "cw-reg", "diffctrl", "ceiling")
#: the methods of the rounding-probe benchmark: one of each kind of run the probe reruns (a fixed objective, θ_emp
#: updates, a learned weight, on-policy rounds)
PROBE_METHODS = ["f-spc", "u-spc", "cw-reg", "diffctrl", "r-spc"]
#: the quadrotor's methods in this comparison (its objectives are some 40× dearer than the linear ones)
QUADROTOR_STEP_RULE_METHODS = ("plan-only", "cw-reg", "diffctrl")
#: both rules stop here by their own tests, not by this cap (generous: Armijo may well run into it)
STEP_RULE_MAX_ITERATIONS = 5000
#: one objective evaluation slower than this (s): the method is not run here (said in the report)
STEP_RULE_EVALUATION_LIMIT_S = 0.1
_BUDGET_STOPS = ("iteration-limit", "evaluation-limit")
_RULES = (("lbfgs", "L-BFGS-B"), ("armijo", "Armijo"))


def bench_step_rules(
    config_path: Path,
    methods,
    max_evaluations: int,
    repeats: int,
    seed: int = 0,
    max_iterations: int = STEP_RULE_MAX_ITERATIONS,
    evaluation_limit_s: float = STEP_RULE_EVALUATION_LIMIT_S,
    log=print,
) -> list[dict]:
    """Each method's refine objective minimized by L-BFGS-B and by projected Armijo from the same start.

    The upstream stages (collect, identify, build-scenarios) run for ``seed`` into a temporary folder; each
    method's objective, start, box and settings are the refine stage's own (``_setup``, ``optimizer_settings``),
    with only the rule, ``max_iterations`` and ``max_evaluations`` (the same for both rules) replaced. One row
    per method and rule: stop reason and detail, iterations, evaluations, wall time (the median of ``repeats``
    runs when a run takes under a second, else one: the runs are deterministic), the final objective, one
    objective evaluation's time, and the ratios Armijo/L-BFGS-B of evaluations and of wall time. A method whose
    one evaluation takes more than ``evaluation_limit_s`` gets a row with ``skipped`` saying so.
    """
    import tempfile
    from dataclasses import replace

    from spc_cli import api
    from spc_cli.config import load_config
    from spc_cli.errors import NumericalError
    from spc_cli.methods import unit_of
    from spc_cli.methods.step_rule import optimizer_settings
    from spc_cli.optim import optimize
    from spc_cli.stages.common import RunContext
    from spc_cli.stages.refine import method_inputs

    cfg = load_config(config_path)
    rows: list[dict] = []
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    with tempfile.TemporaryDirectory(prefix="spc-bench-") as tmp:
        workdir = Path(tmp)
        t0 = time.perf_counter()
        for stage in ("collect", "identify", "build-scenarios"):
            api.run_stage(stage, config_path, seed=seed, workdir=workdir)
        upstream_s = time.perf_counter() - t0
        ctx = RunContext.create(cfg, Path(config_path), seed, workdir, quiet=True)
        shared = None
        for method in methods:
            base = {"benchmark": "step_rules", "experiment": cfg.experiment, "method": method, "seed": seed}
            base.update(max_iterations=max_iterations, max_evaluations=max_evaluations, upstream_s=upstream_s)
            base["load_average"] = load
            t_setup = time.perf_counter()
            inputs = shared = method_inputs(ctx, method, like=shared)
            setup = unit_of(method).build(inputs)
            emp0 = inputs.theta_emp0 if setup.start.size == inputs.theta0.size else setup.start
            evaluation_s = _median_time(lambda s=setup, e=emp0: s.objective(s.start, e), 3)
            base.update(parameters=int(setup.start.size), evaluation_s=evaluation_s)
            base["setup_s"] = time.perf_counter() - t_setup
            if evaluation_s > evaluation_limit_s:
                why = f"one objective evaluation takes {evaluation_s:.2g} s (> {evaluation_limit_s:g} s)"
                log(f"bench: step rules, {cfg.experiment} {method}: skipped, {why}")
                rows.append({**base, "skipped": why})
                continue
            settings = optimizer_settings(inputs, setup)
            pair = []
            for rule, _ in _RULES:
                s = replace(settings, rule=rule, max_iterations=max_iterations, max_evaluations=max_evaluations)

                def run(s=s, setup=setup, emp0=emp0):
                    return optimize(
                        setup.objective,
                        setup.start,
                        emp0,
                        setup.box,
                        s,
                        ctx.rng("bench"),
                        update_theta_emp=setup.update_theta_emp,
                    )

                times, res, failed = [], None, None
                while len(times) < (repeats if not times or times[0] < 1.0 else 1):
                    t_run = time.perf_counter()
                    try:
                        res = run()
                    except NumericalError as exc:  # RefineDiverged included: the objective went non-finite
                        failed = str(exc)
                    times.append(time.perf_counter() - t_run)
                    if failed is not None:
                        break
                row = {**base, "rule": rule, "wall_s": float(np.median(times)), "spent_s": float(np.sum(times))}
                if failed is not None or res is None:
                    row.update(stop_reason="diverged", stop_detail=failed or "", iterations=np.nan)
                    row.update(evaluations=np.nan, final_objective=np.nan)
                else:
                    row.update(stop_reason=res.stop_reason, stop_detail=res.stop_detail, iterations=res.steps)
                    row.update(evaluations=res.evaluations, final_objective=float(res.trace["loss"][-1]))
                log(
                    f"bench: step rules, {cfg.experiment} {method} {rule}: {row['stop_reason']} after "
                    f"{row['iterations']} iterations, {row['evaluations']} evaluations, {row['wall_s']:.2f} s"
                )
                pair.append(row)
            lbfgs, armijo = pair
            for row in pair:
                row["evaluations_ratio"] = armijo["evaluations"] / lbfgs["evaluations"]
                row["time_ratio"] = armijo["wall_s"] / lbfgs["wall_s"]
            rows += pair
    return rows


def skipped_step_rules(config_path: Path, methods, why: str) -> list[dict]:
    """Rows saying that ``methods`` of ``config_path`` were not run in the step-rule comparison, and why."""
    from spc_cli.config import load_config

    experiment = load_config(config_path).experiment
    return [{"benchmark": "step_rules", "experiment": experiment, "method": m, "skipped": why} for m in methods]


def _ratio_text(ratio: float, armijo_stop: str, lbfgs_stop: str) -> str:
    """A ratio Armijo/L-BFGS-B, ``≥`` when only Armijo was cut off by the budget, ``≤`` when only L-BFGS-B was."""
    if not np.isfinite(ratio):
        return ""
    cut_a, cut_l = armijo_stop in _BUDGET_STOPS, lbfgs_stop in _BUDGET_STOPS
    return ("≥ " if cut_a and not cut_l else "≤ " if cut_l and not cut_a else "") + f"{ratio:.2g}×"


def _fewer_text(what: str, ratio_cell: str, ratio: float) -> str:
    """'k× fewer evaluations' or 'k× more' from the ratio Armijo/L-BFGS-B and its formatted cell."""
    bound = ratio_cell[:2] if ratio_cell[:1] in "≥≤" else ""
    if not bound and 0.95 <= ratio <= 1.05:
        return "about as many evaluations" if what == "evaluations" else "about the same time"
    if ratio >= 1:
        return f"{bound}{ratio:.2g}× {'fewer' if what == 'evaluations' else 'less'} {what}"
    bound = {"≥ ": "≤ ", "≤ ": "≥ "}.get(bound, "")  # 1/ratio flips the bound
    return f"{bound}{1 / ratio:.2g}× more {what}"


STEP_RULE_COLUMNS = (
    "experiment",
    "method",
    "one evaluation (ms)",
    "L-BFGS-B: stop",
    "iterations",
    "evaluations",
    "time (s)",
    "final objective",
    "Armijo: stop",
    "iterations",
    "evaluations",
    "time (s)",
    "final objective",
    "evaluations Armijo/L-BFGS-B",
    "time Armijo/L-BFGS-B",
)


def _step_rule_section(frame: pd.DataFrame) -> list[str]:
    """The markdown of "L-BFGS-B beside Armijo" (empty when the frame has no step-rule rows)."""
    if "benchmark" not in frame or not (frame.benchmark == "step_rules").any():
        return []
    rows = frame[frame.benchmark == "step_rules"]
    md = [
        "## Refine: L-BFGS-B beside Armijo, one seed, from the refine stage's setup",
        "",
        "Each method's refine objective, start, box and settings as the refine stage builds them (seed "
        f"{_first(rows, 'seed', 0):.0f}, upstream stages run into a temporary folder), minimized once by "
        "L-BFGS-B (`rule: lbfgs`, the default) and once by projected Armijo (`rule: armijo`); only the rule and "
        "the budget differ, and the budget is the same for both: max_iterations "
        f"{_first(rows, 'max_iterations', STEP_RULE_MAX_ITERATIONS):.0f} and max_evaluations as given per "
        "experiment below, so a rule's own stopping test ends a run unless the stop reads iteration-limit or "
        "evaluation-limit. A ratio marked ≥ is a lower bound (Armijo was cut off by the budget, L-BFGS-B was "
        "not). Evaluations count every objective call (line-search trials included); the time is the "
        "optimizer's wall time, the median of the repeated runs for runs under 1 s. Only the methods one "
        "`optimize` call runs: u-spc-onpolicy, r-spc, rollout-diffctrl (flights between rounds) and pc-diffctrl "
        "(augmented-Lagrangian rounds) need the stage's round logic and are not here. U-SPC's objective changes "
        "at every θ_emp update (every τ of the rule's own iterations; under L-BFGS-B each update also empties the "
        "quasi-Newton memory), so its two final objectives are of different objectives.",
        "",
        "| " + " | ".join(STEP_RULE_COLUMNS) + " |",
        "|" + "---|" * len(STEP_RULE_COLUMNS),
    ]
    sentences, skipped, budgets = [], [], {}
    for (experiment, method), group in rows.groupby(["experiment", "method"], sort=False):
        first = group.iloc[0]
        if isinstance(first.get("skipped"), str):
            skipped.append(f"{experiment} {method}: {first.skipped}")
            continue
        budgets[experiment] = int(first.max_evaluations)
        by_rule = {r.rule: r for r in group.itertuples()}
        lb, ar = by_rule["lbfgs"], by_rule["armijo"]
        ev_cell = _ratio_text(ar.evaluations_ratio, ar.stop_reason, lb.stop_reason)
        t_cell = _ratio_text(ar.time_ratio, ar.stop_reason, lb.stop_reason)
        cells = [experiment, method, f"{1e3 * first.evaluation_s:.3g}"]
        for r in (lb, ar):
            cells += [r.stop_reason, _int_text(r.iterations), _int_text(r.evaluations), f"{r.wall_s:.3g}"]
            cells.append(f"{r.final_objective:.6g}")
        md.append("| " + " | ".join([*cells, ev_cell, t_cell]) + " |")
        if np.isfinite(ar.evaluations_ratio) and lb.stop_reason in _BUDGET_STOPS and ar.stop_reason in _BUDGET_STOPS:
            sentences.append(
                f"{method} ({experiment}): neither rule stopped by its own test within the budget (L-BFGS-B "
                f"{lb.stop_reason} after {lb.evaluations:.0f} evaluations, Armijo {ar.stop_reason} after "
                f"{ar.evaluations:.0f}); in it L-BFGS-B took {_fewer_text('time', t_cell, ar.time_ratio)} and its "
                f"final objective is {_relative_text(lb.final_objective, ar.final_objective)}."
            )
        elif np.isfinite(ar.evaluations_ratio):
            fewer = _fewer_text("evaluations", ev_cell, ar.evaluations_ratio)
            sentences.append(
                f"{method} ({experiment}): L-BFGS-B ({lb.stop_reason}) needs "
                f"{fewer} {'as' if fewer.startswith('about') else 'than'} Armijo ({ar.stop_reason}) and "
                f"{_fewer_text('time', t_cell, ar.time_ratio)}; final objective "
                f"{_relative_text(lb.final_objective, ar.final_objective)}."
            )
    md.append("")
    if budgets:
        load = (
            rows.dropna(subset=["load_average"]).groupby("experiment").load_average.first()
            if "load_average" in rows
            else []
        )
        md += [
            "max_evaluations per run: "
            + ", ".join(f"{e} {b}" for e, b in budgets.items())
            + ". One-minute load average when each experiment's runs began: "
            + (", ".join(f"{e} {v:.1f}" for e, v in load.items()) if len(load) else "unknown")
            + f" (on {os.cpu_count()} cores; a load above it slows the wall times, less so their ratios).",
            "",
        ]
    md += [f"- {s}" for s in sentences]
    if sentences:
        md.append("")
    if "stop_reason" in rows and (rows.stop_reason == "unbounded").any():
        which = ", ".join(
            dict.fromkeys(f"{r.method} ({r.experiment})" for r in rows[rows.stop_reason == "unbounded"].itertuples())
        )
        md += [
            f"Unbounded ({which}): the objective fell below −M·|f(θ⁰)|, it has no minimum in Θ; the ratios are then "
            "of the cost of reaching that threshold, and each final objective is where its run crossed it.",
            "",
        ]
    counted = rows.dropna(subset=["evaluations_ratio"]) if "evaluations_ratio" in rows else rows.iloc[:0]
    own = counted[~counted.stop_reason.isin(_BUDGET_STOPS)].groupby(["experiment", "method"]).size() == 2
    if len(counted):
        pairs = counted[counted.rule == "armijo"]
        both = pairs.set_index(["experiment", "method"]).loc[own[own].index] if own.any() else pairs.iloc[:0]
        md.append(
            f"Over the {len(pairs)} methods run, the ratio Armijo/L-BFGS-B of evaluations has median "
            f"{pairs.evaluations_ratio.median():.2g}× (range {pairs.evaluations_ratio.min():.2g}–"
            f"{pairs.evaluations_ratio.max():.2g}×), of wall time median {pairs.time_ratio.median():.2g}×; "
            + (
                f"over the {len(both)} where both rules stopped by their own tests, "
                f"{both.evaluations_ratio.median():.2g}× and {both.time_ratio.median():.2g}×."
                if len(both)
                else "in none of them did both rules stop by their own tests."
            )
        )
        md.append("")
    for s in skipped:
        md.append(f"Skipped: {s}.")
    if skipped:
        md.append("")
    if "spent_s" in rows and rows.spent_s.notna().any():
        upstream = rows.dropna(subset=["upstream_s"]).groupby("experiment").upstream_s.first().sum()
        setup = rows.dropna(subset=["setup_s"]).groupby(["experiment", "method"]).setup_s.first().sum()
        spent = rows.spent_s.sum()
        md += [
            f"Cost of this section in `make bench`: {upstream + setup + spent:.0f} s ({spent:.0f} s in the optimizer "
            f"runs, {upstream:.0f} s in the upstream stages, {setup:.0f} s in the setups and evaluation timings).",
            "",
        ]
    return md


def _first(rows: pd.DataFrame, column: str, default):
    values = rows[column].dropna() if column in rows else []
    return values.iloc[0] if len(values) else default


def _int_text(value) -> str:
    return "" if not np.isfinite(value) else f"{value:.0f}"


def _relative_text(lbfgs: float, armijo: float) -> str:
    """How L-BFGS-B's final objective compares with Armijo's, relative to the larger magnitude."""
    if not (np.isfinite(lbfgs) and np.isfinite(armijo)):
        return "not comparable (a run diverged)"
    gap = (armijo - lbfgs) / max(abs(armijo), abs(lbfgs), 1e-300)
    if abs(gap) < 1e-6:
        return "the same to 1e-6"
    return f"{abs(gap):.1e} (relative) {'lower' if gap > 0 else 'higher'} than Armijo's"


def machine() -> dict:
    blas = sorted({f"{i.get('internal_api')} ({i.get('num_threads')} threads by default)" for i in threadpool_info()})
    return {
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "blas": ", ".join(blas) or "unknown",
        "platform": platform.platform(),
    }


def measure(
    config_path: Path, quick: bool, repeats: int, log=print, linear_config: Path = LINEAR_LAG_CONFIG
) -> pd.DataFrame:
    """Every benchmark's rows (one BLAS thread, as in the stages)."""
    horizons = [50, 100, 200] if quick else [50, 100, 200, 400, 800, 1200]
    counts = [10, 20, 40] if quick else [10, 20, 40, 80, 160]
    rows = []
    # pinned as in the refine stage: many small solves, one BLAS thread (oversubscription on 2 cores)
    with threadpool_limits(limits=1):
        log("bench: refine gradient (Riccati/adjoint vs dense H_UU)")
        rows += bench_refine_gradient(horizons, 40, dense_max=1200, repeats=repeats)
        log("bench: scenario objective (W̄ decomposition vs brute force)")
        rows += bench_scenario_objective(counts, 100, repeats)
        log("bench: closed-loop MPC step (1200 steps)")
        rows += bench_mpc_step(config_path, max(1, repeats // 2))
        log("bench: QPs with binding bounds (Clarabel vs the exact active-set step)")
        rows += bench_bounded_qp(config_path, 20 if quick else 100, max(1, repeats // 2))
        log("bench: the box-QP active-set method, compiled vs its NumPy loop")
        rows += bench_box_qp_loop(config_path, 20 if quick else 100, repeats)
        log("bench: compiled kernels vs the NumPy loops they replaced")
        rows += bench_kernels(config_path, horizons[-1], 40, repeats)
        log("bench: the rounding probe beside the run against after it (linear-lag)")
        rows += bench_probe_beside(linear_config, PROBE_METHODS, log)
        log("bench: refine step rules, L-BFGS-B beside Armijo (linear-lag)")
        budget = STEP_RULE_EVALUATIONS["quick" if quick else "linear"]
        rows += bench_step_rules(linear_config, STEP_RULE_METHODS, budget, repeats, log=log)
        if quick:
            rows += skipped_step_rules(config_path, QUADROTOR_STEP_RULE_METHODS, "not run with --quick")
        else:
            log("bench: refine step rules, L-BFGS-B beside Armijo (quadrotor)")
            budget = STEP_RULE_EVALUATIONS["quadrotor"]
            rows += bench_step_rules(config_path, QUADROTOR_STEP_RULE_METHODS, budget, repeats, log=log)
    return pd.DataFrame(rows)


def measure_gym(quick: bool, repeats: int, log=print) -> list[dict]:
    """The Gymnasium section's rows (:mod:`tests.support.bench_gym`; none without the optional extra gym)."""
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        log("bench: no Gymnasium section (the optional extra gym is not installed)")
        return []
    with threadpool_limits(limits=1):
        log("bench: Gymnasium plant steps (the kind's batch vs SyncVectorEnv)")
        rows = bench_gym_plant_steps(GYM_SMOKE_CONFIG, 20 if quick else 100, 20 if quick else 50, repeats)
        # 400 deployment scenarios, as the issue measured: each V is 400 × 20 steps of the environment
        rows += bench_trace_cadence(GYM_SMOKE_CONFIG, 10, ["evaluate.n_deploy=400"], log)
    return rows


def bench_sweep_sharing(config_path: Path, log=print) -> list[dict]:
    """A sweep over refine.tau (3 values × 2 seeds) on a local cluster of 2 processes, as it runs (the tasks of a
    seed copy the stages they share) and with --force (every task computes every stage, as before stages were
    shared): wall time, and how many times collect ran (its manifests without ``reused_from``)."""
    import json
    import subprocess
    import sys
    import tempfile
    import time

    rows = []
    for variant, extra in (("shared stages", []), ("every stage per task (--force)", ["--force"])):
        with tempfile.TemporaryDirectory() as root:
            command = [sys.executable, "-m", "spc_cli", "sweep", "--config", str(config_path), "--seeds", "0,1"]
            command += ["--set", "refine.tau=3,4,5", "--data-root", root, "-q", *extra]
            started = time.perf_counter()
            subprocess.run(command, check=True)
            wall = time.perf_counter() - started
            made = [
                m
                for m in (json.loads(p.read_text()) for p in Path(root).rglob("collect/manifest.json"))
                if "reused_from" not in m
            ]
            rows.append({"benchmark": "sweep_sharing", "variant": variant, "fast_s": wall, "collect_runs": len(made)})
            log(f"bench: sweep ({variant}): {wall:.1f} s, collect ran {len(made)} times")
    return rows


def _sweep_section(rows: list[dict]) -> list[str]:
    """The sweep benchmark's table."""
    return [
        "## A sweep over refine.tau (3 values × 2 seeds): stages shared, and every stage per task",
        "",
        "| sweep | wall time (s) | collect runs |",
        "|---|---|---|",
        *[f"| {r['variant']} | {r['fast_s']:.1f} | {r['collect_runs']} |" for r in rows],
        "",
    ]


def run_benchmarks(
    out: Path,
    config_path: Path,
    data_root: Path,
    quick: bool = False,
    log=print,
    linear_config: Path = LINEAR_LAG_CONFIG,
) -> Path:
    """Run every benchmark and write ``bench.csv`` and ``bench.md`` into ``out``."""
    from spc_cli.artifacts import atomic_write_bytes

    repeats = 2 if quick else 5
    frame = measure(config_path, quick, repeats, log, linear_config)
    sweep = bench_sweep_sharing(SMOKE_CONFIG, log)
    frame = pd.concat([frame, pd.DataFrame(sweep), pd.DataFrame(measure_gym(quick, repeats, log))], ignore_index=True)
    atomic_write_bytes(out / "bench.csv", frame.to_csv(index=False, float_format="%.6g").encode())
    md = [
        *_timing_sections(frame, machine(), repeats),
        *probe_section(frame),
        *_step_rule_section(frame),
        *_rule_section(refine_rule_costs(data_root)),
        *_candidate_section(candidate_costs(data_root)),
        *_sweep_section(sweep),
        *gym_section(frame),
        *_stage_section(stage_times(data_root), data_root),
    ]
    atomic_write_bytes(out / "bench.md", ("\n".join(md) + "\n").encode())
    return out / "bench.md"


def _box_qp_loop_section(loop: pd.DataFrame) -> list[str]:
    """The box-QP active-set method, compiled against its NumPy loop (empty where it was not run)."""
    if loop.empty:
        return []
    return [
        f"## The box-QP active-set method: compiled against its NumPy loop, {int(loop['size'].iloc[0])} binding "
        "QPs of d = 150",
        "",
        "The method behind the exact active-set step and DiffCtrl's box QPs (`spc_cli.box_qp.box_qp_active_set`) "
        "runs as one compiled loop that solves each reduced system by Cholesky (`spc_cli.kernels`); the baseline "
        "is the same method with NumPy calls and an LU solve per iteration (`tests/support/reference_implementations.py`), "
        "as before. Same starting guesses (the bounds the unconstrained plan violates); the two ended at the same "
        f"active set on {loop.same_active_set_share.iloc[0]:.0%} of the QPs, their inputs at most "
        f"{loop.max_du_vs_update.iloc[0]:.1e} apart.",
        "",
        "| implementation | time per QP (ms) | speed-up |",
        "|---|---|---|",
        *[f"| {r.variant} | {1e3 * r.fast_s:.3f} | {r.ratio:.1f}× |" for r in loop.itertuples()],
        "",
    ]


def _timing_sections(frame: pd.DataFrame, info: dict, repeats: int) -> list[str]:
    """The markdown of the side-by-side timings."""
    grad = frame[frame.benchmark == "refine_gradient"]
    scen = frame[frame.benchmark == "scenario_objective"]
    mpc = frame[frame.benchmark == "mpc_step"]
    kern = frame[frame.benchmark == "kernels"]
    bounded = frame[frame.benchmark == "bounded_qp"]
    dense = grad.dropna(subset=["ratio"])
    md = [
        "# Benchmarks",
        "",
        f"Machine: {info['cores']} cores, Python {info['python']}, NumPy {info['numpy']}, BLAS {info['blas']}; "
        f"{info['platform']}; BLAS pinned to 1 thread inside the benchmarks, as in the stages. Every figure is the median of {repeats} runs (the slow references: fewer); "
        "ratios are measured side by side in the same run. Regenerate: `make bench`.",
        "",
        "## Refine gradient: SPC surrogate ∇L̃, quadrotor model (n=8, m=3, p=16), N_tr = 40",
        "",
        "| T | Riccati/adjoint (s) | dense H_UU reference (s) | ratio |",
        "|---|---|---|---|",
        *[f"| {int(r.size)} | {r.fast_s:.4g} | {r.reference_s:.4g} | {r.ratio:.1f}× |" for r in grad.itertuples()],
        "",
        f"Log-log slope in T: adjoint {_slope(grad['size'], grad.fast_s):.2f}"
        + (f", dense {_slope(dense['size'], dense.reference_s):.2f}" if len(dense) > 1 else "")
        + ".",
        "",
        "## Scenario objective F_i for all i: W̄ decomposition vs the average over all j, T = 100",
        "",
        "| N_tr | decomposition (s) | brute force (s) | ratio |",
        "|---|---|---|---|",
        *[f"| {int(r.size)} | {r.fast_s:.4g} | {r.reference_s:.4g} | {r.ratio:.1f}× |" for r in scen.itertuples()],
        "",
        f"Log-log slope in N_tr: decomposition {_slope(scen['size'], scen.fast_s):.2f}, brute force "
        f"{_slope(scen['size'], scen.reference_s):.2f}.",
        "",
        "## Closed-loop MPC step: quadrotor, 1200 steps, horizon 50, nominal θ",
        "",
        "| variant | time per step (ms) | closed loop (s) | vs update | Clarabel's share | Python overhead | "
        "overhead without the plant | steps needing the QP | max |Δu| vs update |",
        "|---|---|---|---|---|---|---|---|---|",
        *[
            f"| {r.variant} | {1e3 * r.fast_s:.3f} | {r.closed_loop_s:.2f} | {r.ratio:.2f}× | {r.clarabel_share:.0%} | "
            f"{r.python_overhead_share:.0%} | {r.overhead_excluding_plant_share:.0%} | {r.qp_step_share:.1%} | "
            f"{r.max_du_vs_update:.1e} |"
            for r in mpc.itertuples()
        ],
        "",
        f"The plant alone (RK4, feedforward inputs) takes {mpc.plant_s.iloc[0]:.2f} s for the 1200 steps.",
        "",
        "Clarabel's share is the wall time of its `solve()` calls (timed around them: Clarabel's own `solve_time` "
        "reads higher than the wall time around the call on this build, so it is not used). The rest is Python: "
        "building the right-hand side, `update`, reading the solution, and the RK4 plant simulation (4 sub-steps per "
        "sample), which every variant pays.",
        "",
        f"## QPs with binding bounds: quadrotor, horizon 50, {int(bounded['size'].iloc[0])} error states whose "
        "unconstrained plan leaves the bounds",
        "",
        "Clarabel (the default; tolerance 1e-9) against the opt-in exact active-set step "
        "(`evaluate.closed_loop.exact_active_set`), here cold-started; in a closed loop it starts from the previous "
        "step's active set. Its answers are the exact KKT points. Where the cost is flat in an input, Clarabel's "
        "answer, which stops at a relative duality gap of 1e-9, can lie measurably inside a bound the optimum sits "
        f"on (the largest |Δu| below); the exact point's cost was not higher on "
        f"{bounded.exact_cost_not_higher_share.iloc[0]:.0%} of these QPs. The experiment configs turn it on (their "
        "models, optimized to convergence, often sit where bounds bind); the smoke configs keep Clarabel alone.",
        "",
        "| solver | time per QP (ms) | speed-up | max |Δu| vs Clarabel |",
        "|---|---|---|---|",
        *[
            f"| {r.variant} | {1e3 * r.fast_s:.3f} | {r.ratio:.1f}× | {r.max_du_vs_update:.1e} |"
            for r in bounded.itertuples()
        ],
        "",
        *_box_qp_loop_section(frame[frame.benchmark == "box_qp_loop"]),
        f"## Compiled kernels against the NumPy loops they replaced, T = {int(kern['size'].iloc[0])}",
        "",
        "The LQ recursions (Riccati, affine solves, rollouts, costates, costs) and the quadrotor RK4 run as "
        "compiled loops (`spc_cli/kernels.py`, numba); the baseline is the same algorithm with one NumPy call per "
        "matrix product per time step, as before the speed work (`tests/support/reference_implementations.py`). Tests hold the two to rounding.",
        "",
        "| path | compiled (s) | NumPy loops (s) | ratio |",
        "|---|---|---|---|",
        *[f"| {r.variant} | {r.fast_s:.4g} | {r.reference_s:.4g} | {r.ratio:.1f}× |" for r in kern.itertuples()],
        "",
    ]
    return md


def _rule_section(rules: pd.DataFrame) -> list[str]:
    """Refine's converged rule beside the paper's step rule, from the manifests (empty without runs)."""
    md_rules: list[str] = []
    if len(rules):
        md_rules = [
            "## Refine: the converged rule beside the paper's step rule (from the manifests of `make reproduce`)",
            "",
            "Median iterations and objective evaluations per seed (evaluations include the L̂_∇ probe and every "
            "line-search trial); wall time summed over the seeds.",
            "",
            "| experiment | method | converged: rule | iterations | evaluations | time (s) | @lipschitz: iterations | "
            "evaluations | time (s) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for (experiment, method), group in rules.groupby(["experiment", "method"], sort=False):
            conv = group[group.reading == "converged"]
            lip = group[group.reading == "@lipschitz"]

            def cells(g):
                if not len(g):
                    return ["", "", ""]
                r = g.iloc[0]
                return [f"{r.iterations:.0f}", f"{r.evaluations:.0f}", f"{r.wall_time_s:.1f}"]

            rule = conv.rule.iloc[0] if len(conv) else ""
            md_rules.append(f"| {experiment} | {method} | {rule} | " + " | ".join(cells(conv) + cells(lip)) + " |")
        md_rules.append("")
    return md_rules


def _stage_section(stages: list[dict], data_root: Path) -> list[str]:
    """Wall time per stage of the last `make reproduce`, from the manifests."""
    md = ["## `make reproduce`: wall time per stage (sum over seeds and methods, from the manifests)", ""]
    if stages:
        md += ["| experiment | stage | wall time (s) |", "|---|---|---|"]
        md += [f"| {s['experiment']} | {s['stage']} | {s['wall_time_s']:.1f} |" for s in stages]
        total = sum(s["wall_time_s"] for s in stages)
        md += ["", f"Sum of stage times: {total:.0f} s (make reproduce runs two jobs at a time)."]
        per_experiment: dict[str, set[str]] = {}
        for s in stages:
            per_experiment.setdefault(s["experiment"], set()).update(s["code"].split(","))
        codes = {experiment: ",".join(sorted(hashes)) for experiment, hashes in per_experiment.items()}
        if len(set().union(*per_experiment.values())) > 1:  # not one run's manifests: say whose are whose
            by_code: dict[str, list[str]] = {}
            for experiment, code in codes.items():
                by_code.setdefault(code, []).append(experiment)
            md.append(
                "These manifests are not one run's: by the code hash each records, "
                + "; ".join(f"{', '.join(names)} by {code}" for code, names in by_code.items())
                + ". The sum mixes runs made under different loads, and the wall time below is the last full run's."
            )
        wall = data_root / "reproduce_wall_s.txt"
        if wall.exists():
            md.append(
                f"Wall time of the last `make reproduce` (all stages, skipped ones included): {wall.read_text().strip()} s."
            )
    else:
        md.append("No run directories found: run `make reproduce` first.")
    return md


def main(argv: list[str] | None = None) -> None:
    """``python -m tests.support.benchmarks``: time the hot paths; write bench.csv and bench.md."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m tests.support.benchmarks", description=main.__doc__)
    parser.add_argument("--out", type=Path, default=Path("reports/bench"), help="output folder")
    parser.add_argument("--config", type=Path, default=Path("configs/quadrotor.yaml"), help="quadrotor config")
    parser.add_argument(
        "--linear-config", type=Path, default=LINEAR_LAG_CONFIG, help="linear config of the step-rule comparison"
    )
    parser.add_argument("--data-root", type=Path, default=Path("data"), help="run directories for stage times")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    args = parser.parse_args(argv)

    def log(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    path = run_benchmarks(args.out, args.config, args.data_root, args.quick, log, args.linear_config)
    log(f"bench: wrote {path} and {path.with_name('bench.csv')}")


if __name__ == "__main__":
    main()
