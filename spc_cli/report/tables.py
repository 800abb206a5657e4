"""The report's markdown tables: methods by metrics, Table I's shape (ours and the paper's), and methods by
evaluation conditions. Pure: results.csv rows in, markdown out."""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd

from ..methods import parse_method
from .formatting import format_gap_summary, format_median_iqr, format_number
from .labels import DIAGNOSTIC_LABELS, METHOD_LABELS, METRIC_LABELS, method_label

__all__ = [
    "Cells",
    "PAPER_TABLE_I",
    "TABLE_I_METRICS",
    "OUR_TABLE_METRICS",
    "TABLE_I_METHODS",
    "metrics_table",
    "summary_cell",
    "paper_column",
    "table_one",
    "paper_table_one",
    "condition_table",
    "diagnostics_table",
]

#: a table's overrides of its cells: {(controller, metric): text} (a diverged seed's count, a gap closed's n/a
#: with its reason), computed by the report's sections from the per-seed numbers
Cells = Mapping[tuple[str, str], str]


def metrics_table(
    results: pd.DataFrame,
    methods: list[str],
    metrics: list[str],
    marks: Mapping[str, str] | None = None,
    cells: Cells | None = None,
) -> str:
    """Markdown table: methods as rows, metrics as columns, the median [interquartile range] over seeds.

    ``marks``: a suffix of a method's label (:data:`NOT_COUNTED_MARK`); ``cells``: text in place of a cell.
    """
    marks, cells = marks or {}, cells or {}
    head = "| method | " + " | ".join(METRIC_LABELS.get(m, m) for m in metrics) + " |"
    sep = "|---|" + "---|" * len(metrics)
    rows = [head, sep]
    for method in methods:
        row = []
        for metric in metrics:
            r = results[(results.method == method) & (results.metric == metric)]
            row.append(cells.get((method, metric)) or summary_cell(r, metric))
        rows.append(f"| {method_label(method)}{marks.get(method, '')} | " + " | ".join(row) + " |")
    return "\n".join(rows)


def summary_cell(r: pd.DataFrame, metric: str = "") -> str:
    """One table cell from a results.csv row: the median [interquartile range] over seeds, the gap closed's with
    its seed count; ``n/a`` without a row."""
    if not len(r):
        return "n/a"
    median, q1, q3, n = (float(r[c].iloc[0]) for c in ("median", "q1", "q3", "n_seeds"))
    if metric == "gap_closed":
        return format_gap_summary(median, q1, q3, int(n))
    return format_median_iqr(median, q1, q3, int(n))


#: Table I of the paper (mean, std over 3 seeds), quoted for comparison only; never used as a result.
PAPER_TABLE_I = {
    "rmse": {
        "tpc": (0.199, 0.008),
        "cw-reg": (0.376, 0.015),
        "diffctrl": (0.084, 0.007),
        "f-spc": (0.073, 0.005),
        "u-spc": (0.060, 0.004),
    },
    "cl_cost": {
        "tpc": (28.7, 1.2),
        "cw-reg": (35.4, 1.8),
        "diffctrl": (19.2, 0.9),
        "f-spc": (18.1, 0.7),
        "u-spc": (16.5, 0.6),
    },
    "control_effort": {
        "tpc": (44.8, 0.9),
        "cw-reg": (37.2, 1.1),
        "diffctrl": (42.1, 0.8),
        "f-spc": (43.3, 0.7),
        "u-spc": (41.6, 0.6),
    },
    "pred_mse": {
        "tpc": (0.0015, 0.0002),
        "cw-reg": (0.0021, 0.0003),
        "diffctrl": (0.0028, 0.0003),
        "f-spc": (0.0024, 0.0002),
        "u-spc": (0.0026, 0.0003),
    },
}

TABLE_I_METRICS = {"rmse": "RMSE (m)", "cl_cost": "CL cost", "control_effort": "Ctrl eff.", "pred_mse": "Pred MSE"}

#: the rows of our Table I: the paper's metrics plus the share of the gap to the physics prior closed
OUR_TABLE_METRICS = {**TABLE_I_METRICS, "gap_closed": "gap closed (RMSE, median)"}

