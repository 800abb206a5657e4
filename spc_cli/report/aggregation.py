"""The numbers of a report over seeds: results.csv rows and the gap closed. Pure: frames in, frames out."""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["aggregate", "quantile", "quartiles", "gap_closed", "GAP_MIN_SHARE"]

#: the gap closed is undefined (NaN, "n/a") where M_base − M_ref is below this share of |M_base|: dividing by a
#: gap the tables cannot show would print any change as a huge multiple of it
GAP_MIN_SHARE = 1e-3


def _sample_std(values: pd.Series) -> float:
    """The sample std (ddof 1) over the seeds with a value; 0 for one seed; NaN where a value is infinite (a
    diverged evaluation has no spread)."""
    v = values.dropna().to_numpy(dtype=float)
    if v.size <= 1:
        return 0.0
    if not np.isfinite(v).all():
        return float("nan")
    return float(np.std(v, ddof=1))


def quantile(values, q: float) -> float:
    """The ``q`` quantile (linear interpolation, as numpy's default) of the values that are not NaN; a diverged
    value (+inf, or −inf for a gap closed) is the extreme value, and a quantile next to it is that infinity
    (numpy would give NaN)."""
    v = np.sort(np.asarray(values, dtype=float))
    v = v[~np.isnan(v)]
    if not v.size:
        return float("nan")
    position = q * (v.size - 1)
    below, above = v[int(np.floor(position))], v[int(np.ceil(position))]
    if np.isposinf(above) or np.isneginf(below):
        return float(above if np.isposinf(above) else below)
    return float(below + (position - np.floor(position)) * (above - below))


def quartiles(values) -> tuple[float, float, float]:
    """(median, first quartile, third quartile) of the values that are not NaN (:func:`quantile`)."""
    return quantile(values, 0.5), quantile(values, 0.25), quantile(values, 0.75)


def aggregate(per_seed: pd.DataFrame) -> pd.DataFrame:
    """Long per-seed frame (seed, method, metric, value) -> results.csv rows (method, metric, mean, std, n_seeds,
    median, q1, q3): the sample std (ddof 1) over the seeds with a value, 0 for one seed; q1 and q3 the first and
    third quartiles (:func:`quantile`). The report's tables print the median and the interquartile range.

    A diverged evaluation (+inf) is a value: the mean is +inf, the std NaN, the median the middle seed's.
    """
    g = per_seed.groupby(["method", "metric"], sort=False)["value"]
    out = g.agg(
        mean="mean",
        std=_sample_std,
        n_seeds="count",
        median="median",
        q1=lambda v: quantile(v, 0.25),
        q3=lambda v: quantile(v, 0.75),
    )
    return out.reset_index()


def gap_closed(
    baseline: pd.Series, method: pd.Series, reference: pd.Series, min_share: float = GAP_MIN_SHARE
) -> pd.Series:
    """``(M_base − M_method) / (M_base − M_ref)`` per seed; NaN where M_base − M_ref < ``min_share`` × |M_base|
    (no gap to close, or one too small to divide by).

    1 means the method reached the reference, 0 that it did no better than the baseline, < 0 worse (−inf: the
    method diverged).
    """
    gap = baseline - reference
    with np.errstate(invalid="ignore"):
        defined = np.isfinite(gap) & (gap > 0) & (gap >= min_share * baseline.abs())
        return ((baseline - method) / gap).where(defined)
