"""The frames a report reads, and what is computed from them once: the pivots (seed × controller of one metric,
all of them or only the numbers that count), the gap closed, the marks and the tables' own cells.

Pure: frames in, frames out. :class:`ReportData` holds one report's frames; every section reads them through it,
so a pivot is written once and computed once per report.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pandas as pd

from ..methods import split_method
from .aggregation import GAP_MIN_SHARE, aggregate, gap_closed, quartiles
from .counting import counted_mask, is_refined, not_counted_reason
from .formatting import format_gap_summary, format_value
from .labels import NOT_COUNTED_MARK, method_label

__all__ = [
    "METRICS",
    "TRACKING_METRICS",
    "FIGURE_METHODS",
    "ReportData",
    "pivot",
    "counted_pivot",
    "paired",
    "gap_facts",
    "gap_text",
    "refine_names",
    "evaluated",
]

#: the per-seed metrics of a report whose headline is V (a regulation task with a simulable truth)
METRICS = [
    "deployment_cost",
    "V_rel_tpc",
    "V_rel_oracle",
    "cl_cost",
    "rmse",
    "control_effort",
    "pred_mse",
    "n_plant_flights",
]
#: the per-seed metrics of a report without V (a tracking task)
TRACKING_METRICS = ["rmse", "cl_cost", "control_effort", "pred_mse", "n_plant_flights"]

#: controllers drawn in the trajectory figures (the rest are in the tables)
FIGURE_METHODS = (
    "tpc",
    "nominal",
    "cw-reg",
    "diffctrl",
    "f-spc+preview",
    "u-spc+preview",
    "tpc+preview",
    "tpc+dob",
    "nominal+dob",
)


def refine_names(cfg) -> list[str]:
    """The refine artifacts a report reads: every method and its @lipschitz reading (not the λ sweep)."""
    return [m for m in cfg.refine.all_methods if m not in cfg.sweep_points]


def evaluated(cfg) -> list[str]:
    """The config's evaluated methods plus the CW-Reg λ sweep points."""
    return cfg.evaluated_methods


def pivot(per_seed: pd.DataFrame, metric: str) -> pd.DataFrame:
    """seed × controller of one metric."""
    return per_seed[per_seed.metric == metric].pivot(index="seed", columns="method", values="value")


def counted_pivot(per_seed: pd.DataFrame, diag: pd.DataFrame, metric: str) -> pd.DataFrame:
    """seed × controller of one metric, NaN where the controller's result does not count (:func:`counts`)."""
    table = pivot(per_seed, metric)
    if table.empty:
        return table
    mask = counted_mask(diag, table.columns, table.index)
    return table.where(mask.to_numpy())


