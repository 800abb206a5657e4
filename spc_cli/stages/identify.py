"""Stage identify: θ_TPC by least squares, eq. (4); write identify/model.npz."""

from __future__ import annotations

import time

import numpy as np

from ..artifacts import write_npz
from ..sysid import least_squares, prediction_mse
from .common import RunContext, load_trajectories

__all__ = ["READS", "run"]

#: the config fields this stage reads (its manifest records them; a test makes every other field unreadable)
READS = ("system", "data", "cost", "evaluate.closed_loop")


def run(ctx: RunContext) -> dict:
    out, src = ctx.model_path, ctx.trajectories_path
    if ctx.up_to_date("identify", [out], [src]):
        ctx.log(f"identify: up to date ({out})")
        return {}
    started = time.perf_counter()
    data = load_trajectories(ctx)
    task = ctx.data_task  # θ_TPC is what this stage makes
    model = task.model
    X_tr, U_tr = task.model_coordinates(*data.split("train"))
    X_te, U_te = task.model_coordinates(*data.split("test"))
    fit = least_squares(model, X_tr, U_tr)
    mse_train = prediction_mse(model, fit.theta, X_tr, U_tr)
    mse_test = prediction_mse(model, fit.theta, X_te, U_te)
    write_npz(out, theta=fit.theta, names=np.array(model.names))
    ctx.write_manifest(
        out.parent,
        "identify",
        [src],
        [out],
        time.perf_counter() - started,
        {"pred_mse_train": mse_train, "pred_mse_test": mse_test, "rank": fit.rank, "n_params": model.n_params},
    )
    ctx.log(
        f"identify: wrote {out} (θ_TPC, p={model.n_params}; one-step MSE train {mse_train:.3g}, test {mse_test:.3g})"
    )
    return {"pred_mse_test": mse_test}
