"""The numbers of a report over seeds: results.csv rows and the gap closed. Pure: frames in, frames out."""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["aggregate", "gap_closed"]


def aggregate(per_seed: pd.DataFrame) -> pd.DataFrame:
    """Long per-seed frame (seed, method, metric, value) -> results.csv rows (method, metric, mean, std, n_seeds,
    median): the sample std (ddof 1) over the seeds with a value, 0 for one seed."""
    g = per_seed.groupby(["method", "metric"], sort=False)["value"]
    out = g.agg(
        mean="mean",
        std=lambda v: float(np.std(v.dropna(), ddof=1)) if v.count() > 1 else 0.0,
        n_seeds="count",
        median="median",
    )
    return out.reset_index()


def gap_closed(baseline: pd.Series, method: pd.Series, reference: pd.Series) -> pd.Series:
    """``(M_base − M_method) / (M_base − M_ref)`` per seed; NaN where M_base ≤ M_ref (no gap to close).

    1 means the method reached the reference, 0 that it did no better than the baseline, < 0 worse.
    """
    gap = baseline - reference
    return ((baseline - method) / gap).where(gap > 0)
