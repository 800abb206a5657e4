"""What every stage shares: the run context, paths, RNG streams, system construction, logging."""

from __future__ import annotations

import os
import sys
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..artifacts import (
    MANIFEST,
    code_hash,
    first_made,
    read_manifests,
    read_npz,
    read_parquet,
    require_artifact,
    write_manifest,
)
from ..config import ExperimentConfig, set_options
from ..errors import ArtifactError, ConfigError, DataError, StaleArtifactError
from ..progress import Progress
from ..surrogates import ScenarioSet
from ..systems import Task, build_task
from .provenance import (
    MANIFEST_STAGES,
    STAGES,
    changed_fields,
    experiment_folder,
    read_values,
    reads_hash,
    stage_reads,
)

__all__ = [
    "RunContext",
    "Trajectories",
    "rng_stream",
    "check_method_names",
    "trajectories_frame",
    "load_trajectories",
    "load_model",
    "load_theta",
    "load_scenarios",
    "deployment_scenarios",
    "worker_context",
]


@dataclass
class RunContext:
    """One (config, seed, run directory) triple, as every stage receives it.

    The system comes two ways. :attr:`task` is the task with its terminal weight: for ``cost.P: dare`` the DARE
    of θ_TPC, so it exists only once identify has run (it reads θ_TPC itself; no stage binds anything first).
    :attr:`data_task` is the system collect and identify see before θ_TPC exists (the plant, the data policy,
    the model and its coordinates: nothing there reads P). A built task is never changed.
    """

    config: ExperimentConfig
    config_path: Path
    seed: int
    workdir: Path
    force: bool = False
    quiet: bool = False
    #: the ``--set field.path=value`` items the config was loaded with (recorded in every manifest)
    overrides: tuple[str, ...] = ()
    #: θ_TPC (p,) when the caller holds it (a test, a benchmark); None: read from identify's model.npz when needed
    theta_tpc: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._task: Task | None = None
        self._data_task: Task | None = None
        self._stage_hashes: dict[str, str] = {}
        self._stage_values: dict[str, dict] = {}
        self._source_hash: str | None = None

    # -- provenance ---------------------------------------------------------
    @property
    def source_hash(self) -> str:
        """The hash of the user's plugin source this run's system runs ('' for a built-in kind)."""
        if self._source_hash is None:
            self._source_hash = self.config.system_kind.source_hash(self.config.system)
        return self._source_hash

    def source_record(self, stage: str) -> dict | None:
        """What a ``stage`` manifest records of the plugin's source: its hash, folder and files (so ``spc show``
        can tell it changed without the config); None for a built-in kind or a stage that does not read it."""
        where = self.config.system_kind.source_files(self.config.system) if "system" in stage_reads(stage) else None
        if where is None:
            return None
        root, files = where
        return {"hash": self.source_hash, "root": str(root), "files": list(files)}

    def stage_values(self, stage: str) -> dict:
        """{field: value} of the config fields ``stage`` reads (:func:`~.provenance.stage_reads`), read once."""
        stage = MANIFEST_STAGES[stage]  # on-policy flights are refine's
        if stage not in self._stage_values:
            self._stage_values[stage] = read_values(self.config, stage_reads(stage))
        return self._stage_values[stage]

    def stage_hash(self, stage: str) -> str:
        """The hash a ``stage`` output's manifest records: the fields the stage reads and the plugin's source."""
        if stage not in self._stage_hashes:
            source = self.source_hash if "system" in stage_reads(stage) else ""
            self._stage_hashes[stage] = reads_hash(self.stage_values(stage), source)
        return self._stage_hashes[stage]

    def why_changed(self, manifest: dict, stage: str) -> str:
        """What differs between the settings a manifest records and this config's, for ``stage`` ('' if nothing):
        the fields that changed (``data.horizon: 10 -> 8``), a plugin source that changed, or an older manifest."""
        if manifest.get("config_hash") == self.stage_hash(stage):
            return ""
        if "reads" not in manifest:
            return "it was made by an older spc (its manifest records no settings)"
        changed = changed_fields(manifest["reads"], self.stage_values(stage))
        recorded, now = manifest.get("source"), self.source_record(stage)
        if (recorded or {}).get("hash") != (now or {}).get("hash"):
            changed.append("system.target's source changed")
        return "; ".join(changed) or "its settings differ"

    def earliest_changed(self, stage: str, manifests: list[dict | None]) -> tuple[str, str] | None:
        """(the earliest stage up to ``stage`` whose output was made from other settings than this config's, and
        what changed), or None when none was; ``manifests``: those of collect's, identify's and build-scenarios'
        outputs and of ``stage``'s (refine's and evaluate's are per method), None where unreadable."""
        upto = STAGES[: STAGES.index(MANIFEST_STAGES[stage]) + 1]
        made = dict(zip(("collect", "identify", "build-scenarios"), manifests[:3], strict=True))
        for earlier in upto:
            manifest = made.get(earlier, manifests[3])
            why = "" if manifest is None else self.why_changed(manifest, earlier)
            if why:
                return earlier, why
        return None

    def identified_theta(self) -> np.ndarray:
        """θ_TPC (p,): :attr:`theta_tpc` when given, else identify's model.npz (read once, checked like every
        input: a missing one names the earliest stage not run)."""
        if self.theta_tpc is None:
            self.theta_tpc = load_theta(self, self.model_path, "identify")
        return self.theta_tpc

    @property
    def task(self) -> Task:
        """The system the config describes with its terminal weight, built once per context.

        ``cost.P: dare`` is the DARE of θ_TPC (:meth:`identified_theta`), held fixed for every model of this
        run (:func:`~spc_cli.systems.base.task_cost`), so for such a config the task exists only once identify
        has run: before, this raises the ArtifactError of the missing model. An explicit P needs no θ_TPC.
        """
        if self._task is None:
            theta_tpc = self.identified_theta() if self.config.cost.P == "dare" else None
            self._task = build_task(self.config, theta_tpc)
        return self._task

    @property
    def data_task(self) -> Task:
        """The system as collect and identify see it, before θ_TPC exists: its plant, data policy, model and
        coordinates. Built without θ_TPC (``cost.P: dare`` is then the DARE of the system's own model, which
        neither stage reads); every later stage uses :attr:`task`."""
        if self._task is not None:
            return self._task  # the same plant, policy and model
        if self._data_task is None:
            self._data_task = build_task(self.config)
        return self._data_task

    @classmethod
    def create(cls, config: ExperimentConfig, config_path: Path, seed: int, workdir: Path | None, **kw) -> RunContext:
        if workdir is None:
            workdir = experiment_folder("data", config.experiment, kw.get("overrides", ())) / f"seed-{seed}"
        return cls(config=config, config_path=Path(config_path), seed=seed, workdir=Path(workdir), **kw)

    # -- paths --------------------------------------------------------------
    @property
    def trajectories_path(self) -> Path:
        return self.workdir / "collect" / "trajectories.parquet"

    @property
    def model_path(self) -> Path:
        return self.workdir / "identify" / "model.npz"

    @property
    def scenarios_path(self) -> Path:
        return self.workdir / "scenarios" / "scenarios.npz"

    def refined_model_path(self, method: str) -> Path:
        return self.workdir / "refine" / method / "model.npz"

    def trace_path(self, method: str) -> Path:
        return self.workdir / "refine" / method / "trace.parquet"

    def metrics_path(self, method: str) -> Path:
        return self.workdir / "evaluate" / method / "metrics.json"

    def rollout_path(self, method: str) -> Path:
        return self.workdir / "evaluate" / method / "rollout.parquet"

    def require(self, path: Path, stage: str) -> dict:
        """``require_artifact`` for an input of this run; a missing one names the earliest stage that has not run.

        Instead of one stage back per error, the message names the first of collect, identify, build-scenarios,
        refine, evaluate whose output is missing, and the one command that makes everything: ``spc run`` (with
        this run's ``--set`` items). An input made from another config names that command too.
        """
        if path.is_file():
            (own,) = read_manifests([path.parent])  # unreadable: require_artifact names it
            if own is not None and own.get("config_hash") != self.stage_hash(stage):
                upstream = read_manifests(
                    p.parent for p in (self.trajectories_path, self.model_path, self.scenarios_path)
                )
                earliest, why = self.earliest_changed(stage, [*upstream, own]) or (stage, self.why_changed(own, stage))
                raise StaleArtifactError(
                    f"{path}: was made with other settings ({why}); the earliest stage they change is {earliest}: "
                    f"rerun `{self.command(earliest)}`, or `{self.run_command()}` for every stage"
                )
            return require_artifact(path, self.stage_hash(stage), self.command(stage))
        chain = [
            ("collect", self.trajectories_path),
            ("identify", self.model_path),
            ("build-scenarios", self.scenarios_path),
            ("refine", path if stage == "refine" else None),
            ("evaluate", path if stage == "evaluate" else None),
        ]
        earliest = next(name for name, out in chain if out is not None and not out.is_file())
        raise ArtifactError(
            f"{path}: missing; the earliest stage not run for this seed is {earliest} (`{self.command(earliest)}`); "
            f"`{self.run_command()}` runs them all"
        )

    def run_command(self) -> str:
        """The one ``spc run`` that makes every stage of this run (its run directory and ``--set`` items)."""
        sets = set_options(self.overrides)
        if self.workdir.name == f"seed-{self.seed}" and self.workdir.parent.name == self.config.experiment:
            root = self.workdir.parent.parent  # the layout spc run writes: <data-root>/<experiment>/seed-<s>
            where = "" if root == Path("data") else f" --data-root {root}"
            return f"spc run --config {self.config_path} --seeds {self.seed}{where}{sets}"
        return f"spc run --config {self.config_path} --seed {self.seed} --workdir {self.workdir}{sets}"

    def command(self, stage: str) -> str:
        """The command that makes ``stage``'s output of this run (with this run's ``--set`` items)."""
        return f"spc {stage} --config {self.config_path} --seed {self.seed} --workdir {self.workdir}" + set_options(
            self.overrides
        )

    def write_manifest(
        self, directory: Path, stage: str, inputs: list[Path], outputs: list[Path], wall_time_s: float, extra=None
    ) -> dict:
        """``manifest.json`` of one stage output of this run: the hash and values of the config fields the stage reads,
        the plugin's source (its hash, folder and files), seed, ``--set`` overrides, hashes, time."""
        provenance = {"overrides": list(self.overrides), "reads": self.stage_values(stage)}
        if (source := self.source_record(stage)) is not None:
            provenance["source"] = source
        return write_manifest(
            directory,
            stage,
            self.stage_hash(stage),
            self.seed,
            inputs,
            outputs,
            wall_time_s,
            {**provenance, **(extra or {})},
        )

    # -- logging ------------------------------------------------------------
    def log(self, message: str) -> None:
        """One summary line (per stage, or per method of a stage) on stderr, so stdout stays clean for data."""
        if not self.quiet:
            print(f"[{self.config.experiment} seed {self.seed}] {message}", file=sys.stderr, flush=True)

    def progress(self, label: str, total: int) -> Progress:
        """A progress bar of ``total`` steps on stderr (none with ``--quiet``, or off a terminal)."""
        return Progress(label, total, quiet=self.quiet)

    def detail(self, message: str) -> None:
        """A line beyond the one summary per method: only on a terminal (logs of CI and pipes stay one per method)."""
        if sys.stderr.isatty():
            self.log(message)

    # -- up-to-date check ---------------------------------------------------
    def up_to_date(self, stage: str, outputs: list[Path], inputs: list[Path]) -> bool:
        """True when every output of ``stage`` exists and its manifest matches the config fields the stage reads,
        the plugin's source, the package's code and these inputs; or when another run of this seed in the
        experiment's folder made the same outputs from the same inputs (a ``--set`` of a later stage's field, a
        sweep's other tasks): they are copied here, their manifests naming this run's inputs, its ``--set`` items
        and where they were made (``reused_from``), so a stage is never computed twice."""
        if self.force:
            return False
        record = {"config_hash": self.stage_hash(stage), "seed": self.seed, "code_hash": code_hash()}
        made_in = first_made(self._runs_of_seed(), self.workdir, outputs, record, inputs, list(self.overrides))
        if made_in is None:
            return False
        if made_in == self.workdir:
            now = time.time()
            for p in [*outputs, outputs[0].parent / MANIFEST]:
                os.utime(p, (now, now))  # so make sees the skipped stage as fresh
        else:
            self.log(f"{stage}: made as in {made_in}, reused")
        return True

    def _runs_of_seed(self) -> Iterator[Path]:
        """This run folder, then the other run folders of this seed in the experiment's folder: the config as
        written, its ``--set`` runs and its sweeps' tasks (``<experiment>/**/seed-<s>``), searched for only when
        the caller reads past this run."""
        yield self.workdir
        here = Path(os.path.abspath(self.workdir))
        top = next((p for p in here.parents if p.name == self.config.experiment), None)
        if top is not None:
            yield from (p for p in sorted(top.rglob(f"seed-{self.seed}")) if p.is_dir() and p != here)

    def rng(self, stream: str) -> np.random.Generator:
        return rng_stream(self.seed, stream)


