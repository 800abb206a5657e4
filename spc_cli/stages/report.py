"""Stage report: every seed's evaluate/ and refine/ artifacts -> reports/<experiment>/.

Writes results.csv (DESIGN §3 contract), per_seed.csv, diagnostics.csv,
results.md and figures/*.png, and refreshes reports/index.md.
"""

from __future__ import annotations

import io
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .. import report as rp
from ..artifacts import atomic_write_bytes, read_manifest, read_parquet, require_artifact
from ..config import REFINE_METHODS, ExperimentConfig
from ..errors import ArtifactError
from .common import RunContext

METRICS = ["deployment_cost", "V_rel_tpc", "V_rel_oracle", "cl_cost", "rmse", "control_effort", "pred_mse"]


def _save_figure(fig, path: Path) -> None:
    buf = io.BytesIO()
    # fixed metadata keeps the PNG bytes reproducible run to run
    fig.savefig(buf, format="png", dpi=130, metadata={"Software": None})
    atomic_write_bytes(path, buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)


def _collect(cfg: ExperimentConfig, config_path: Path, seeds: list[int], data_root: Path):
    rows, diag_rows, traces = [], [], {m: [] for m in cfg.refine.methods}
    for seed in seeds:
        ctx = RunContext.create(cfg, config_path, seed, data_root / cfg.experiment / f"seed-{seed}")
        metrics = {}
        for method in cfg.evaluate.methods:
            path = ctx.metrics_path(method)
            require_artifact(path, ctx.hash, ctx.command("evaluate"))
            metrics[method] = json.loads(path.read_text())
        V_tpc = metrics.get("tpc", {}).get("deployment_cost", np.nan)
        V_orc = metrics.get("oracle", {}).get("deployment_cost", np.nan)
        for method, m in metrics.items():
            m = dict(m)
            m["V_rel_tpc"] = m["deployment_cost"] / V_tpc
            m["V_rel_oracle"] = m["deployment_cost"] / V_orc
            for metric in METRICS:
                rows.append({"seed": seed, "method": method, "metric": metric, "value": m.get(metric, np.nan)})
        scen = read_manifest(ctx.scenarios_path.parent)
        for method in cfg.refine.methods:
            tpath = ctx.trace_path(method)
            require_artifact(tpath, ctx.hash, ctx.command("refine"))
            traces[method].append(
                read_parquet(tpath, ["iter", "loss", "deployment_cost", "bias", "gm_bound", "min_gm_sq"])
            )
            d = dict(read_manifest(tpath.parent)["diagnostics"])
            d.pop("elapsed_s", None)  # wall time: in the manifest, not in a reproducible report
            diag_rows.append(
                {
                    "seed": seed,
                    "method": method,
                    "theta_emp_distance": scen["theta_emp_distance"],
                    "theta_emp_at_rounding_level": scen["theta_emp_at_rounding_level"],
                    **d,
                }
            )
    return pd.DataFrame(rows), pd.DataFrame(diag_rows), traces


def _count(flags) -> str:
    flags = [bool(f) for f in flags if f is not None and not (isinstance(f, float) and np.isnan(f))]
    return f"{sum(flags)}/{len(flags)}"