def paired(piv: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """The seeds where both controllers have a value (in a counted pivot: where both results count)."""
    if a not in piv or b not in piv:
        return pd.DataFrame(columns=[a, b], dtype=float)
    return piv[list(dict.fromkeys([a, b]))].dropna()


def gap_facts(
    per_seed: pd.DataFrame, diag: pd.DataFrame, metric: str, pairs: Mapping[str, tuple[str, str]]
) -> pd.DataFrame:
    """Per seed and controller: (M_TPC − M_method) / (M_TPC − M_ref), the share of the achievable gap closed,
    and why it is undefined where it is (columns seed, method, metric, value, why).

    M is ``metric``; ``pairs`` gives each controller's (baseline, reference) (the system's: the ceiling for V, the
    physics prior with the same disturbance treatment for the RMSE). NaN (n/a) where M_TPC − M_ref < GAP_MIN_SHARE
    × M_TPC (no gap, or one too small to divide by), and where the method's or the reference's result does not count.
    """
    table = pivot(per_seed, metric)
    mask = counted_mask(diag, table.columns, table.index) if not table.empty else pd.DataFrame()
    rows = []
    for method in table.columns:
        pair = pairs.get(method)
        if pair is None or not set(pair) <= set(table.columns):
            continue
        base, ref = pair
        values = gap_closed(table[base], table[method], table[ref])
        for seed, value in values.items():
            gap = table.at[seed, base] - table.at[seed, ref]
            why = ""
            if np.isnan([table.at[seed, base], table.at[seed, ref], table.at[seed, method]]).any():
                why = "no value"
            elif not gap > 0:
                why = "no gap"
            elif np.isnan(value):
                why = f"gap below {GAP_MIN_SHARE:.1%} of {method_label(base)}'s"
            elif not mask.at[seed, ref]:
                why = "reference not counted"
            elif not mask.at[seed, method]:
                why = "not counted"
            rows.append(
                {
                    "seed": seed,
                    "method": method,
                    "metric": "gap_closed",
                    "value": np.nan if why else value,
                    "why": why,
                }
            )
    frame = pd.DataFrame(rows, columns=["seed", "method", "metric", "value", "why"])
    return frame.astype({"seed": per_seed.seed.dtype, "value": float})


def gap_text(facts: pd.DataFrame, method: str) -> str:
    """A controller's gap closed over seeds with its seed count, or n/a with why (``n/a (no gap 3/3)``)."""
    rows = facts[facts.method == method]
    if not len(rows):
        return "n/a"
    values = rows.value.dropna()
    if len(values):
        return format_gap_summary(*quartiles(values), len(values))
    why = Counter(rows.why)
    return "n/a (" + ", ".join(f"{reason} {count}/{len(rows)}" for reason, count in why.items()) + ")"


@dataclass
class ReportData:
    """One report's frames and what is computed from them once.

    Attributes
    ----------
    per_seed : long (seed, method, metric, value), the gap closed rows included; diag : the refine runs'
    diagnostics, one row per (seed, refine method); gaps : the gap closed per seed with why it is undefined
    (:func:`gap_facts`); traces : {refine method: its trace per seed}; rollouts : {controller: the first seed's test
    flights}; thetas : {model: the first seed's θ}; residual_rows : {seed: the largest mean residual per row}.
    """

    per_seed: pd.DataFrame
    diag: pd.DataFrame
    gaps: pd.DataFrame
    traces: dict[str, list[pd.DataFrame]] = field(default_factory=dict)
    rollouts: dict[str, list[pd.DataFrame]] = field(default_factory=dict)
    thetas: dict[str, np.ndarray] = field(default_factory=dict)
    residual_rows: dict[int, list[float] | None] = field(default_factory=dict)
    _pivots: dict[tuple[str, bool], pd.DataFrame] = field(default_factory=dict, repr=False)

    @classmethod
    def build(
        cls,
        per_seed: pd.DataFrame,
        diag: pd.DataFrame,
        metric: str,
        pairs: Mapping[str, tuple[str, str]],
        **runs,
    ) -> ReportData:
        """From the collected per-seed rows (without the gap closed) and diagnostics: the gap closed of ``metric``
        against each controller's (baseline, reference) in ``pairs``, appended to the rows; ``runs``: the traces,
        rollouts, thetas and residual_rows."""
        gaps = gap_facts(per_seed, diag, metric, pairs)
        rows = pd.concat([per_seed, gaps[["seed", "method", "metric", "value"]]], ignore_index=True)
        return cls(per_seed=rows, diag=diag, gaps=gaps, **runs)

    @cached_property
    def results(self) -> pd.DataFrame:
        """results.csv's rows: the per-seed rows over seeds (:func:`aggregate`)."""
        return aggregate(self.per_seed)

    @cached_property
    def seeds(self) -> list:
        """The seeds of the report, ascending."""
        return sorted(self.per_seed.seed.unique())

    def pivot(self, metric: str) -> pd.DataFrame:
        """seed × controller of one metric, every seed (:func:`pivot`; computed once). Not to be modified."""
        return self._pivot(metric, counted=False)

    def counted(self, metric: str) -> pd.DataFrame:
        """seed × controller of one metric where the result counts, NaN elsewhere (:func:`counted_pivot`)."""
        return self._pivot(metric, counted=True)

    def _pivot(self, metric: str, counted: bool) -> pd.DataFrame:
        key = (metric, counted)
        if key not in self._pivots:
            self._pivots[key] = (
                counted_pivot(self.per_seed, self.diag, metric) if counted else pivot(self.per_seed, metric)
            )
        return self._pivots[key]

    @cached_property
    def diag_rows(self) -> dict[tuple[int, str], dict]:
        """{(seed, refine method): its diagnostics row}."""
        diag = self.diag
        return {(int(r["seed"]), str(r["method"])): r for r in diag.to_dict("records")} if len(diag) else {}

    def diag_of(self, method: str) -> pd.DataFrame:
        """The diagnostics rows of one refine method (every seed)."""
        return self.diag[self.diag.method == method]

    def gap_text(self, method: str) -> str:
        """A controller's gap closed over seeds, or n/a with why (:func:`gap_text`)."""
        return gap_text(self.gaps, method)

    @cached_property
    def cells(self) -> dict[tuple[str, str], str]:
        """The tables' cells computed here rather than from results.csv's quartiles: each gap closed with its seed
        count (or why it is n/a), and every metric where a seed diverged (+inf): ``diverged on 1/3 seeds``."""
        cells: dict[tuple[str, str], str] = {}
        values = self.per_seed[self.per_seed.metric != "gap_closed"]
        for (method, metric), group in values.groupby(["method", "metric"], sort=False):
            v = group.value.astype(float)
            diverged = int(np.isposinf(v).sum())
            if not diverged:
                continue
            n = int(v.notna().sum())
            median = float(v.median())
            cells[(method, metric)] = (
                "diverged"
                if diverged == n
                else f"diverged on {diverged}/{n} seeds"
                + (f" (median {format_value(median)})" if np.isfinite(median) else "")
            )
        for method in dict.fromkeys(self.gaps.method):
            cells[(method, "gap_closed")] = self.gap_text(method)
        return cells

    def marks(self, controllers: Iterable[str]) -> dict[str, str]:
        """{controller: ‡} for every controller whose result does not count on at least one seed."""
        controllers = list(dict.fromkeys(controllers))
        if not controllers:
            return {}
        mask = counted_mask(self.diag, controllers, self.seeds)
        return {c: NOT_COUNTED_MARK for c in controllers if not bool(mask[c].all())}

    def not_counted_reasons(self, controllers: Iterable[str]) -> list[str]:
        """Why the results of these controllers do not count, over the seeds (each reason once)."""
        rows = self.diag_rows
        reasons: dict[str, None] = {}
        for controller in controllers:
            if not is_refined(controller):
                continue
            model = split_method(controller)[0]
            for seed in self.seeds:
                why = not_counted_reason(rows.get((int(seed), model)))
                if why:
                    reasons.update(dict.fromkeys(why.split("; ")))
        return list(reasons)

    def no_count_text(self, controller: str) -> str:
        """Why a controller has no result that counts, from its refine runs: ``stopped at its iteration limit``."""
        reasons = self.not_counted_reasons([controller])
        return "; ".join(reasons) if reasons else "not counted"

    def mark_note(
        self, marks: Mapping[str, str], shown: Iterable[str], where: str = "section What counts"
    ) -> list[str]:
        """The footnote of a table whose rows include controllers marked ‡ (none where no row is marked);
        ``where``: where the counted seeds are listed."""
        marked = [c for c in dict.fromkeys(shown) if c in marks]
        if not marked:
            return []
        reasons = self.not_counted_reasons(marked)
        return [
            "",
            f"{NOT_COUNTED_MARK} not counted on at least one seed ({'; '.join(reasons)}): the row shows every seed, "
            f"the win counts, gaps closed and verdicts only the seeds whose result counts ({where}).",
        ]
