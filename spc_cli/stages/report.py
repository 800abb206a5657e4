"""Stage report: every seed's evaluate/ and refine/ artifacts -> reports/<experiment>/.

Collects the runs' artifacts through the checked reads, builds the report (:mod:`spc_cli.report.sections`,
pure), and writes results.csv (docs/design.md §3 contract), per_seed.csv, diagnostics.csv, headline.csv (the
facts of the first screen), results.md (the first screen), details.md and figures/*.png; with ``index``, also
reports/index.md.
"""

from __future__ import annotations

import io
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from .. import report as rp
from ..artifacts import atomic_write_bytes, read_manifest, read_parquet
from ..config import ExperimentConfig
from ..errors import ArtifactError, ConfigError
from ..methods import BASELINE, TRUTH, unit_of
from ..report import TABLE_I_METHODS
from ..report.sections import (
    DETAILS,
    FIGURE_METHODS,
    INDEX_HEADER,
    METRICS,
    TRACKING_METRICS,
    build_report,
    evaluated,
    index_row,
    refine_names,
    table_one_claims,
)
from ..surrogates import spread_share
from .common import RunContext, load_scenarios, load_theta

__all__ = ["check_reportable", "collect", "run"]


def _save_figure(build, path: Path) -> None:
    """Draw one figure (``build()``) and write it as a PNG."""
    fig = build()
    buf = io.BytesIO()
    # fixed metadata keeps the PNG bytes reproducible run to run
    fig.savefig(buf, format="png", dpi=130, metadata={"Software": None})
    atomic_write_bytes(path, buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)


#: the metrics of a closed loop: where a controller diverged (its evaluation's ``status``) and one is missing
#: (metrics.json writes +inf as null), its value is +inf, the worst there is
DIVERGED_METRICS = ("deployment_cost", "rmse", "cl_cost", "control_effort")


def _metric_value(metrics: dict, metric: str) -> float:
    """One metric of a controller's metrics.json: NaN where absent, +inf where the controller diverged."""
    value = metrics.get(metric)
    if value is None:
        return np.inf if metric in DIVERGED_METRICS and metrics.get("status") == "diverged" else np.nan
    return float(value)


class _SpreadShares:
    """The disturbance spread's share of F (:func:`~spc_cli.surrogates.spread_share`, docs/design.md §4.2) at θ_TPC
    and at each refined θ of one seed, on its training scenarios and task: a fact of a model, computed here where
    it is read (refine records what a method did)."""

    def __init__(self, ctx: RunContext) -> None:
        self.ctx = ctx
        self._read: tuple | None = None

    def __call__(self, method: str) -> dict[str, float]:
        """``spread_share_initial`` and ``_final`` of a method with a step rule; a closed form's initial is NaN
        (its run never evaluates F)."""
        if not unit_of(method).info.step_rule:
            return {"spread_share_initial": np.nan}
        with threadpool_limits(limits=1):  # as refine computed it: one BLAS thread
            if self._read is None:  # θ_TPC's share: once per seed, the same for every method
                scenarios, theta0, _ = load_scenarios(self.ctx)
                task = self.ctx.task
                self._read = (task, scenarios, spread_share(task.model, theta0, scenarios, task.cost))
            task, scenarios, initial = self._read
            theta = load_theta(self.ctx, self.ctx.refined_model_path(method), "refine")
            return {
                "spread_share_initial": initial,
                "spread_share_final": spread_share(task.model, theta, scenarios, task.cost),
            }


def _diagnostics(seed: int, method: str, tpath: Path, scen: dict, shares: _SpreadShares) -> dict:
    """One refine run's diagnostics row (its manifest's, without the wall time, with its spread shares) and the
    scenarios' θ_emp facts."""
    d = dict(read_manifest(tpath.parent)["diagnostics"])
    d.pop("elapsed_s", None)  # wall time: in the manifest, not in a reproducible report
    return {
        "seed": seed,
        "method": method,
        "theta_emp_distance": scen["theta_emp_distance"],
        "theta_emp_at_rounding_level": scen["theta_emp_at_rounding_level"],
        **dict(sorted({**d, **shares(method)}.items())),  # the manifest's order: its keys sorted
    }


