"""The whole report: its heading, the sections every report has, and its layout's sections. Pure: the collected
per-seed numbers in, results.md's text, named figure builders and the frames of results.csv out."""

from __future__ import annotations

import re
from collections.abc import Callable
from functools import partial

import pandas as pd

from ...config import ExperimentConfig, set_options
from ...methods import LIPSCHITZ_SUFFIX
from ...report_facts import ReportFacts
from ..context import FigureBuilder, ReportContext
from ..figures import figure_surrogate_and_bound
from .common import has_path
from .methods import methods_section
from .paper import opening_table_one
from .regulation import regulation_sections
from .summary import summary_section
from .tracking import tracking_sections
from .what_counts import what_counts_section

__all__ = ["build_report", "report_text", "LAYOUT_SECTIONS"]

#: each layout (:data:`spc_cli.report_facts.LAYOUTS`): (its opening sections, its sections after Methods)
LAYOUT_SECTIONS: dict[str, tuple[Callable[[ReportContext], list[str]], Callable[[ReportContext], list[str]]]] = {
    "regulation": (lambda ctx: [], regulation_sections),
    "tracking": (opening_table_one, tracking_sections),
}


def build_report(
    cfg: ExperimentConfig,
    facts: ReportFacts,
    collected: tuple,
    command: dict | None = None,
    figures: bool = True,
) -> tuple[str, dict[str, FigureBuilder], pd.DataFrame, pd.DataFrame]:
    """(results.md's text, {figure file name: its builder}, the per-seed rows with the gap closed, results.csv's
    rows) from the collected runs (:func:`spc_cli.stages.report.collect`).

    ``facts``: what the system kind says differently (the report stage asks the kind); ``command``: the regenerate
    command's config_path, run_seeds and overrides. A builder is a function of no arguments that draws its figure
    (drawing is most of a report's time). With ``figures=False`` there are none, and the text has no figure
    section or image links, but one line saying so.
    """
    per_seed, diag, traces, rollouts, thetas, residual_rows = collected
    runs = {"traces": traces, "rollouts": rollouts, "thetas": thetas, "residual_rows": residual_rows}
    ctx = ReportContext.create(cfg, facts, per_seed, diag, runs, **(command or {}))
    text = _linking_drawn_figures(report_text(ctx), ctx.figures)
    if not figures:
        return "\n".join(_without_figures(text)), {}, ctx.data.per_seed, ctx.data.results
    return "\n".join(text), ctx.figures, ctx.data.per_seed, ctx.data.results


def report_text(ctx: ReportContext) -> list[str]:
    """results.md's lines; the sections that draw add their figure builders to ``ctx.figures``."""
    cfg = ctx.cfg
    # Theorem 5's check per method at its converged rule (iter-LS has no surrogate path)
    gradient_paths = {m: t for m, t in ctx.data.traces.items() if has_path(m) and not m.endswith(LIPSCHITZ_SUFFIX)}
    if gradient_paths:  # a run of least-squares methods only has no step-rule path to draw
        ctx.figures["surrogate_and_bound.png"] = partial(
            figure_surrogate_and_bound, gradient_paths, list(ctx.run_seeds)
        )
    opening, body = LAYOUT_SECTIONS[ctx.facts.layout]
    seeds = ctx.run_seeds
    header = [
        f"# {cfg.experiment}: results",
        "",
        *([cfg.description, ""] if cfg.description else []),
        *summary_section(ctx),
        f"Seeds {', '.join(map(str, seeds))} (mean ± sample std over seeds). Regenerate with "
        f"`spc run --config {ctx.config_path} --seeds {','.join(map(str, seeds))}"
        + set_options(ctx.overrides)
        + ("` (or `make reproduce`)." if not ctx.overrides else "`."),
        "",
        *opening(ctx),
        *what_counts_section(ctx),
        *methods_section(ctx),
    ]
    return header + body(ctx)


#: an image line of results.md that shows one of the report's figures: ``![alt](figures/<name>)``
_FIGURE_LINK = re.compile(r"^!\[[^\]]*\]\(figures/([^)\s]+)\)$")


def _linking_drawn_figures(lines: list[str], drawn: dict) -> list[str]:
    """The report's lines without the image links of figures no section drew (a run without a step-rule path has
    no path figures; a link's blank line goes with it), and without a figure section left with no image."""
    kept: list[str] = []
    dropped = False
    for line in lines:
        link = _FIGURE_LINK.match(line)
        if link is not None and link.group(1) not in drawn:
            dropped = True
            continue
        if not (dropped and line == ""):
            kept.append(line)
        dropped = False
    if "## Figures" in kept:
        start = kept.index("## Figures")
        end = next((k for k in range(start + 1, len(kept)) if kept[k].startswith("## ")), len(kept))
        if not any(_FIGURE_LINK.match(line) for line in kept[start:end]):
            del kept[start:end]
    return kept


def _without_figures(lines: list[str]) -> list[str]:
    """The report's lines without its figure section and image links, and one line that says they were left out."""
    kept: list[str] = []
    for line in lines:
        if line == "## Figures" or line.startswith("!["):
            continue
        if line == "" and kept and kept[-1] == "":
            continue
        kept.append(line)
    while kept and kept[-1] == "":
        kept.pop()
    return [*kept, "", "Figures: not drawn in this run (`--no-figures`).", ""]
