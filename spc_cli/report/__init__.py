"""Tables, figures and the computed prose of a report. Pure: frames in, strings and Figures out.

The modules, by responsibility: :mod:`.labels` (how things are named), :mod:`.formatting` (number formats),
:mod:`.aggregation` (the numbers over seeds), :mod:`.counting` (what counts, and the one tie tolerance),
:mod:`.tables` (markdown tables), :mod:`.figures` (the only one that draws) and :mod:`.sections` (the report's
sections and :func:`~spc_cli.report.sections.build_report`). This module only re-exports their public names.
"""

from __future__ import annotations

from .aggregation import GAP_MIN_SHARE, aggregate, gap_closed
from .context import ReportContext, gap_reference
from .counting import (
    TIE_TOLERANCE,
    counted,
    counted_mask,
    counted_values,
    counts,
    is_refined,
    lower,
    lower_count,
    not_counted_reason,
    numbers_count,
    stop_summary,
    with_evaluation_probe,
)
from .data import ReportData
from .figures import (
    GRID_COLUMNS,
    figure_bias_decomposition,
    figure_deployment_vs_flights,
    figure_paths,
    figure_position_error,
    figure_surrogate_and_bound,
    figure_trajectories,
    method_color,
)
from .formatting import (
    DIVERGED,
    format_change,
    format_gap,
    format_gap_summary,
    format_median_iqr,
    format_number,
    format_ratio,
    format_value,
)
from .labels import METHOD_LABELS, METRIC_LABELS, NOT_COUNTED_MARK, REFERENCE_NOTE, TREATMENT_LABELS, method_label
from .sections import build_report
from .tables import (
    OUR_TABLE_METRICS,
    PAPER_TABLE_I,
    TABLE_I_METHODS,
    TABLE_I_METRICS,
    Cells,
    condition_table,
    metrics_table,
    paper_column,
    paper_table_one,
    table_one,
)

__all__ = [
    "build_report",
    "ReportContext",
    "ReportData",
    "gap_reference",
    "METHOD_LABELS",
    "TREATMENT_LABELS",
    "METRIC_LABELS",
    "REFERENCE_NOTE",
    "NOT_COUNTED_MARK",
    "method_label",
    "method_color",
    "aggregate",
    "gap_closed",
    "GAP_MIN_SHARE",
    "TIE_TOLERANCE",
    "counts",
    "counted",
    "counted_mask",
    "counted_values",
    "is_refined",
    "lower",
    "lower_count",
    "not_counted_reason",
    "numbers_count",
    "with_evaluation_probe",
    "stop_summary",
    "DIVERGED",
    "format_median_iqr",
    "format_number",
    "format_value",
    "format_ratio",
    "format_change",
    "format_gap",
    "format_gap_summary",
    "Cells",
    "metrics_table",
    "PAPER_TABLE_I",
    "TABLE_I_METRICS",
    "OUR_TABLE_METRICS",
    "TABLE_I_METHODS",
    "paper_column",
    "table_one",
    "paper_table_one",
    "condition_table",
    "GRID_COLUMNS",
    "figure_surrogate_and_bound",
    "figure_bias_decomposition",
    "figure_deployment_vs_flights",
    "figure_paths",
    "figure_trajectories",
    "figure_position_error",
]