def collect(cfg: ExperimentConfig, config_path: Path, run_dirs: dict[int, Path], overrides: tuple[str, ...] = ()):
    """Every run's numbers through the checked reads: (per-seed metric rows, per-seed refine diagnostics, the
    refine traces per method, the first seed's rollouts and parameters, each seed's largest mean residuals).

    The diagnostics hold every refine run, the sweep points' too (what counts is decided for each); the traces
    only the methods and their @lipschitz readings (the figures draw those)."""
    rows: list[dict] = []
    diag_rows: list[dict] = []
    traces: dict[str, list[pd.DataFrame]] = {m: [] for m in refine_names(cfg)}
    has_truth = cfg.system_kind.deployment_metric  # regulation tasks have the deployment metric V
    metric_names = METRICS if has_truth else TRACKING_METRICS
    rollouts: dict[str, list[pd.DataFrame]] = {}
    thetas: dict[str, np.ndarray] = {}
    residual_rows: dict[int, list[float] | None] = {}
    probe_rows: list[dict] = []
    for seed, workdir in run_dirs.items():
        ctx = RunContext.create(cfg, config_path, seed, workdir, overrides=overrides)
        metrics = {}
        for method in evaluated(cfg):
            path = ctx.metrics_path(method)
            ctx.require(path, "evaluate")
            metrics[method] = json.loads(path.read_text())
        V_tpc = _metric_value(metrics[BASELINE], "deployment_cost") if BASELINE in metrics else np.nan
        V_orc = _metric_value(metrics[TRUTH], "deployment_cost") if TRUTH in metrics else np.nan
        for method, m in metrics.items():
            if m.get("rounding_probe_change") is not None:  # the evaluate stage's probe (folded into diag below)
                probe_rows.append(
                    {
                        "seed": seed,
                        "controller": method,
                        "change": float(m["rounding_probe_change"]),
                        "metric": m.get("rounding_probe_metric"),
                    }
                )
            values = {metric: _metric_value(m, metric) for metric in metric_names}
            if has_truth:  # (a zero V of a baseline leaves the ratio undefined, as a missing one does)
                values["V_rel_tpc"] = values["deployment_cost"] / (V_tpc or np.nan)
                values["V_rel_oracle"] = values["deployment_cost"] / (V_orc or np.nan)
            for metric in metric_names:
                rows.append({"seed": seed, "method": method, "metric": metric, "value": values.get(metric, np.nan)})
            for cond, cm in list((m.get("conditions") or {}).items())[1:]:
                for metric in ("rmse", "cl_cost", "control_effort"):
                    value = _metric_value({**cm, "status": cm.get("status", m.get("status"))}, metric)
                    rows.append({"seed": seed, "method": method, "metric": f"{metric}@{cond}", "value": value})
        if seed == next(iter(run_dirs)) and not has_truth:
            for method in [m for m in cfg.evaluate.methods if m in FIGURE_METHODS]:
                path = ctx.rollout_path(method)
                ctx.require(path, "evaluate")
                frame = read_parquet(path, ["run", "t", "x0", "x1", "x2", "r0", "r1", "r2"])
                rollouts[method] = [g for _, g in frame.groupby("run", sort=True)]
            thetas["tpc"] = load_theta(ctx, ctx.model_path, "identify")
            for method in cfg.refine.methods:
                thetas[method] = load_theta(ctx, ctx.refined_model_path(method), "refine")
        scen = read_manifest(ctx.scenarios_path.parent)
        shares = _SpreadShares(ctx)
        residual_rows[seed] = scen.get("mean_residual_max_by_row")
        for method in refine_names(cfg):
            tpath = ctx.trace_path(method)
            ctx.require(tpath, "refine")
            trace = read_parquet(tpath, ["iter", "loss"])
            if "evaluations" not in trace:  # iter-LS: one least-squares fit per update
                trace["evaluations"] = trace["iter"] + 1
            if "flights" not in trace:
                trace["flights"] = np.nan
            traces[method].append(trace)
            diag_rows.append(_diagnostics(seed, method, tpath, scen, shares))
        for method in cfg.sweep_points:  # what counts is decided for the sweep's runs too
            tpath = ctx.trace_path(method)
            ctx.require(tpath, "refine")
            diag_rows.append(_diagnostics(seed, method, tpath, scen, shares))
    diag = rp.with_evaluation_probe(pd.DataFrame(diag_rows), pd.DataFrame(probe_rows))
    return pd.DataFrame(rows), diag, traces, rollouts, thetas, residual_rows