#: Table I's columns: the paper gives F-SPC and U-SPC the wind preview ("injects a preview of the estimated
#: wind disturbance into the position-level prediction model and the feedforward tilt reference")
TABLE_I_METHODS = ["tpc", "cw-reg", "diffctrl", "f-spc+preview", "u-spc+preview"]


def paper_column(method: str) -> str:
    """The key of a Table I column in PAPER_TABLE_I (the paper names its SPC columns without the preview)."""
    return method.partition("+")[0]


def table_one(
    results: pd.DataFrame,
    methods: list[str],
    marks: Mapping[str, str] | None = None,
    cells: Cells | None = None,
) -> str:
    """Markdown table shaped like Table I: metrics as rows, methods as columns, median [interquartile range] ('not run' if absent);
    ``marks`` and ``cells`` as in :func:`metrics_table`."""
    marks, overrides = marks or {}, cells or {}
    head = "| metric | " + " | ".join(method_label(m) + marks.get(m, "") for m in methods) + " |"
    rows = [head, "|---|" + "---|" * len(methods)]
    for metric, label in OUR_TABLE_METRICS.items():
        if metric == "gap_closed" and not (results.metric == "gap_closed").any():
            continue
        row = []
        for method in methods:
            r = results[(results.method == method) & (results.metric == metric)]
            row.append(
                overrides.get((method, metric))
                or (summary_cell(r, metric) if len(r) else ("n/a" if metric == "gap_closed" else "not run"))
            )
        rows.append(f"| {label} | " + " | ".join(row) + " |")
    return "\n".join(rows)


def paper_table_one() -> str:
    """The paper's Table I (:data:`PAPER_TABLE_I`) in markdown, its SPC columns named as the paper names them."""
    methods = TABLE_I_METHODS
    rows = [
        "| metric (paper) | " + " | ".join(METHOD_LABELS[paper_column(m)] for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for metric, label in TABLE_I_METRICS.items():
        rows.append(
            f"| {label} | "
            + " | ".join(
                f"{PAPER_TABLE_I[metric][paper_column(m)][0]:g} ± {PAPER_TABLE_I[metric][paper_column(m)][1]:g}"
                for m in methods
            )
            + " |"
        )
    return "\n".join(rows)


def condition_table(
    results: pd.DataFrame,
    methods: list[str],
    conditions: list[str],
    metric: str = "rmse",
    marks: Mapping[str, str] | None = None,
    cells: Cells | None = None,
) -> str:
    """Markdown table: methods as rows, evaluation conditions as columns (``metric@condition``); ``marks`` and
    ``cells`` as in :func:`metrics_table`."""
    marks, overrides = marks or {}, cells or {}
    rows = ["| method | " + " | ".join(conditions) + " |", "|---|" + "---|" * len(conditions)]
    for method in methods:
        row = []
        for k, cond in enumerate(conditions):
            name = metric if k == 0 else f"{metric}@{cond}"
            r = results[(results.method == method) & (results.metric == name)]
            row.append(overrides.get((method, name)) or summary_cell(r))
        rows.append(f"| {method_label(method)}{marks.get(method, '')} | " + " | ".join(row) + " |")
    return "\n".join(rows)


def diagnostics_table(diag: pd.DataFrame, cols: list[str]) -> list[str]:
    """Mean over seeds per refine method (not the sweep points), columns named in plain words (a column no method
    has is left out)."""
    diag = diag[[parse_method(m).lam is None for m in diag.method]] if len(diag) else diag  # not the sweep points
    cols = [c for c in cols if c in diag.columns and diag[c].notna().any()]
    mean = diag.groupby("method", sort=False)[cols].mean()
    lines = [
        "| method | " + " | ".join(DIAGNOSTIC_LABELS.get(c, c.replace("_", " ")) for c in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for method, row in mean.iterrows():
        lines.append(f"| {method_label(method)} | " + " | ".join(format_number(v) for v in row) + " |")
    return lines
