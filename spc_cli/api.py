"""The Python API, for notebooks: the same stages, artifacts and checks as the CLI, without a shell.

>>> from spc_cli import api
>>> cfg = api.load_config("configs/smoke.yaml", overrides=["refine.tau=3"])
>>> api.run_stage("collect", "configs/smoke.yaml", seed=0)          # one stage of one seed
>>> report = api.run("configs/smoke.yaml", seeds=[0, 1])             # every stage, then the report
>>> api.results("data/smoke/seed-0")                                 # one run: a row per controller
>>> api.experiment_results("data/smoke")                             # every run: a row per (seed, controller)
>>> api.trace("data/smoke/seed-0", "f-spc")                          # one method's optimizer path

Every function raises the CLI's typed errors (:class:`~spc_cli.errors.SpcError` and its kinds), with the
same one-line messages; nothing here prints unless ``quiet=False``.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from .artifacts import MANIFEST, read_manifest, read_parquet, sha256_file
from .config import ExperimentConfig
from .config import load_config as _load_config
from .errors import ArtifactError, ConfigError, StaleArtifactError

__all__ = ["load_config", "run_stage", "run", "results", "experiment_results", "trace", "STAGES"]

#: the stages in pipeline order, by their CLI names
STAGES = ("collect", "identify", "build-scenarios", "refine", "evaluate")
DATA = Path("data")


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """A validated config, with ``field.path=value`` overrides (the CLI's ``--set``) applied before validation."""
    return _load_config(path, tuple(overrides))


def _context(config: str | Path, seed: int, workdir, data_root, overrides, force: bool, quiet: bool):
    from .stages.common import RunContext
    from .stages.provenance import experiment_folder

    cfg = load_config(config, overrides)
    folder = experiment_folder(data_root, cfg.experiment, overrides)
    workdir = Path(workdir) if workdir is not None else folder / f"seed-{seed}"
    return RunContext.create(cfg, Path(config), seed, workdir, force=force, quiet=quiet, overrides=tuple(overrides))


def run_stage(
    stage: str,
    config: str | Path,
    seed: int = 0,
    *,
    workdir: str | Path | None = None,
    data_root: str | Path = DATA,
    overrides: Sequence[str] = (),
    methods: Sequence[str] | None = None,
    force: bool = False,
    quiet: bool = True,
) -> dict:
    """Run one stage (``collect``, ``identify``, ``build-scenarios``, ``refine`` or ``evaluate``) for one seed.

    Writes the stage's artifacts into ``workdir`` (default ``<data_root>/<experiment>/seed-<seed>``, with ``overrides``
    a stage reads ``<data_root>/<experiment>/<their label>/seed-<seed>``), skipping
    it when they are up to date; ``methods`` restricts refine or evaluate. Returns the stage's summary.
    """
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"seed: got {seed!r}; expected a non-negative integer")
    if stage not in STAGES:
        raise ConfigError(f"stage: got {stage!r}; expected one of {', '.join(STAGES)}")
    if methods is not None and stage not in ("refine", "evaluate"):
        raise ConfigError(f"methods: {stage} has no methods; only refine and evaluate take them")
    module = importlib.import_module(f".stages.{stage.replace('-', '_')}", __package__)
    ctx = _context(config, seed, workdir, data_root, overrides, force, quiet)
    kwargs = {"methods": list(methods)} if methods is not None else {}
    return module.run(ctx, **kwargs)


def run(
    config: str | Path,
    seeds: Sequence[int] | None = None,
    *,
    data_root: str | Path = DATA,
    overrides: Sequence[str] = (),
    out: str | Path | None = None,
    force: bool = False,
    quiet: bool = True,
    figures: bool = True,
) -> Path:
    """Every stage for every seed (default: the config's ``report.seeds``), then the report; its folder.

    The report goes to ``out`` (default ``report/`` beside the seeds' folders), as with ``spc run``.
    """
    from .stages import run_experiment

    cfg = load_config(config, overrides)
    seed_list = list(cfg.report.seeds if seeds is None else seeds)
    if not seed_list or any(not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in seed_list):
        raise ConfigError(f"seeds: got {seeds!r}; expected a non-empty list of non-negative integers, e.g. [0, 1]")
    from .stages.provenance import experiment_folder

    experiment = experiment_folder(data_root, cfg.experiment, overrides)
    runs = {seed: experiment / f"seed-{seed}" for seed in seed_list}
    folder = Path(out) if out is not None else experiment / "report"
    run_experiment(cfg, config, runs, folder, force=force, quiet=quiet, overrides=overrides, figures=figures)
    return folder


def _checked(path: Path) -> Path:
    """``path`` when its manifest records it as it is now (else StaleArtifactError naming it)."""
    recorded = read_manifest(path.parent).get("outputs", {}).get(path.name)
    if recorded != sha256_file(path):
        raise StaleArtifactError(f"{path}: changed since its manifest was written; rerun the stage that wrote it")
    return path


def results(run_dir: str | Path) -> pd.DataFrame:
    """One run's evaluation: a row per controller, a column per scalar metric (``evaluate/<method>/metrics.json``).

    Columns: ``method``, then ``deployment_cost`` (V; NaN without a truth), ``rmse``, ``cl_cost``,
    ``control_effort``, ``pred_mse``, ``n_plant_flights``, ... and, per evaluation condition,
    ``<metric>@<condition>``. Rows in the order of the method names.
    """
    run_dir = Path(run_dir)
    paths = sorted((run_dir / "evaluate").glob(f"*/{MANIFEST}"))
    if not paths:
        raise ArtifactError(f"{run_dir}: no evaluation here; run `spc evaluate` (or `spc run`) for it first")
    rows = []
    for manifest in paths:
        metrics = json.loads(_checked(manifest.parent / "metrics.json").read_text())
        row: dict[str, object] = {"method": manifest.parent.name}
        row.update({k: v for k, v in metrics.items() if isinstance(v, int | float | str | None)})
        for condition, values in (metrics.get("conditions") or {}).items():
            row.update({f"{k}@{condition}": v for k, v in values.items() if isinstance(v, int | float)})
        rows.append(row)
    return pd.DataFrame(rows)


def experiment_results(folder: str | Path) -> pd.DataFrame:
    """Every run under ``folder`` (``<data_root>/<experiment>``): the rows of :func:`results` with a ``seed`` column."""
    folder = Path(folder)
    run_dirs = sorted(
        (p for p in folder.glob("seed-*") if p.is_dir() and p.name[5:].isdigit()), key=lambda p: int(p.name[5:])
    )
    if not run_dirs:
        raise ArtifactError(f"{folder}: no run directories seed-<s> here; run `spc run --config ...` first")
    frames = [results(p).assign(seed=int(p.name[5:])) for p in run_dirs]
    frame = pd.concat(frames, ignore_index=True)
    return frame[["seed", *[c for c in frame.columns if c != "seed"]]]


def trace(run_dir: str | Path, method: str) -> pd.DataFrame:
    """One refine method's path (``refine/<method>/trace.parquet``): a row per accepted iterate k.

    Columns include ``loss`` (the method's objective), ``gradient_mapping_norm``, ``step`` and, where the
    system has a truth, ``deployment_cost`` (V(θ^(k))), and ``theta0..`` (θ^(k)).
    """
    path = Path(run_dir) / "refine" / method / "trace.parquet"
    if not path.is_file():
        raise ArtifactError(f"{path}: missing; run `spc refine` for {method!r} first")
    return read_parquet(_checked(path), ["loss"])
