"""What several sections share: the ratios and counts over seeds, how runs ended, a diagnostics flag. Pure."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ...methods import METHODS, base_method
from ..counting import lower, stop_summary
from ..data import paired

__all__ = [
    "VISIBLE_CHANGE",
    "has_path",
    "is_set",
    "ratio_summary",
    "mean_ratio",
    "mean_of",
    "stop_counts",
    "path_stops",
]

#: A relative change a reader would see in the tables (they print 3-4 significant digits).
VISIBLE_CHANGE = 1e-3


def has_path(method: str) -> bool:
    """A refine method optimized by a step rule has an objective path to plot and diagnose (iter-LS has not)."""
    return METHODS[base_method(method)].step_rule


def is_set(flag) -> bool:
    """A diagnostics flag that is set (True; not False, None or NaN)."""
    return flag is not None and not (isinstance(flag, float) and np.isnan(flag)) and bool(flag)


def ratio_summary(piv: pd.DataFrame, method: str, baseline: str) -> tuple[float, int, int]:
    """(median over seeds of M_method / M_baseline, seeds where the method is lower, seeds), over the seeds where
    both have a value (in a counted pivot: where both results count)."""
    both = paired(piv, method, baseline)
    if not len(both):
        return np.nan, 0, 0
    ratio = both[method] / both[baseline]
    return float(ratio.median()), int(lower(both[method], both[baseline]).sum()), len(both)


def mean_ratio(piv: pd.DataFrame, a: str, b: str) -> tuple[float, int, int]:
    """(mean of a over mean of b, seeds where a is lower, seeds) over the seeds where both have a value (in a
    counted pivot: where both results count); NaN and 0 seeds where they share none."""
    both = paired(piv, a, b)
    if not len(both):
        return np.nan, 0, 0
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = float(both[a].mean() / both[b].mean())
    return ratio, int(lower(both[a], both[b]).sum()), len(both)


def mean_of(results: pd.DataFrame, method: str, metric: str) -> float:
    """A controller's mean over seeds of one metric (results.csv), NaN where it has none."""
    r = results[(results.method == method) & (results.metric == metric)]
    return float(r["mean"].iloc[0]) if len(r) else np.nan


def stop_counts(dm: pd.DataFrame) -> str:
    """How a method's runs ended over the seeds (:func:`spc_cli.report.stop_summary`)."""
    return stop_summary(dm.stop_reason) if "stop_reason" in dm and len(dm) else "n/a"


def path_stops(diag: pd.DataFrame, methods) -> dict[str, str]:
    """{method: how its runs ended over the seeds} for the methods of a figure (its legend says it)."""
    return {m: stop_counts(diag[diag.method == m]) for m in methods}
