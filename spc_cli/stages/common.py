"""What every stage shares: the run context, paths, RNG streams, system construction, logging."""

from __future__ import annotations

import os
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..artifacts import MANIFEST, code_hash, read_manifest, read_npz, read_parquet, require_artifact, sha256_file
from ..config import ExperimentConfig, config_hash
from ..errors import ArtifactError, DataError
from ..lq import QuadraticCost
from ..surrogates import ScenarioSet
from ..systems import AR1Disturbance, LinearPlant, full_linear_model
from ..systems.base import AffineParametricModel

__all__ = ["RunContext", "Trajectories", "rng_stream", "build_plant", "build_model", "build_cost"]


@dataclass
class RunContext:
    """One (config, seed, run directory) triple, as every stage receives it."""

    config: ExperimentConfig
    config_path: Path
    seed: int
    workdir: Path
    force: bool = False
    quiet: bool = False
    hash: str = field(init=False)

    def __post_init__(self) -> None:
        self.hash = config_hash(self.config)

    @classmethod
    def create(cls, config: ExperimentConfig, config_path: Path, seed: int, workdir: Path | None, **kw) -> RunContext:
        if workdir is None:
            workdir = Path("data") / config.experiment / f"seed-{seed}"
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

    def command(self, stage: str) -> str:
        return f"spc {stage} --config {self.config_path} --seed {self.seed} --workdir {self.workdir}"

    # -- logging ------------------------------------------------------------
    def log(self, message: str) -> None:
        """Progress and summaries go to stderr, so stdout stays clean for data."""
        if not self.quiet:
            print(f"[{self.config.experiment} seed {self.seed}] {message}", file=sys.stderr, flush=True)

    # -- up-to-date check ---------------------------------------------------
    def up_to_date(self, outputs: list[Path], inputs: list[Path]) -> bool:
        """True when every output exists and its manifest matches this config and these inputs."""
        if self.force or not all(p.is_file() for p in outputs):
            return False
        directory = outputs[0].parent
        try:
            manifest = read_manifest(directory)
        except ArtifactError:
            return False
        if (
            manifest.get("config_hash") != self.hash
            or manifest.get("seed") != self.seed
            or manifest.get("code_hash") != code_hash()
        ):
            return False
        recorded_in = manifest.get("inputs", {})
        if set(recorded_in) != {str(p) for p in inputs}:
            return False
        if any(sha256_file(p) != recorded_in[str(p)] for p in inputs):
            return False
        if any(manifest.get("outputs", {}).get(p.name) != sha256_file(p) for p in outputs):
            return False
        now = time.time()
        for p in [*outputs, directory / MANIFEST]:
            os.utime(p, (now, now))  # so make sees the skipped stage as fresh
        return True

    def rng(self, stream: str) -> np.random.Generator:
        return rng_stream(self.seed, stream)


def rng_stream(seed: int, stream: str) -> np.random.Generator:
    """An independent, reproducible Generator per (seed, named stream)."""
    return np.random.default_rng([seed, zlib.crc32(stream.encode())])


def build_plant(config: ExperimentConfig) -> LinearPlant:
    A, B = config.true_matrices()
    d = config.system.disturbance
    return LinearPlant(
        A=A,
        B=B,
        disturbance=AR1Disturbance(mean=np.array(d.mean, dtype=float), std=d.std, correlation=d.correlation),
        x0_std=config.system.x0_std,
        actuator_lag=config.system.actuator_lag,
    )


def build_model(config: ExperimentConfig) -> AffineParametricModel:
    A, B = config.true_matrices()
    return full_linear_model(*B.shape)


def build_cost(config: ExperimentConfig) -> QuadraticCost:
    return QuadraticCost(*config.weights())


@dataclass(frozen=True)
class Trajectories:
    """Collected data as arrays: X (N, T+1, n), U (N, T, m), is_train (N,)."""

    X: np.ndarray
    U: np.ndarray
    is_train: np.ndarray

    def split(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        mask = self.is_train if name == "train" else ~self.is_train
        return self.X[mask], self.U[mask]


def trajectories_frame(X: np.ndarray, U: np.ndarray, is_train: np.ndarray) -> pd.DataFrame:
    """Long format of DESIGN §3: one row per (traj, t); u is NaN on the last step."""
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
    return frame


def load_trajectories(ctx: RunContext) -> Trajectories:
    """Read and check collect/trajectories.parquet."""
    path = ctx.trajectories_path
    require_artifact(path, ctx.hash, ctx.command("collect"))
    A, B = ctx.config.true_matrices()
    n, m = B.shape
    xcols = [f"x{j}" for j in range(n)]
    ucols = [f"u{j}" for j in range(m)]
    frame = read_parquet(path, ["traj", "split", "t", *xcols, *ucols]).sort_values(["traj", "t"])
    N = frame["traj"].nunique()
    T1 = ctx.config.data.horizon + 1
    if len(frame) != N * T1:
        raise ArtifactError(f"{path}: expected {T1} steps per trajectory, got {len(frame)} rows for {N} trajectories")
    X = frame[xcols].to_numpy().reshape(N, T1, n)
    U = frame[ucols].to_numpy().reshape(N, T1, m)[:, :-1]
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise DataError(f"{path}: states or inputs contain NaN or Inf (u may be NaN only on the last step)")
    is_train = frame.groupby("traj")["split"].first().to_numpy() == "train"
    return Trajectories(X=X, U=U, is_train=is_train)


def load_theta(ctx: RunContext, path: Path, stage: str) -> np.ndarray:
    require_artifact(path, ctx.hash, ctx.command(stage))
    p = build_model(ctx.config).n_params
    return read_npz(path, {"theta": (p,), "names": (p,)})["theta"]


def load_scenarios(ctx: RunContext) -> tuple[ScenarioSet, np.ndarray, np.ndarray]:
    """(scenarios, theta0, theta_emp) from scenarios/scenarios.npz."""
    path = ctx.scenarios_path
    require_artifact(path, ctx.hash, ctx.command("build-scenarios"))
    A, B = ctx.config.true_matrices()
    n, m = B.shape
    p = build_model(ctx.config).n_params
    arrays = read_npz(
        path,
        {"W": (None, ctx.config.data.horizon, n), "x0": (None, n), "theta0": (p,), "theta_emp": (p,)},
    )
    return ScenarioSet(x0=arrays["x0"], W=arrays["W"]), arrays["theta0"], arrays["theta_emp"]


def deployment_scenarios(ctx: RunContext, plant: LinearPlant) -> tuple[np.ndarray, np.ndarray]:
    """Fresh deployment scenarios (x0_dep (N_dep, n), W_true (N_dep, T, n)) of Definition 1.

    Drawn from their own RNG stream, independent of the training data; the
    refine stage uses the same draw for its V(θ^(k)) diagnostics.
    """
    rng = ctx.rng("deploy")
    count = ctx.config.evaluate.n_deploy
    return plant.sample_initial_states(rng, count), plant.sample_disturbances(rng, count, ctx.config.data.horizon)
