"""Stage collect: fly the plant under the data policy; write collect/trajectories.parquet."""

from __future__ import annotations

import time

import numpy as np

from ..artifacts import write_parquet
from ..errors import DataError
from .common import RunContext, trajectories_frame

__all__ = ["READS", "run"]

#: the config fields this stage reads (its manifest records them; a test makes every other field unreadable)
READS = ("system", "data", "cost", "evaluate.closed_loop")


def run(ctx: RunContext) -> dict:
    out = ctx.trajectories_path
    if ctx.up_to_date("collect", [out], []):
        ctx.log(f"collect: up to date ({out})")
        return {}
    started = time.perf_counter()
    cfg = ctx.config
    rng = ctx.rng("collect")
    N, T = cfg.data.n_trajectories, cfg.data.horizon
    ctx.detail(f"collect: flying {N} trajectories x {T} steps")
    X, U, R = ctx.data_task.collect(rng, N)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise DataError("collect: the plant produced NaN or Inf under the data policy")
    is_train = np.zeros(N, dtype=bool)
    is_train[rng.permutation(N)[: cfg.n_train]] = True
    tracking = cfg.system_kind.tracks_reference
    write_parquet(out, trajectories_frame(X, U, is_train, R if tracking else None))
    ctx.write_manifest(
        out.parent,
        "collect",
        [],
        [out],
        time.perf_counter() - started,
        {"n_train": int(is_train.sum()), "n_test": int((~is_train).sum()), "horizon": T},
    )
    ctx.log(f"collect: wrote {out} ({N} trajectories x {T} steps, {int(is_train.sum())} train)")
    return {"n_trajectories": N}
