"""`make bench`: side-by-side timings of the hot paths, as ratios measured in one run.

Run as ``python -m tests.benchmarks [--out reports/bench] [--quick]`` from the repository root (``make bench``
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


def bench_bounded_qp(config_path: Path, count: int, repeats: int) -> list[dict]:
    """QPs whose bounds bind (quadrotor, horizon 50, errors of 1–2 m): Clarabel against the opt-in
    exact active-set step (``evaluate.closed_loop.exact_active_set``), cold-started from the bounds
    the unconstrained plan violates (a closed loop warm-starts it from the previous step)."""
    from spc_cli.config import load_config
    from spc_cli.mpc import ACTIVE_SET, LinearMPC
    from spc_cli.systems import build_task

    task = build_task(load_config(config_path))
    A, B = task.model.matrices(task.theta_nominal)
    N = task.mpc_horizon
    lo, hi = task.u_lower - task.u_ff[:N], task.u_upper - task.u_ff[:N]
    rng = np.random.default_rng(0)
    errors = rng.normal(size=(count, 8)) * np.array([1.5, 1.5, 1.5, 0.5, 0.5, 0.5, 0.1, 0.1])
    clarabel_mpc = LinearMPC(A, B, task.cost, N, with_bounds=True)
    exact_mpc = LinearMPC(A, B, task.cost, N, with_bounds=True, fast_path=True, active_set=True)
    exact = [exact_mpc.solve(e, None, lo, hi) for e in errors]
    binding = [i for i, sol in enumerate(exact) if sol.status == ACTIVE_SET]
    H, gain_x0 = exact_mpc._H, exact_mpc._fast[0]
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


def stage_times(data_root: Path) -> list[dict]:
    """Wall time per stage from the manifests of the last `make reproduce` (sum over seeds and methods)."""
    rows = []
    for manifest in sorted(data_root.glob("*/seed-*/**/manifest.json")):
        d = json.loads(manifest.read_text())
        experiment = manifest.relative_to(data_root).parts[0]
        rows.append({"experiment": experiment, "stage": d["stage"], "wall_time_s": d["wall_time_s"]})
    if not rows:
        return []
    frame = pd.DataFrame(rows).groupby(["experiment", "stage"], sort=False)["wall_time_s"].sum().reset_index()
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


def machine() -> dict:
    blas = sorted({f"{i.get('internal_api')} ({i.get('num_threads')} threads by default)" for i in threadpool_info()})
    return {
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "blas": ", ".join(blas) or "unknown",
        "platform": platform.platform(),
    }


def measure(config_path: Path, quick: bool, repeats: int, log=print) -> pd.DataFrame:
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
        log("bench: compiled kernels vs the NumPy loops they replaced")
        rows += bench_kernels(config_path, horizons[-1], 40, repeats)
    return pd.DataFrame(rows)


def run_benchmarks(out: Path, config_path: Path, data_root: Path, quick: bool = False, log=print) -> Path:
    """Run every benchmark and write ``bench.csv`` and ``bench.md`` into ``out``."""
    from spc_cli.artifacts import atomic_write_bytes

    repeats = 2 if quick else 5
    frame = measure(config_path, quick, repeats, log)
    atomic_write_bytes(out / "bench.csv", frame.to_csv(index=False, float_format="%.6g").encode())
    md = [
        *_timing_sections(frame, machine(), repeats),
        *_rule_section(refine_rule_costs(data_root)),
        *_candidate_section(candidate_costs(data_root)),
        *_stage_section(stage_times(data_root), data_root),
    ]
    atomic_write_bytes(out / "bench.md", ("\n".join(md) + "\n").encode())
    return out / "bench.md"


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
        f"## Compiled kernels against the NumPy loops they replaced, T = {int(kern['size'].iloc[0])}",
        "",
        "The LQ recursions (Riccati, affine solves, rollouts, costates, costs) and the quadrotor RK4 run as "
        "compiled loops (`spc_cli/kernels.py`, numba); the baseline is the same algorithm with one NumPy call per "
        "matrix product per time step, as before the speed work (`tests/reference_implementations.py`). Tests hold the two to rounding.",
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
        wall = data_root / "reproduce_wall_s.txt"
        if wall.exists():
            md.append(
                f"Wall time of the last `make reproduce` (all stages, skipped ones included): {wall.read_text().strip()} s."
            )
    else:
        md.append("No run directories found: run `make reproduce` first.")
    return md


def main(argv: list[str] | None = None) -> None:
    """``python -m tests.benchmarks``: time the hot paths; write bench.csv and bench.md."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m tests.benchmarks", description=main.__doc__)
    parser.add_argument("--out", type=Path, default=Path("reports/bench"), help="output folder")
    parser.add_argument("--config", type=Path, default=Path("configs/quadrotor.yaml"), help="quadrotor config")
    parser.add_argument("--data-root", type=Path, default=Path("data"), help="run directories for stage times")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    args = parser.parse_args(argv)

    def log(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    path = run_benchmarks(args.out, args.config, args.data_root, args.quick, log)
    log(f"bench: wrote {path} and {path.with_name('bench.csv')}")


if __name__ == "__main__":
    main()
