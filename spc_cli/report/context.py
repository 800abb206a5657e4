"""The one argument of every section: the config, the system's report facts, the report's frames, and the
figures the sections ask for. Pure: no file is read or written here."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import pandas as pd

from ..config import ExperimentConfig
from ..methods import BASELINE, controller_name
from ..report_facts import ReportFacts, TrackingFacts
from .data import ReportData

__all__ = ["ReportContext", "gap_reference", "FigureBuilder"]

#: a function of no arguments that draws one figure (drawing is most of a report's time, so it is deferred)
FigureBuilder = Callable[[], object]


def gap_reference(cfg: ExperimentConfig, facts: ReportFacts, method: str) -> tuple[str, str] | None:
    """(baseline, reference) of a controller's gap closed: TPC and the system's reference (``facts.gap_reference``:
    the ceiling, or the physics prior), each at the controller's own disturbance treatment; None where the
    experiment does not evaluate both."""
    treatment = cfg.disturbance_mode(method)
    baseline = controller_name(BASELINE, treatment)
    reference = controller_name(facts.gap_reference, treatment)
    return (baseline, reference) if {baseline, reference} <= set(cfg.evaluated_methods) else None


@dataclass
class ReportContext:
    """What a section reads: ``cfg`` (the experiment), ``facts`` (what its system kind says differently),
    ``data`` (the frames and their pivots) and the regenerate command (``config_path``, ``run_seeds``,
    ``overrides``). A section that draws a figure adds its builder to ``figures`` ({file name: builder})."""

    cfg: ExperimentConfig
    facts: ReportFacts
    data: ReportData
    config_path: str = ""
    run_seeds: tuple[int, ...] = ()
    overrides: tuple[str, ...] = ()
    figures: dict[str, FigureBuilder] = field(default_factory=dict)

    @classmethod
    def create(
        cls,
        cfg: ExperimentConfig,
        facts: ReportFacts,
        per_seed: pd.DataFrame,
        diag: pd.DataFrame,
        runs: dict | None = None,
        **command,
    ) -> ReportContext:
        """From the collected per-seed rows (without the gap closed) and diagnostics; ``runs``: the traces,
        rollouts, thetas and residual_rows of :class:`ReportData`; ``command``: config_path, run_seeds, overrides."""
        pairs = {m: pair for m in cfg.evaluated_methods if (pair := gap_reference(cfg, facts, m)) is not None}
        data = ReportData.build(per_seed, diag, facts.headline_metric, pairs, **(runs or {}))
        return cls(cfg=cfg, facts=facts, data=data, **command)

    @property
    def metric(self) -> str:
        """The headline metric every comparison is in (``deployment_cost``, ``rmse``)."""
        return self.facts.headline_metric

    @property
    def symbol(self) -> str:
        """The headline metric's symbol in the text (V, RMSE)."""
        return self.facts.headline_symbol

    @property
    def tracking(self) -> TrackingFacts:
        """The tracking layout's facts (:class:`ReportFacts` has them exactly in that layout)."""
        if self.facts.tracking is None:
            raise ValueError(f"ReportFacts.tracking: none in the {self.facts.layout} layout")
        return self.facts.tracking
