"""`spc sweep`: the grid of (seed × config overrides) on a Dask cluster.

Each task is one stage chain (collect → evaluate) for one seed and one override combination,
written to ``data/<experiment>/sweep/<label>/seed-<s>`` with exactly the artifacts the CLI
writes. A task that fails is reported with its seed and error; the others finish. By default a
local cluster of processes runs the tasks; ``--scheduler tcp://host:port`` uses an existing one.
"""

from __future__ import annotations

import copy
import itertools
import json
import traceback
from pathlib import Path

import pandas as pd

from ..artifacts import atomic_write_bytes
from ..config import parse_config, parse_override, read_raw_config, set_field
from ..errors import SpcError
from ..report.sweep import SWEEP_METRICS, long_form, sweep_results
from .provenance import compact

__all__ = ["parse_overrides", "sweep_tasks", "run_task", "run_sweep"]


def parse_overrides(items: list[str]) -> dict[str, list]:
    """``["refine.tau=5,10", "cost.Q=[10,1]"]`` -> ``{"refine.tau": [5, 10], "cost.Q": [[10, 1]]}`` (YAML values).

    Commas inside brackets belong to a value (a list or mapping); a value that is not YAML is a ConfigError.
    """
    return dict(parse_override(item) for item in items)


def sweep_tasks(raw: dict, source: str, seeds: list[int], overrides: dict[str, list]) -> list[dict]:
    """Every (override combination, seed): its label, seed and validated raw config."""
    keys = list(overrides)
    combos = list(itertools.product(*(overrides[k] for k in keys))) or [()]
    tasks = []
    for combo in combos:
        variant = copy.deepcopy(raw)
        for key, value in zip(keys, combo, strict=True):
            set_field(variant, key, value, source)
        items = [f"{k}={compact(v)}" for k, v in zip(keys, combo, strict=True)]
        label = ",".join(items) or "base"
        parse_config(copy.deepcopy(variant), f"{source} [{label}]")  # every variant is valid before any runs
        tasks += [{"label": label, "seed": seed, "raw": variant, "overrides": items} for seed in seeds]
    return tasks


def run_task(task: dict, source: str, data_root: str, force: bool = False) -> dict:
    """One stage chain for one seed (runs in a Dask worker). Never raises: returns a status."""
    from . import run_chain
    from .common import RunContext

    label, seed = task["label"], task["seed"]
    values = dict(item.split("=", 1) for item in task.get("overrides", ()))
    task_row = {"label": label, "seed": seed, "values": values}
    try:
        cfg = parse_config(copy.deepcopy(task["raw"]), f"{source} [{label}]")
        workdir = Path(data_root) / cfg.experiment / "sweep" / label / f"seed-{seed}"
        ctx = RunContext.create(
            cfg, Path(source), seed, workdir, force=force, quiet=True, overrides=tuple(task.get("overrides", ()))
        )
        run_chain(ctx)  # exactly the CLI's chain (refine and evaluate pin BLAS themselves)
        row = {**task_row, "status": "ok", "error": "", "workdir": str(workdir), "metrics": []}
        for method in cfg.evaluate.methods:
            metrics = json.loads(ctx.metrics_path(method).read_text())
            row["metrics"] += [(method, key, metrics[key]) for key in SWEEP_METRICS if metrics.get(key) is not None]
        return row
    except SpcError as exc:
        return {**task_row, "status": "failed", "error": str(exc)}
    except Exception as exc:  # a bug must not take the other tasks down; keep its traceback
        return {
            **task_row,
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}",
        }


def run_sweep(
    config_path: Path,
    seeds: list[int],
    overrides: dict[str, list],
    data_root: Path,
    scheduler: str | None = None,
    workers: int = 2,
    log=print,
    force: bool = False,
) -> pd.DataFrame:
    """Run the grid on Dask; write ``<data_root>/<experiment>/sweep/summary.csv``; return it.

    ``force``: recompute every task's stages even where they are up to date.
    """
    from dask.distributed import Client, LocalCluster, as_completed

    source = str(config_path)
    raw = read_raw_config(config_path)
    tasks = sweep_tasks(raw, source, seeds, overrides)
    cfg = parse_config(copy.deepcopy(raw), source)
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        log(f"sweep: {len(tasks)} tasks on {scheduler or f'a local cluster of {workers} processes'}")
        # one task per seed first: the others then reuse the stages they share with it (the same config fields and
        # inputs, RunContext.up_to_date) instead of computing them at the same time
        first = list({task["seed"]: task for task in reversed(tasks)}.values())[::-1]
        rows: list[dict] = []
        for wave in (first, [task for task in tasks if task not in first]):
            futures = [client.submit(run_task, task, source, str(data_root), force, pure=False) for task in wave]
            for future in as_completed(futures):
                row = future.result()
                rows.append(row)
                state = "ok" if row["status"] == "ok" else f"FAILED: {row['error'].splitlines()[0]}"
                log(f"sweep: {len(rows)}/{len(tasks)} [{row['label']}] seed {row['seed']}: {state}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    summary = long_form(rows, list(overrides))
    out = Path(data_root) / cfg.experiment / "sweep"
    atomic_write_bytes(out / "summary.csv", summary.to_csv(index=False, float_format="%.10g").encode())
    atomic_write_bytes(out / "results.md", sweep_results(summary, list(overrides), cfg.experiment).encode())
    failed = sum(row["status"] != "ok" for row in rows)
    log(f"sweep: wrote {out / 'summary.csv'} and results.md ({len(rows) - failed} tasks ok, {failed} failed)")
    return summary