def worker_context(ctx: RunContext) -> RunContext:
    """A copy of the run's context for the rounding probe's worker process (no task built yet, nothing printed)."""
    return RunContext(
        config=ctx.config,
        config_path=ctx.config_path,
        seed=ctx.seed,
        workdir=ctx.workdir,
        quiet=True,
        overrides=ctx.overrides,
    )


def check_method_names(requested: list[str], known: list[str], field: str) -> None:
    """Every ``--method`` must be one the config produces: an unknown name is an error, never a guess."""
    unknown = [m for m in requested if m not in known]
    if unknown:
        raise ConfigError(
            f"--method: got {unknown[0]!r}; expected one of the config's {field} (and their readings): {', '.join(known)}"
        )


def rng_stream(seed: int, stream: str) -> np.random.Generator:
    """An independent, reproducible Generator per (seed, named stream)."""
    return np.random.default_rng([seed, zlib.crc32(stream.encode())])


@dataclass(frozen=True)
class Trajectories:
    """Collected data as arrays: X (N, T+1, n) plant states, U (N, T, m), R (N, T+1, n) references, is_train (N,)."""

    X: np.ndarray
    U: np.ndarray
    R: np.ndarray
    is_train: np.ndarray

    def split(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mask = self.is_train if name == "train" else ~self.is_train
        return self.X[mask], self.U[mask], self.R[mask]


def trajectories_frame(X: np.ndarray, U: np.ndarray, is_train: np.ndarray, R: np.ndarray | None = None) -> pd.DataFrame:
    """Long format of docs/design.md §3: one row per (traj, t); u is NaN on the last step; r only for tracking tasks."""
    N, T1, n = X.shape
    m = U.shape[2]
    Upad = np.concatenate([U, np.full((N, 1, m), np.nan)], axis=1)
    frame = pd.DataFrame(
        {
            "traj": np.repeat(np.arange(N), T1),
            "split": np.repeat(np.where(is_train, "train", "test"), T1),
            "t": np.tile(np.arange(T1), N),
        }
    )
    for j in range(n):
        frame[f"x{j}"] = X[:, :, j].ravel()
    for j in range(m):
        frame[f"u{j}"] = Upad[:, :, j].ravel()
    if R is not None:
        for j in range(n):
            frame[f"r{j}"] = R[:, :, j].ravel()
    return frame


def load_trajectories(ctx: RunContext) -> Trajectories:
    """Read and check collect/trajectories.parquet."""
    path = ctx.trajectories_path
    ctx.require(path, "collect")
    n, m, _ = ctx.config.dims
    xcols = [f"x{j}" for j in range(n)]
    ucols = [f"u{j}" for j in range(m)]
    rcols = [f"r{j}" for j in range(n)] if ctx.config.system_kind.tracks_reference else []
    frame = read_parquet(path, ["traj", "split", "t", *xcols, *ucols, *rcols]).sort_values(["traj", "t"])
    N = frame["traj"].nunique()
    T1 = ctx.config.data.horizon + 1
    if len(frame) != N * T1:
        raise ArtifactError(f"{path}: expected {T1} steps per trajectory, got {len(frame)} rows for {N} trajectories")
    X = frame[xcols].to_numpy().reshape(N, T1, n)
    U = frame[ucols].to_numpy().reshape(N, T1, m)[:, :-1]
    R = frame[rcols].to_numpy().reshape(N, T1, n) if rcols else np.zeros_like(X)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U)) and np.all(np.isfinite(R))):
        raise DataError(f"{path}: states or inputs contain NaN or Inf (u may be NaN only on the last step)")
    is_train = frame.groupby("traj")["split"].first().to_numpy() == "train"
    return Trajectories(X=X, U=U, R=R, is_train=is_train)


