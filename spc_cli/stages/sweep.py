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
import shutil
import tempfile
import traceback
from pathlib import Path

import pandas as pd

from ..artifacts import atomic_write_bytes
from ..config import parse_config, parse_override, read_raw_config, set_field
from ..errors import ConfigError, SpcError
from ..report.sweep import SWEEP_METRICS, long_form, sweep_results
from .provenance import STAGES, compact, stage_reads
from .transfer import get_files, open_store, pack, put_files, unpack

__all__ = ["parse_overrides", "sweep_tasks", "run_task", "completed_row", "run_sweep"]

#: how long the client waits for a Dask scheduler given by --scheduler
SCHEDULER_TIMEOUT_S = 10


def parse_overrides(items: list[str]) -> dict[str, list]:
    """``["refine.tau=5,10", "cost.Q=[10,1]"]`` -> ``{"refine.tau": [5, 10], "cost.Q": [[10, 1]]}`` (YAML values).

    Commas inside brackets belong to a value (a list or mapping); a value that is not YAML is a ConfigError.
    """
    return dict(parse_override(item) for item in items)


def sweep_tasks(raw: dict, source: str, seeds: list[int], overrides: dict[str, list]) -> list[dict]:
    """Every (override combination, seed): its label, seed and validated raw config.

    Raises ConfigError for a grid over a field no stage of a task reads (its tasks would be one task, repeated)."""
    read = {field.split(".")[0] for stage in STAGES for field in stage_reads(stage)}
    for key in overrides:
        if key.split(".")[0] not in read:
            raise ConfigError(
                f"--set {key}: no stage of a sweep's task reads it (they read {', '.join(sorted(read))}), so every "
                "value would give the same task; sweep a field they read"
            )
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


def run_task(
    task: dict,
    source: str,
    data_root: str | None,
    force: bool = False,
    carried: tuple[str, dict[str, bytes]] | None = None,
    store: str | None = None,
) -> dict:
    """One stage chain for one seed (runs in a Dask worker). Never raises: returns a status.

    ``data_root``: where the task writes (a disk the client shares); None: a private scratch folder, and the row
    carries the task's files back (``files``, or their names in ``store``, an fsspec URL) for the client to write
    (:func:`~.transfer.unpack`). ``carried``: (the root they were packed from, files) of another task of the seed,
    put beside this one first, so the stages they share are copied, not computed again.
    """
    from . import run_chain
    from .common import RunContext

    label, seed = task["label"], task["seed"]
    values = dict(item.split("=", 1) for item in task.get("overrides", ()))
    row: dict = {"label": label, "seed": seed, "values": values}
    scratch = tempfile.mkdtemp(prefix="spc-task-") if data_root is None else None
    root = Path(scratch or str(data_root))
    workdir = None
    try:
        if scratch is not None and carried is not None:
            unpack(carried[1], carried[0], root)
        cfg = parse_config(copy.deepcopy(task["raw"]), f"{source} [{label}]")
        workdir = root / cfg.experiment / "sweep" / label / f"seed-{seed}"
        ctx = RunContext.create(
            cfg, Path(source), seed, workdir, force=force, quiet=True, overrides=tuple(task.get("overrides", ()))
        )
        run_chain(ctx)  # exactly the CLI's chain (refine and evaluate pin BLAS themselves)
        row.update(status="ok", error="", metrics=[], workdir=str(workdir))
        for method in cfg.evaluate.methods:
            metrics = json.loads(ctx.metrics_path(method).read_text())
            row["metrics"] += [(method, key, metrics[key]) for key in SWEEP_METRICS if metrics.get(key) is not None]
    except SpcError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a bug must not take the other tasks down; keep its traceback
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")
    if scratch is not None:
        try:
            files = pack(root, workdir) if workdir is not None else {}
            row["root"] = str(root)
            if store is None:
                row["files"] = files
            else:
                row["stored"] = put_files(store, f"{label}/seed-{seed}", files)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return row


def completed_row(task: dict, source: str, data_root: Path) -> dict | None:
    """The row of a task whose evaluation is already in ``data_root``, made from its config fields by this code
    (every controller's metrics and manifest), else None: a resubmitted sweep skips it."""
    from ..artifacts import code_hash, read_manifest, sha256_file
    from .common import RunContext

    cfg = parse_config(copy.deepcopy(task["raw"]), f"{source} [{task['label']}]")
    workdir = Path(data_root) / cfg.experiment / "sweep" / task["label"] / f"seed-{task['seed']}"
    ctx = RunContext.create(cfg, Path(source), task["seed"], workdir, quiet=True, overrides=tuple(task["overrides"]))
    metrics = []
    for method in cfg.evaluate.methods:
        folder = ctx.metrics_path(method).parent
        try:
            manifest = read_manifest(folder)
        except SpcError:
            return None
        made = manifest.get("config_hash") == ctx.stage_hash("evaluate") and manifest.get("code_hash") == code_hash()
        if not made or any(
            not (folder / name).is_file() or sha256_file(folder / name) != digest
            for name, digest in manifest.get("outputs", {}).items()
        ):
            return None
        values = json.loads(ctx.metrics_path(method).read_text())
        metrics += [(method, key, values[key]) for key in SWEEP_METRICS if values.get(key) is not None]
    values = dict(item.split("=", 1) for item in task["overrides"])
    return {
        "label": task["label"],
        "seed": task["seed"],
        "values": values,
        "status": "ok",
        "error": "",
        "metrics": metrics,
    }


