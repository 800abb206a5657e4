"""The appendix of each method with a sweep (CW-Reg's λ, PC-DiffCtrl's ε). Pure: a report context in, lines out."""

from __future__ import annotations

from collections.abc import Mapping

from ...methods import parse_method
from ..context import ReportContext
from ..labels import method_label
from ..tables import summary_cell

__all__ = ["sweep_section"]


def sweep_section(ctx: ReportContext, metrics: Mapping[str, str]) -> list[str]:
    """One appendix table per method with a sweep, the config's value among its points, in ``metrics`` ({metric:
    its column's label}); a point whose result does not count on some seed is marked ‡."""
    cfg, data = ctx.cfg, ctx.data
    results, overrides = data.results, data.cells
    out = []
    for method in cfg.refine.methods:
        points = [m for m in cfg.sweep_points if parse_method(m).base == method]
        if not points:
            continue
        symbol, value, _ = cfg.refine.sweep_of(method)
        rows = sorted([(value, method), *[(parse_method(m).lam, m) for m in points]])
        head = f"| {symbol} | " + " | ".join(metrics.values()) + " |"
        out += [
            f"## Appendix: {method_label(method)} {symbol} sweep (nominal condition)",
            "",
            head,
            "|---|" + "---|" * len(metrics),
        ]
        marks = data.marks([name for _, name in rows])
        for point, name in rows:
            cells = []
            for metric in metrics:
                r = results[(results.method == name) & (results.metric == metric)]
                cells.append(overrides.get((name, metric)) or summary_cell(r))
            out.append(f"| {point:g}{marks.get(name, '')} | " + " | ".join(cells) + " |")
        out += data.mark_note(marks, [name for _, name in rows])
        out.append("")
    return out
