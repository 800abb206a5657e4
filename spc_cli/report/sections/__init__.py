"""The report's sections: pure builders from the collected per-seed numbers to markdown and named figures.

Nothing here reads or writes a file: the report stage (:mod:`spc_cli.stages.report`) collects the runs'
artifacts through the checked reads, asks the system kind for its report facts, calls :func:`build_report`, and
writes what it returns. Every section takes one :class:`~spc_cli.report.context.ReportContext`; one module per
section or group of sections; this module only re-exports.
"""

from __future__ import annotations

from ..context import ReportContext, gap_reference
from ..data import FIGURE_METHODS, METRICS, TRACKING_METRICS, evaluated, refine_names
from .build import DETAILS, BuiltReport, build_report
from .methods import describe
from .paper import TABLE_I_CLAIMS, table_one_claims
from .probe import rounding_probe_lines
from .summary import INDEX_HEADER, index_row

__all__ = [
    "build_report",
    "BuiltReport",
    "DETAILS",
    "ReportContext",
    "gap_reference",
    "METRICS",
    "TRACKING_METRICS",
    "FIGURE_METHODS",
    "describe",
    "refine_names",
    "evaluated",
    "TABLE_I_CLAIMS",
    "table_one_claims",
    "rounding_probe_lines",
    "INDEX_HEADER",
    "index_row",
]
