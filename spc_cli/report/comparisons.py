"""The report's one table of typed facts: every comparison its first screen states, with the statistic, the
baseline, the seeds it counted and whether the difference is beyond noise. Pure: frames in, facts out.

One statistic per kind of claim: a controller against a baseline is the **median over seeds** of the per-seed
ratio M_controller / M_baseline with its **interquartile range**, the **per-seed count** of seeds where it is
lower (by more than :data:`~spc_cli.report.counting.TIE_TOLERANCE`), and a one-sided **Wilcoxon signed-rank**
test of "lower" on the paired per-seed log ratios (scipy.stats.wilcoxon). Only the seeds where both results'
numbers count enter. A seed is the unit of replication (a fresh data set, fresh scenarios): with n seeds the
smallest p the exact test can give is 2⁻ⁿ, so 3 seeds can never show a difference beyond noise.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy.stats import wilcoxon

from .aggregation import quartiles
from .counting import lower
from .data import ReportData, paired

__all__ = ["NOISE_LEVEL", "Comparison", "compare", "comparisons_frame", "wilcoxon_lower_p"]

#: a "lower than" is beyond noise when the paired test's p is below this
NOISE_LEVEL = 0.05


@dataclass(frozen=True)
class Comparison:
    """One controller against one baseline in one metric, over the seeds where both results' numbers count.

    Attributes
    ----------
    controller, baseline, metric : what is compared, against what, in what (a per_seed.csv metric).
    seeds : the seeds where both numbers count (the pairs); n_seeds : the report's seeds.
    median, q1, q3 : the median and quartiles over ``seeds`` of the per-seed ratio M_controller / M_baseline.
    value_median, value_q1, value_q3 : the same of M_controller itself over ``seeds``.
    lower : the seeds where the controller is lower (:func:`~spc_cli.report.counting.lower`).
    p_value : the one-sided paired test of "lower" (:func:`wilcoxon_lower_p`); NaN where every pair ties.
    gap_median, gap_q1, gap_q3, gap_n : the gap closed over the seeds where it is defined (NaN and 0 elsewhere).
    """

    controller: str
    baseline: str
    metric: str
    seeds: tuple[int, ...]
    n_seeds: int
    median: float
    q1: float
    q3: float
    value_median: float
    value_q1: float
    value_q3: float
    lower: int
    p_value: float
    gap_median: float
    gap_q1: float
    gap_q3: float
    gap_n: int

    @property
    def n(self) -> int:
        """The seeds compared (both numbers count)."""
        return len(self.seeds)

    @property
    def beyond_noise(self) -> bool:
        """Whether the controller is lower beyond noise (p < :data:`NOISE_LEVEL`)."""
        return bool(np.isfinite(self.p_value) and self.p_value < NOISE_LEVEL)


def wilcoxon_lower_p(values: np.ndarray, baseline: np.ndarray) -> float:
    """One-sided Wilcoxon signed-rank p of "values lower than baseline", paired, on the log ratios.

    Parameters
    ----------
    values, baseline : (n,) the paired positive per-seed values (+inf: a diverged evaluation, the worst value).

    Returns
    -------
    p : the test's p (exact where scipy can, for n ≤ 50 without tied magnitudes); NaN where every pair ties
        (within TIE_TOLERANCE, or both diverged), so there is nothing to test.
    """
    values, baseline = np.asarray(values, dtype=float), np.asarray(baseline, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_ratio = np.log(values / baseline)
    tie = ~np.asarray(lower(values, baseline)) & ~np.asarray(lower(baseline, values))
    differences = log_ratio[~tie & ~np.isnan(log_ratio)]
    if not differences.size:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # scipy's normal approximation with infinite ranks
        return float(wilcoxon(differences, alternative="less", zero_method="wilcox").pvalue)


def compare(data: ReportData, metric: str, controller: str, baseline: str) -> Comparison:
    """The facts of ``controller`` against ``baseline`` in ``metric`` over the seeds where both numbers count."""
    both = paired(data.counted(metric), controller, baseline)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = both[controller] / both[baseline]
    gaps = data.gaps
    gap = gaps.loc[gaps.method == controller, "value"].dropna() if controller != baseline else pd.Series([])
    gap_median, gap_q1, gap_q3 = quartiles(gap)
    median, q1, q3 = quartiles(ratio)
    value_median, value_q1, value_q3 = quartiles(both[controller])
    return Comparison(
        controller=controller,
        baseline=baseline,
        metric=metric,
        seeds=tuple(int(s) for s in both.index),
        n_seeds=len(data.seeds),
        median=median,
        q1=q1,
        q3=q3,
        value_median=value_median,
        value_q1=value_q1,
        value_q3=value_q3,
        lower=int(lower(both[controller], both[baseline]).sum()),
        p_value=wilcoxon_lower_p(both[controller].to_numpy(), both[baseline].to_numpy())
        if controller != baseline
        else float("nan"),
        gap_median=gap_median,
        gap_q1=gap_q1,
        gap_q3=gap_q3,
        gap_n=len(gap),
    )


def comparisons_frame(comparisons: list[Comparison], symbol: str) -> pd.DataFrame:
    """headline.csv: one row per comparison, its seeds as ``0;1;2``, and the headline metric's ``symbol`` (V,
    RMSE) on every row."""
    rows = [{**asdict(c), "seeds": ";".join(map(str, c.seeds)), "symbol": symbol} for c in comparisons]
    columns = [*Comparison.__dataclass_fields__, "symbol"]
    return pd.DataFrame(rows, columns=columns)