def check_reportable(cfg: ExperimentConfig, config_path, overrides=()) -> None:
    """A report compares refined models with TPC: refuse one with no refine method before any stage runs.

    The stages up to evaluate run without one (a TPC-only study); ``spc report``/``spc run`` do not.
    """
    if cfg.refine.methods:
        return
    sets = " ".join(f"--set {item}" for item in overrides)
    source = f"{config_path} (with {sets})" if sets else str(config_path)
    raise ConfigError(
        f"{source}: refine.methods: got []; expected at least one method for a report (it compares refined models "
        "with TPC); collect, identify, build-scenarios, refine and evaluate run without one"
    )


def run(
    cfg: ExperimentConfig,
    config_path: Path,
    run_dirs: dict[int, Path],
    out: Path,
    quiet: bool = False,
    index: bool = False,
    overrides: tuple[str, ...] = (),
    figures: bool = True,
) -> dict:
    """Write the report of the runs ``run_dirs`` ({seed: run directory}) into ``out``.

    ``index``: also rebuild ``index.md`` in out's parent (only make reproduce's committed reports/ want it);
    ``overrides``: the ``--set`` items the config was loaded with (named in the regenerate command);
    ``figures``: draw figures/*.png (most of a report's time); without, the text says they were not drawn.
    """
    started = time.perf_counter()
    out = Path(out)
    collected = collect(cfg, Path(config_path), run_dirs, overrides)
    command = {"config_path": str(config_path), "run_seeds": tuple(run_dirs), "overrides": tuple(overrides)}
    facts = cfg.system_kind.report_facts(cfg.system)  # what the report says differently on this kind
    report = build_report(cfg, facts, collected, command, figures)

    def csv(frame: pd.DataFrame) -> bytes:
        return frame.to_csv(index=False, float_format="%.10g").encode()

    atomic_write_bytes(out / "results.csv", csv(report.summary))
    atomic_write_bytes(out / "per_seed.csv", csv(report.per_seed))
    atomic_write_bytes(out / "diagnostics.csv", csv(collected[1]))
    atomic_write_bytes(out / "headline.csv", csv(report.headline))
    for name, build in report.figures.items():
        _save_figure(build, out / "figures" / name)
    atomic_write_bytes(out / DETAILS, report.details.encode())
    atomic_write_bytes(out / "results.md", report.results.encode())
    if index:
        _write_index(out.parent)
    if not quiet:
        print(
            f"[{cfg.experiment}] report: wrote {out}/results.md, results.csv{' and figures' if figures else ''} "
            f"({time.perf_counter() - started:.1f} s)",
            file=sys.stderr,
        )
    return {"results": report.summary}


def _write_index(root: Path) -> None:
    """reports/index.md: one link per experiment folder that has a results.md."""
    entries = sorted(p.parent.name for p in root.glob("*/results.md"))
    if not entries:
        raise ArtifactError(f"{root}: no results.md found")
    lines = ["# Reports", "", "One folder per experiment (`make reproduce` writes the committed ones):", ""]
    lines += [f"- [{name}]({name}/results.md)" for name in entries]
    if (root / "bench" / "bench.md").exists():
        lines += ["", "Speed: [benchmarks](bench/bench.md) (`make bench`)."]
    lines += _headlines_by_experiment(root, entries)
    lines += _counts_by_experiment(root, entries)
    lines += _claims_by_experiment(root, entries)
    atomic_write_bytes(root / "index.md", ("\n".join(lines) + "\n").encode())