def _written(row: dict, data_root: Path, store: str | None) -> dict:
    """A no-shared-disk task's row, its files written under ``data_root`` (checked, paths rewritten)."""
    files = row.pop("files", None)
    if files is None and "stored" in row:
        files = get_files(store or "", f"{row['label']}/seed-{row['seed']}", row.pop("stored"))
    root = row.pop("root", None)
    if files:
        unpack(files, root, data_root)
    if "workdir" in row:  # where the task's folder is now
        row["workdir"] = str(data_root / Path(row["workdir"]).relative_to(root))
    return row


def _client(scheduler: str | None, workers: int):
    """(a Dask client, its local cluster or None): a local cluster of ``workers`` processes, or the scheduler at
    ``scheduler`` (ConfigError naming it where none answers within :data:`SCHEDULER_TIMEOUT_S`)."""
    from dask.distributed import Client, LocalCluster

    if scheduler is None:
        # no dashboard is wanted, but dashboard_address=None still binds 8787 and warns when it is taken
        # (dask/distributed#8136): ":0" binds a free port, as distributed's own tests do
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout=SCHEDULER_TIMEOUT_S), None
    except OSError as exc:  # a timeout too
        raise ConfigError(
            f"--scheduler {scheduler}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S} s ({exc}); check "
            "the address, or start one (`dask scheduler`)"
        ) from None


def run_sweep(
    config_path: Path,
    seeds: list[int],
    overrides: dict[str, list],
    data_root: Path,
    scheduler: str | None = None,
    workers: int = 2,
    log=print,
    force: bool = False,
    shared_disk: bool = True,
    store: str | None = None,
) -> pd.DataFrame:
    """Run the grid on Dask; write ``<data_root>/<experiment>/sweep/summary.csv`` and ``results.md``; return the
    summary.

    ``force``: recompute every task's stages even where they are up to date. ``shared_disk``: the workers write
    into ``data_root`` (a disk they share with the client); else they compute in private scratch folders and send
    their files back (through ``store``, an fsspec URL, where given), and the client writes them, checked.
    """
    from dask.distributed import as_completed

    source = str(config_path)
    raw = read_raw_config(config_path)
    tasks = sweep_tasks(raw, source, seeds, overrides)
    cfg = parse_config(copy.deepcopy(raw), source)
    if store is not None:
        open_store(store)  # an unknown scheme is a one-line error before anything runs
        shared_disk = False
    client, cluster = _client(scheduler, workers)
    try:
        log(f"sweep: {len(tasks)} tasks on {scheduler or f'a local cluster of {workers} processes'}")
        # one task per seed first, the seed's others as soon as it is done: they reuse the stages they share with it
        # (the same config fields and inputs, RunContext.up_to_date) instead of computing them at the same time
        first = list({task["seed"]: task for task in reversed(tasks)}.values())[::-1]
        rows: list[dict] = []
        pending = as_completed()

        def submit(task: dict, carried=None) -> None:
            done = None if force else completed_row(task, source, Path(data_root))
            if done is not None:
                rows.append(done)
                log(f"sweep: {len(rows)}/{len(tasks)} [{task['label']}] seed {task['seed']}: already complete")
                if task in first:
                    submit_rest(task)
            elif shared_disk:
                pending.add(client.submit(run_task, task, source, str(data_root), force, pure=False))
            else:
                pending.add(client.submit(run_task, task, source, None, force, carried, store, pure=False))

        def submit_rest(task: dict) -> None:
            """The seed's other tasks, once its first is done (with its files, where there is no shared disk)."""
            carried = None
            if not shared_disk:
                folder = Path(data_root) / cfg.experiment / "sweep" / task["label"] / f"seed-{task['seed']}"
                carried = (str(Path(data_root)), pack(Path(data_root), folder))
            for other in tasks:
                if other["seed"] == task["seed"] and other is not task:
                    submit(other, carried)

        for task in first:
            submit(task)
        for future in pending:
            row = future.result() if shared_disk else _written(future.result(), Path(data_root), store)
            rows.append(row)
            state = "ok" if row["status"] == "ok" else f"FAILED: {row['error'].splitlines()[0]}"
            log(f"sweep: {len(rows)}/{len(tasks)} [{row['label']}] seed {row['seed']}: {state}")
            task = next((t for t in first if (t["label"], t["seed"]) == (row["label"], row["seed"])), None)
            if task is not None:
                submit_rest(task)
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