def _findings(cfg, results: pd.DataFrame, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """Plain statements computed from the numbers (no hand-written results)."""
    out = []

    def mean_of(method, metric):
        r = results[(results.method == method) & (results.metric == metric)]
        return float(r["mean"].iloc[0]) if len(r) else np.nan

    seeds = sorted(per_seed.seed.unique())
    V = per_seed[per_seed.metric == "deployment_cost"].pivot(index="seed", columns="method", values="value")
    for method in [m for m in cfg.evaluate.methods if m in REFINE_METHODS]:
        rel = mean_of(method, "V_rel_tpc")
        better = int((V[method] < V["tpc"]).sum())
        verdict = "lower" if rel < 1 else "higher"
        out.append(
            f"**{rp.METHOD_LABELS[method]}**: V is {abs(rel - 1):.1%} {verdict} than TPC on average "
            f"(V/V_TPC = {rel:.3f}); V fell below TPC's on {better}/{len(seeds)} seeds."
            + (" SPC made V worse here." if rel > 1 and method != "plan-only" else "")
        )
    if "oracle" in V:
        gap = (V["tpc"] - V["oracle"]).mean()
        out.append(
            f"The oracle (θ_true, same scenarios) has V/V_TPC = {mean_of('oracle', 'V_rel_tpc'):.3f}; "
            f"the room for improvement over TPC is {gap:.4g} in V on average."
        )
    d0 = diag.drop_duplicates("seed")
    share = diag[diag.method == cfg.refine.methods[0]].spread_share_initial
    out.append(
        f"At θ_TPC, {share.mean():.0%} of the self-evaluation mean_i F_i(U_i*, θ) is c(A), the open-loop spread of the "
        "residual deviations W_j − W̄ through the model's A (DESIGN §4.2): it does not depend on the inputs, so its "
        "gradient pulls A (towards open-loop contraction) whatever the controls do."
    )
    out.append(
        f"‖θ_emp − θ0‖ = {d0.theta_emp_distance.max():.1e} at most; at rounding level on "
        f"{_count(d0.theta_emp_at_rounding_level)} seeds. With θ_emp = θ0 the F-SPC surrogate is "
        "L̃(θ) = mean_i [2 F_i(U_i*(θ), θ) − F_i(U_i*(θ), θ_TPC)], a self-evaluation term that the data never check."
    )
    for method in cfg.refine.methods:
        dm = diag[diag.method == method]
        neg = int((dm.surrogate_final < 0).sum())
        out.append(
            f"**{rp.METHOD_LABELS[method]} diagnostics**: surrogate still falling at K={cfg.refine.iterations} on "
            f"{_count(dm.surrogate_still_falling)} seeds; final box-boundary fraction "
            f"{dm.boundary_fraction_final.mean():.0%}; L̃ ended below zero (so it cannot be a cost bound) on "
            f"{neg}/{len(dm)}; Theorem 1 bound held on "
            f"{_count(dm.theorem1_bound_holds)}; η·max path secant = {dm.eta_times_path_lipschitz.max():.2f} "
            f"({'η ≤ 1/L on the path' if dm.eta_times_path_lipschitz.max() <= 1 else 'η exceeded 1/L on the path'}); "
            f"transfer condition held on {_count(dm.transfer_condition_holds)}, "
            f"V fell on {_count(dm.deployment_cost_fell)}."
            + (
                ""
                if bool(dm.covered_by_theory.iloc[0])
                else " (U-SPC changes its surrogate at each θ_emp update: outside the theory.)"
            )
        )
    return out


def run(
    cfg: ExperimentConfig,
    config_path: Path,
    seeds: list[int],
    data_root: Path,
    out: Path | None = None,
    quiet: bool = False,
) -> dict:
    started = time.perf_counter()
    out = Path(out) if out is not None else Path("reports") / cfg.experiment
    per_seed, diag, traces = _collect(cfg, Path(config_path), seeds, Path(data_root))
    results = rp.aggregate(per_seed)
    methods = list(cfg.evaluate.methods)
    figs = out / "figures"
    _save_figure(rp.figure_surrogate_and_bound(traces), figs / "surrogate_and_bound.png")
    _save_figure(rp.figure_deployment_path(traces), figs / "deployment_path.png")
    _save_figure(rp.figure_bias_decomposition(traces), figs / "bias_decomposition.png")

    def csv(frame: pd.DataFrame) -> bytes:
        return frame.to_csv(index=False, float_format="%.10g").encode()

    atomic_write_bytes(out / "results.csv", csv(results))
    atomic_write_bytes(out / "per_seed.csv", csv(per_seed))
    atomic_write_bytes(out / "diagnostics.csv", csv(diag))

    diag_cols = [
        "lipschitz_estimate",
        "step_size",
        "surrogate_initial",
        "surrogate_final",
        "spread_share_initial",
        "boundary_fraction_final",
        "theta_displacement",
        "deployment_cost_initial",
        "deployment_cost_final",
        "bias_lipschitz_empirical",
    ]
    diag_mean = diag.groupby("method", sort=False)[diag_cols].mean()
    diag_md = ["| method | " + " | ".join(diag_cols) + " |", "|---|" + "---|" * len(diag_cols)]
    for method, row in diag_mean.iterrows():
        diag_md.append(f"| {rp.METHOD_LABELS.get(method, method)} | " + " | ".join(f"{v:.4g}" for v in row) + " |")

    box = cfg.refine.box
    box_text = f"θ_TPC ± {box.radius} in every entry" if box.radius is not None else "explicit bounds"
    step_text = (
        f"1/L̂_∇, L̂_∇ the largest of {cfg.refine.lipschitz_samples} random gradient secants in Θ"
        if cfg.refine.step_size is None
        else str(cfg.refine.step_size)
    )
    md = [
        f"# {cfg.experiment}: results",
        "",
        cfg.description,
        "",
        f"Seeds {', '.join(map(str, seeds))} (mean ± sample std over seeds). Regenerate with "
        f"`spc run --config {config_path} --seeds {','.join(map(str, seeds))}` (or `make reproduce`).",
        "",
        "## Methods",
        "",
        "- **TPC**: θ_TPC, least squares on the training trajectories, eq. (init).",
        f"- **F-SPC**: Algorithm 1 from θ_TPC, K = {cfg.refine.iterations}, projected gradient on Θ, θ_emp of "
        "eq. (emp_init_revised) held fixed.",
        f"- **U-SPC**: Remark 2 as implemented here: every τ = {cfg.refine.tau} iterations θ_emp is recomputed by eq. "
        "(emp_init_revised) with θ^(0) replaced by the current iterate θ^(k) (counterfactual rollout of U*(θ^(k)) "
        "through θ^(k) with the fixed residuals W_i); the residuals stay those of θ_TPC.",
        "- **plan-only**: the ablation minimizing mean_i F_i(U_i*(θ), θ), the self-evaluation alone.",
        "- **oracle**: θ_true, with the same scenarios W̄ (where the system has a known truth).",
        f"- Θ: {box_text}; η: {step_text}.",
        "",
        "## Metrics",
        "",
        "- **V**: the deployment metric of Definition 1, eq. (deploy): the scenario-optimal open-loop inputs of each "
        f"model (horizon T = {cfg.data.horizon}, training W̄) applied to the true plant from "
        f"{cfg.evaluate.n_deploy} fresh (x0, W) deployment scenarios; exact, no approximation.",
        "- **V / V(TPC)**, **V / V(oracle)**: the same, per seed relative to TPC and to θ_true.",
        f"- **closed-loop cost**: eq. (cost_explicit) along a receding-horizon Clarabel MPC (horizon "
        f"{cfg.evaluate.closed_loop.horizon}, |u| ≤ {cfg.evaluate.closed_loop.u_max}, W̄ preview) on the true plant, "
        f"mean over {cfg.evaluate.closed_loop.n_runs} deployment scenarios.",
        "- **closed-loop RMS ‖x‖**: root mean square of the state norm along those runs (the reference is 0).",
        "- **control effort**: Σ_t ‖u_t‖² along those runs, mean over runs.",
        "- **test one-step MSE**: one-step prediction error of the model on the test trajectories.",
        "",
        rp.metrics_table(results, methods, METRICS),
        "",
        "## What the numbers show",
        "",
        *[f"- {line}" for line in _findings(cfg, results, per_seed, diag)],
        "",
        "## Theory diagnostics (section IV), mean over seeds",
        "",
        "L̃_best (the best iterate's surrogate value) stands in for L̃* in Theorem 1's bound; L_B is measured a "
        "posteriori on the path itself (Assumption 3 asks for it on all of Θ), so the transfer condition is a "
        "consistency check, not a prediction. Per-seed values: `diagnostics.csv`.",
        "",
        *diag_md,
        "",
        "## Figures",
        "",
        "![surrogate and gradient-mapping bound](figures/surrogate_and_bound.png)",
        "",
        "![deployment cost along the path](figures/deployment_path.png)",
        "",
        "![bias decomposition](figures/bias_decomposition.png)",
        "",
    ]
    atomic_write_bytes(out / "results.md", "\n".join(md).encode())
    _write_index(out.parent)
    if not quiet:
        print(
            f"[{cfg.experiment}] report: wrote {out}/results.md, results.csv and 3 figures "
            f"({time.perf_counter() - started:.1f} s)",
            file=sys.stderr,
        )
    return {"results": results}


def _write_index(root: Path) -> None:
    """reports/index.md: one link per experiment folder that has a results.md."""
    entries = sorted(p.parent.name for p in root.glob("*/results.md"))
    if not entries:
        raise ArtifactError(f"{root}: no results.md found")
    lines = ["# Reports", "", "Committed output of `make reproduce`. One folder per experiment:", ""]
    lines += [f"- [{name}]({name}/results.md)" for name in entries]
    atomic_write_bytes(root / "index.md", ("\n".join(lines) + "\n").encode())