def _headlines_by_experiment(root: Path, entries: list[str]) -> list[str]:
    """Each experiment's headline numbers, from its headline.csv (the facts of its first screen)."""
    rows = []
    for name in entries:
        path = root / name / "headline.csv"
        if not path.exists():
            continue
        frame = pd.read_csv(path, dtype={"seeds": str})
        missing = sorted({"controller", "baseline", "metric", "seeds", "symbol"} - set(frame.columns))
        if missing or not len(frame):
            raise ArtifactError(
                f"{path}: {'no column ' + ', '.join(missing) if missing else 'no rows'}; it was written by another "
                f"version of spc: rerun its report (spc report --config <its config>)"
            )
        rows.append(index_row(name, frame))
    if not rows:
        return []
    return [
        "",
        "## Headline numbers, experiment by experiment",
        "",
        "Each cell: the per-seed ratio of the headline metric to TPC's with the same disturbance treatment, "
        "median [interquartile range] over the seeds where both numbers count, the seeds where it is lower, and "
        "the one-sided Wilcoxon signed-rank p of *lower* (each report's first screen says more).",
        "",
        *INDEX_HEADER,
        *rows,
    ]


def _counts_by_experiment(root: Path, entries: list[str]) -> list[str]:
    """The share of the methods' refine runs whose result counts, and whose numbers count, per experiment (each
    report's section *What counts*; its @lipschitz readings and sweep points left out)."""
    lines = []
    for name in entries:
        diag_path = root / name / "diagnostics.csv"
        if not diag_path.exists():
            continue
        diag = pd.read_csv(diag_path)
        rows = [r for r in diag.to_dict("records") if "@" not in str(r["method"])]
        if not rows:
            continue
        n = len(rows)
        k, k_numbers = sum(map(rp.counts, rows)), sum(map(rp.numbers_count, rows))
        lines.append(f"| {name} | {k}/{n} ({k / n:.0%}) | {k_numbers}/{n} ({k_numbers / n:.0%}) |")
    if not lines:
        return []
    return [
        "",
        "## What counts, experiment by experiment",
        "",
        "The methods' and references' refine runs (method × seed; their @lipschitz readings and sweep points left "
        "out) whose result counts (it ended by a test that counts: converged, stationary, unbounded, diverged, a "
        "closed form or a held-out choice), and whose numbers count too (the rounding probe reproduced them): only "
        "these enter a verdict. Each report's details (section *What counts*) give them method by method.",
        "",
        "| experiment | results that count | numbers that count (in the verdicts) |",
        "|---|---|---|",
        *lines,
    ]


def _claims_by_experiment(root: Path, entries: list[str]) -> list[str]:
    """The paper's Table I claims in every experiment whose report has Table I's methods: where each holds."""
    tables = {}
    for name in entries:
        per_seed_path, diag_path = root / name / "per_seed.csv", root / name / "diagnostics.csv"
        if not (per_seed_path.exists() and diag_path.exists()):
            continue
        per_seed = pd.read_csv(per_seed_path)
        if not set(TABLE_I_METHODS) <= set(per_seed.method):
            continue
        tables[name] = table_one_claims(per_seed, pd.read_csv(diag_path))
    if not tables:
        return []
    names = list(tables)
    lines = [
        "",
        "## The paper's Table I claims, experiment by experiment",
        "",
        "A claim holds in an experiment when it holds on every seed where both results' numbers count (each "
        "report's details, section *The paper's claims from Table I*); the cells give the seeds where it holds of "
        "those where both count.",
        "",
        "| claim | " + " | ".join(names) + " | holds in |",
        "|---|" + "---|" * (len(names) + 1),
    ]
    for k, claim in enumerate(tables[names[0]].claim):
        rows = [tables[n].iloc[k] for n in names]
        cells = [f"{r.verdict} ({r.holds}/{r.seeds})" if r.seeds else str(r.verdict) for r in rows]
        holding = [n for n, r in zip(names, rows, strict=True) if r.verdict == "holds"]
        lines.append(f"| {claim} | " + " | ".join(cells) + f" | {', '.join(holding) if holding else 'none'} |")
    return lines