def load_model(ctx: RunContext, path: Path, stage: str) -> dict[str, np.ndarray]:
    """A checked model.npz (θ, names, and DiffCtrl's weight diagonals when present)."""
    ctx.require(path, stage)
    p = ctx.config.dims[2]
    return read_npz(path, {"theta": (p,), "names": (p,)})


def load_theta(ctx: RunContext, path: Path, stage: str) -> np.ndarray:
    return load_model(ctx, path, stage)["theta"]


def load_scenarios(ctx: RunContext) -> tuple[ScenarioSet, np.ndarray, np.ndarray]:
    """(scenarios, theta0, theta_emp) from scenarios/scenarios.npz."""
    path = ctx.scenarios_path
    ctx.require(path, "build-scenarios")
    n, _, p = ctx.config.dims
    arrays = read_npz(
        path,
        {"W": (None, ctx.config.data.horizon, n), "x0": (None, n), "theta0": (p,), "theta_emp": (p,)},
    )
    return ScenarioSet(x0=arrays["x0"], W=arrays["W"]), arrays["theta0"], arrays["theta_emp"]


def deployment_scenarios(ctx: RunContext):
    """Fresh deployment scenarios of Definition 1 (None when the system has no truth).

    Drawn from their own RNG stream, independent of the training data; the
    refine stage uses the same draw for its V(θ^(k)) diagnostics.
    """
    return ctx.task.deployment_scenarios(ctx.rng("deploy"))
