"""Stage collect: fly the plant under the data policy; write collect/trajectories.parquet."""

from __future__ import annotations

import time

import control
import numpy as np

from ..artifacts import write_manifest, write_parquet
from ..errors import DataError
from .common import RunContext, build_cost, build_plant, trajectories_frame


def run(ctx: RunContext) -> dict:
    out = ctx.trajectories_path
    if ctx.up_to_date([out], []):
        ctx.log(f"collect: up to date ({out})")
        return {}
    started = time.perf_counter()
    cfg = ctx.config
    plant = build_plant(cfg)
    cost = build_cost(cfg)
    rng = ctx.rng("collect")
    N, T = cfg.data.n_trajectories, cfg.data.horizon
    # data policy: LQR on the true plant plus white excitation (closed-loop data make LS inconsistent)
    K, _, _ = control.dlqr(plant.A, plant.B, cost.Q, cost.R)
    K = np.asarray(K)
    excitation = rng.standard_normal((N, T, plant.input_dim)) * cfg.data.policy.excitation_std
    x0 = plant.sample_initial_states(rng, N)
    W = plant.sample_disturbances(rng, N, T)
    X, U = plant.simulate(x0, lambda t, x: -x @ K.T + excitation[:, t], W)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise DataError("collect: the plant produced NaN or Inf under the data policy")
    is_train = np.zeros(N, dtype=bool)
    is_train[rng.permutation(N)[: cfg.n_train]] = True
    write_parquet(out, trajectories_frame(X, U, is_train))
    write_manifest(
        out.parent,
        "collect",
        ctx.hash,
        ctx.seed,
        [],
        [out],
        started,
        {"n_train": int(is_train.sum()), "n_test": int((~is_train).sum()), "horizon": T},
    )
    ctx.log(f"collect: wrote {out} ({N} trajectories x {T} steps, {int(is_train.sum())} train)")
    return {"n_trajectories": N}
