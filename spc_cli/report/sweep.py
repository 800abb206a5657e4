"""A sweep's result: its tasks' metrics in long form, and a table per headline metric. Pure: rows in, text out.

:func:`long_form` turns the tasks' rows (one per task: its label, override values, seed, status and metrics) into
``sweep/summary.csv``'s rows, one per (task, controller, metric); :func:`sweep_results` writes ``sweep/results.md``:
a table per metric, a row per override combination, a column per controller, each cell the median over seeds with
its interquartile range and the number of seeds.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .formatting import format_value
from .labels import METRIC_LABELS, method_label

__all__ = ["SWEEP_METRICS", "long_form", "sweep_results"]

#: the headline metrics a sweep's tasks report, per controller (metrics.json's keys)
SWEEP_METRICS = ("deployment_cost", "rmse", "cl_cost")
#: the columns of summary.csv after the override fields
COLUMNS = ("seed", "status", "method", "metric", "value", "error")


def long_form(rows: list[dict], fields: list[str]) -> pd.DataFrame:
    """summary.csv: one row per (task, controller, metric) with the override ``fields`` as columns; a failed task is
    one row with its status and error (no controller, no metric).

    Parameters
    ----------
    rows : one per task: ``label``, ``seed``, ``status``, ``error``, ``values`` ({field: value as in --set}) and
        ``metrics`` ([(controller, metric, value)]).
    """
    records = []
    for row in rows:
        base = {"label": row["label"], **{f: row.get("values", {}).get(f, "") for f in fields}, "seed": row["seed"]}
        metrics = row.get("metrics") or [(None, None, np.nan)]
        for method, metric, value in metrics:
            records.append(
                {
                    **base,
                    "status": row["status"],
                    "method": method,
                    "metric": metric,
                    "value": value,
                    "error": row["error"],
                }
            )
    frame = pd.DataFrame(records, columns=["label", *fields, *COLUMNS])
    return frame.sort_values(["label", "seed"], kind="stable").reset_index(drop=True)


def _cell(values: pd.Series) -> str:
    """The median over seeds, its interquartile range and the seeds: ``12.3 [11.9, 13.0] (3)``."""
    v = values.to_numpy(dtype=float)
    if v.size == 0:
        return "n/a"
    q1, median, q3 = np.percentile(v, [25, 50, 75])
    return f"{format_value(median)} [{format_value(q1)}, {format_value(q3)}] ({v.size})"


def sweep_results(summary: pd.DataFrame, fields: list[str], experiment: str) -> str:
    """results.md of a sweep: a table per metric (rows: the override combinations; columns: the controllers)."""
    ok = summary[summary.status == "ok"]
    failed = summary[summary.status != "ok"].drop_duplicates(["label", "seed"])
    labels = list(dict.fromkeys(summary["label"]))
    lines = [
        f"# {experiment}: sweep",
        "",
        f"{summary.drop_duplicates(['label', 'seed']).shape[0]} tasks over {len(labels)} override combinations; each "
        "cell is the median over seeds [interquartile range] (seeds). A diverged evaluation is the worst value (diverged).",
        "",
    ]
    if len(failed):
        lines += [f"Failed: {len(failed)} tasks ({', '.join(f'{r.label} seed {r.seed}' for r in failed.itertuples())}); "
                  "their errors are in summary.csv.", ""]  # fmt: skip
    methods = list(dict.fromkeys(ok["method"].dropna()))
    names = fields or ["label"]  # a sweep without overrides has one row, its label
    for metric in [m for m in SWEEP_METRICS if m in set(ok["metric"])]:
        rows = ok[ok.metric == metric]
        header = [*names, *(method_label(m) for m in methods)]
        lines += [f"## {METRIC_LABELS.get(metric, metric)}", "", "| " + " | ".join(header) + " |"]
        lines += ["|" + "---|" * len(header)]
        for label in labels:
            here = rows[rows.label == label]
            if here.empty:
                continue
            values = [str(here.iloc[0][f]) for f in names]
            cells = [_cell(here[here.method == m]["value"]) for m in methods]
            lines.append("| " + " | ".join([*values, *cells]) + " |")
        lines.append("")
    return "\n".join(lines)
