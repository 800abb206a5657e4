"""What a report says differently by system kind, as plain data.

Each system kind supplies its facts (:meth:`spc_cli.systems.SystemKind.report_facts`); the report stage passes
them to :mod:`spc_cli.report`, which never asks the kind, builds a task or tests a kind's name. This module
imports nothing of the package, so the systems below the config and the report above it can both name it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ReportFacts", "TrackingFacts", "LAYOUTS"]

#: the report's layouts: the sections after the ones every report has
LAYOUTS = ("regulation", "tracking")


@dataclass(frozen=True)
class TrackingFacts:
    """The facts of a report in the ``tracking`` layout: the model's rows and parameters, and the prior's physics.

    Attributes
    ----------
    state_names : the model's states, in row order; wind_rows : the rows the disturbance enters (the ``+preview``
        rows); attitude_rows : the rows no disturbance acts on (their mean residual should be about zero).
    parameter_names : the model's parameters; theta_nominal : the physics prior's values of them.
    lag_parameters, gain_parameters : the indices of the attitude lags and gains (each pair's prior is equal, so
        the report quotes the first of each).
    effort_units : the units of Σ‖δu‖², input by input (``rad², rad², N²``); dt_s : the sampling interval (s).
    unmodelled : what the model leaves out that least squares sees, in words.
    prior_mismatch : where the prior differs from the plant, in words ('' where the prior is the plant's).
    residual_note : what the mean residual's rows should show, as a sentence.
    """

    state_names: tuple[str, ...]
    wind_rows: tuple[int, ...]
    attitude_rows: tuple[int, ...]
    parameter_names: tuple[str, ...]
    theta_nominal: tuple[float, ...]
    lag_parameters: tuple[int, ...]
    gain_parameters: tuple[int, ...]
    effort_units: str
    dt_s: float
    unmodelled: str
    prior_mismatch: str
    residual_note: str


@dataclass(frozen=True)
class ReportFacts:
    """What an experiment's report says differently by system kind (defaults: a regulation task whose truth is
    simulable, so V is the headline metric and the ceiling argmin_Θ V the reference of the gap closed).

    Attributes
    ----------
    layout : the sections after the common ones (:data:`LAYOUTS`): ``regulation`` (V along the refine paths, the
        theory's diagnostics) or ``tracking`` (Table I beside the paper's, the physics prior, the evaluation
        conditions, the test flights; :attr:`tracking` holds its facts).
    headline_metric, headline_symbol : the metric every comparison is in, and its symbol in the text.
    gap_reference : the model the gap closed is measured to, at each controller's own disturbance treatment:
        ``ceiling`` (argmin_Θ V, a refine method) or ``nominal`` (the physics prior).
    summary_reference : the reference controller the summary compares with TPC.
    candidate_rivals : the models a candidate beyond the paper must beat (besides never being worse than TPC).
    preview_rows : the rows ``+preview`` plans with, in words; preview_note, observer_note : what ``+preview``
        and ``+DOB`` do besides on this system ('' for nothing).
    prior : the physics prior θ_nominal in words and what uses it ('' for a system without a prior).
    prior_summary : the prior in a clause, against the plant (the tracking layout's references section).
    model_note : a paragraph on the prediction model after the Methods list ('' for none).
    tracking : the tracking layout's facts (None in the regulation layout).
    """

    layout: str = "regulation"
    headline_metric: str = "deployment_cost"
    headline_symbol: str = "V"
    gap_reference: str = "ceiling"
    summary_reference: str = "ceiling"
    candidate_rivals: tuple[str, ...] = ("tpc", "iter-ls")
    preview_rows: str = "every row of the model"
    preview_note: str = ""
    observer_note: str = ""
    prior: str = ""
    prior_summary: str = ""
    model_note: str = ""
    tracking: TrackingFacts | None = None

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(f"ReportFacts.layout: got {self.layout!r}; expected one of {', '.join(LAYOUTS)}")
        if (self.layout == "tracking") != (self.tracking is not None):
            raise ValueError("ReportFacts: the tracking layout needs its TrackingFacts, and only it has them")
