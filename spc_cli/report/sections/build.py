"""The whole report: results.md (its first screen: the headline table and at most five findings) and details.md
(the sections every report has, and its layout's). Pure: the collected per-seed numbers in, the two texts, named
figure builders and the frames of results.csv and headline.csv out."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import pandas as pd

from ...config import ExperimentConfig, set_options
from ...methods import LIPSCHITZ_SUFFIX
from ...report_facts import ReportFacts
from ..comparisons import comparisons_frame
from ..context import FigureBuilder, ReportContext
from ..figures import figure_surrogate_and_bound
from .common import has_path
from .methods import methods_section
from .paper import table_one_beside_the_paper, table_one_claims_section
from .regulation import regulation_sections
from .summary import FirstScreen, first_screen
from .tracking import tracking_sections
from .what_counts import what_counts_section

__all__ = ["BuiltReport", "build_report", "results_text", "details_text", "LAYOUT_SECTIONS", "DETAILS"]

#: each layout (:data:`spc_cli.report_facts.LAYOUTS`): (its headline table, its detail sections before the
#: common ones, its detail sections after Methods)
LAYOUT_SECTIONS: dict[
    str,
    tuple[
        Callable[[ReportContext], list[str]],
        Callable[[ReportContext], list[str]],
        Callable[[ReportContext], list[str]],
    ],
] = {
    "regulation": (lambda ctx: [], lambda ctx: [], regulation_sections),
    "tracking": (table_one_beside_the_paper, table_one_claims_section, tracking_sections),
}

#: the file of everything after the first screen, beside results.md
DETAILS = "details.md"


@dataclass(frozen=True)
class BuiltReport:
    """One report: ``results`` (results.md: its first screen), ``details`` (details.md: everything else),
    ``figures`` ({file name: its builder}), ``per_seed`` (the per-seed rows with the gap closed), ``summary``
    (results.csv's rows) and ``headline`` (headline.csv: the facts of every number on the first screen)."""

    results: str
    details: str
    figures: dict[str, FigureBuilder]
    per_seed: pd.DataFrame
    summary: pd.DataFrame
    headline: pd.DataFrame


def build_report(
    cfg: ExperimentConfig,
    facts: ReportFacts,
    collected: tuple,
    command: dict | None = None,
    figures: bool = True,
) -> BuiltReport:
    """The report of the collected runs (:func:`spc_cli.stages.report.collect`).

    ``facts``: what the system kind says differently (the report stage asks the kind); ``command``: the regenerate
    command's config_path, run_seeds and overrides. A builder is a function of no arguments that draws its figure
    (drawing is most of a report's time). With ``figures=False`` there are none, and the details have no figure
    section or image links, but one line saying so.
    """
    per_seed, diag, traces, rollouts, thetas, residual_rows = collected
    runs = {"traces": traces, "rollouts": rollouts, "thetas": thetas, "residual_rows": residual_rows}
    ctx = ReportContext.create(cfg, facts, per_seed, diag, runs, **(command or {}))
    screen = first_screen(ctx, LAYOUT_SECTIONS[ctx.facts.layout][0](ctx))
    details = _linking_drawn_figures(details_text(ctx, screen), ctx.figures)
    if not figures:
        details, ctx.figures = _without_figures(details), {}
    return BuiltReport(
        results="\n".join(results_text(ctx, screen)),
        details="\n".join(details),
        figures=ctx.figures,
        per_seed=ctx.data.per_seed,
        summary=ctx.data.results,
        headline=comparisons_frame(screen.comparisons, ctx.symbol),
    )


def _regenerate(ctx: ReportContext) -> str:
    """The one command that regenerates this report."""
    seeds = ctx.run_seeds
    return f"`spc run --config {ctx.config_path} --seeds {','.join(map(str, seeds))}" + set_options(ctx.overrides) + "`"


def results_text(ctx: ReportContext, screen: FirstScreen) -> list[str]:
    """results.md's lines: the heading, the first screen and the link to the details."""
    cfg, seeds = ctx.cfg, ctx.run_seeds
    return [
        f"# {cfg.experiment}: results",
        "",
        *([cfg.description, ""] if cfg.description else []),
        *screen.lines,
        f"Everything else (what counts, the methods, every metric, the step rules, the ablations and the theory's "
        f"checks, with the figures): [{DETAILS}]({DETAILS}). Numbers: `headline.csv` (this page), `results.csv`, "
        "`per_seed.csv`, `diagnostics.csv`.",
        "",
        f"Seeds {', '.join(map(str, seeds))}. Regenerate with {_regenerate(ctx)}.",
        "",
    ]


def details_text(ctx: ReportContext, screen: FirstScreen) -> list[str]:
    """details.md's lines (with the table of every controller against TPC where the first screen has Table I
    instead); the sections that draw add their figure builders to ``ctx.figures``."""
    cfg = ctx.cfg
    # Theorem 5's check per method at its converged rule (iter-LS has no surrogate path)
    gradient_paths = {m: t for m, t in ctx.data.traces.items() if has_path(m) and not m.endswith(LIPSCHITZ_SUFFIX)}
    if gradient_paths:  # a run of least-squares methods only has no step-rule path to draw
        ctx.figures["surrogate_and_bound.png"] = partial(
            figure_surrogate_and_bound, gradient_paths, list(ctx.run_seeds)
        )
    _, opening, body = LAYOUT_SECTIONS[ctx.facts.layout]
    header = [
        f"# {cfg.experiment}: details",
        "",
        f"The first screen is [the results](results.md). Seeds {', '.join(map(str, ctx.run_seeds))}; tables give "
        "the median [interquartile range] over seeds.",
        "",
        *opening(ctx),
        *(
            [f"## Every controller against TPC ({ctx.symbol})", "", *screen.against_tpc, ""]
            if ctx.facts.layout == "tracking"
            else []
        ),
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
