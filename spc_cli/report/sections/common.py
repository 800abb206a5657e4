"""What several sections share: the ratios and counts over seeds, how runs ended, a diagnostics flag. Pure."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ...methods import METHODS, base_method
from ..counting import lower, stop_summary
from ..data import paired
from ..labels import REFERENCE_NOTE

__all__ = [
    "VISIBLE_CHANGE",
    "has_path",
    "reference_note",
    "is_set",
    "ratio_summary",
    "median_of",
    "stop_counts",
    "falling_at_budget",
    "path_stops",
]

#: A relative change a reader would see in the tables (they print 3-4 significant digits).
VISIBLE_CHANGE = 1e-3


def reference_note(controllers) -> list[str]:
    """The † note and a blank line where one of ``controllers`` is a reference (nothing elsewhere)."""
    if any(METHODS[base_method(m)].reference for m in controllers if base_method(m) in METHODS):
        return [REFERENCE_NOTE, ""]
    return []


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
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = both[method] / both[baseline]
    return float(ratio.median()), int(lower(both[method], both[baseline]).sum()), len(both)


def median_of(results: pd.DataFrame, method: str, metric: str) -> float:
    """A controller's median over seeds of one metric (results.csv), NaN where it has none."""
    r = results[(results.method == method) & (results.metric == metric)]
    return float(r["median"].iloc[0]) if len(r) else np.nan


#: the stops at a budget: a path that was still falling there would have gone further
BUDGET_STOPS = ("iteration-limit", "evaluation-limit")


def falling_at_budget(dm: pd.DataFrame) -> int:
    """The runs of a method that stopped at a budget while its objective was still falling (a converged or
    stationary run is never one, whatever its last iterations did)."""
    if "surrogate_still_falling" not in dm or "stop_reason" not in dm:
        return 0
    falling = dm.surrogate_still_falling.map(is_set).astype(bool)
    return int((falling & dm.stop_reason.astype(str).isin(BUDGET_STOPS)).sum())


def stop_counts(dm: pd.DataFrame) -> str:
    """How a method's runs ended over the seeds (:func:`spc_cli.report.stop_summary`)."""
    return stop_summary(dm.stop_reason) if "stop_reason" in dm and len(dm) else "n/a"


def path_stops(diag: pd.DataFrame, methods) -> dict[str, str]:
    """{method: how its runs ended over the seeds} for the methods of a figure (its legend says it)."""
    return {m: stop_counts(diag[diag.method == m]) for m in methods}
