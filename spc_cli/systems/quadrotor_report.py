"""What the report says of the quadrotor (its :class:`~spc_cli.report_facts.ReportFacts`): the RMSE headline, the
prior's reference, the wind rows, and the prior against the plant in words. ``system`` is a validated
:class:`~spc_cli.systems.quadrotor.QuadrotorSystemConfig`."""

from __future__ import annotations

from ..report_facts import ReportFacts, TrackingFacts
from .quadrotor_physics import STATE_NAMES, WIND_ROWS, quadrotor_error_model

__all__ = ["quadrotor_report_facts"]


def quadrotor_report_facts(system) -> ReportFacts:
    """The RMSE is the headline and the physics prior (at each treatment) the reference; the wind enters the
    velocity rows; the prior is the hover model of the controller's mass, gravity and lag, against the plant's."""
    n = len(STATE_NAMES)
    names = quadrotor_error_model().names
    same = system.prior_is_the_plant
    return ReportFacts(
        layout="tracking",
        headline_metric="rmse",
        headline_symbol="RMSE",
        gap_reference="nominal",
        summary_reference="nominal+preview",
        candidate_rivals=("tpc", "iter-ls", "nominal"),
        preview_rows="its wind rows (the velocities)",
        preview_note=f", moved into the feedforward tilt and thrust; **+preview (all rows)** (`+preview-full`) "
        f"with all {n} rows of W̄",
        observer_note=", with the same feedforward correction",
        prior="the hover linearization of the drag-free plant with the prior's mass, gravity and attitude lag "
        f"(the exact zero-order hold exp(−dt/τ) of the lag; {_prior_text(system)}). No identified θ uses it; "
        "every controller's feedforward, reference attitudes and preview conversion, and the data policy, come "
        "from the same prior (only the simulator has the plant's values).",
        prior_summary="uses the plant's physics (mass, gravity, attitude lag: the prior is the plant's)"
        if same
        else f"is the prior's hover model ({_prior_text(system)})",
        model_note="The error model is e⁺ = A(θ)e + B(θ)δu + d_t(θ) with the reference propagation term "
        "d_t(θ) = A(θ)r_t + B(θ)ū_t − r_{t+1} (`docs/design.md` §4, item 5): least squares, the surrogates and "
        "their gradients, DiffCtrl and the MPC all carry it. The feedforward tilt commands invert the attitude "
        f"lag of the prior, so d_t(θ_nominal) is zero in the attitude rows{_lag_clause(system)}",
        tracking=TrackingFacts(
            state_names=STATE_NAMES,
            wind_rows=WIND_ROWS,
            attitude_rows=(STATE_NAMES.index("roll"), STATE_NAMES.index("pitch")),
            parameter_names=names,
            theta_nominal=tuple(float(v) for v in system.theta_nominal),
            lag_parameters=(names.index("roll_lag"), names.index("pitch_lag")),
            gain_parameters=(names.index("roll_gain"), names.index("pitch_gain")),
            effort_units="rad², rad², N²",
            dt_s=system.dt_s,
            unmodelled="the wind, the drag and the tilt nonlinearity the hover model leaves out",
            prior_mismatch="" if same else "the prior's own mass and lag are not the plant's",
            residual_note="With the reference propagation term the attitude rows carry nothing (no wind acts on "
            "the attitude lag), so +preview and +preview (all rows) differ only by the position rows.",
        ),
    )


def _prior_text(system) -> str:
    """'the prior: mass 0.9 kg (the plant's 1.0 kg, −10%), ...': what the controller is told, against the plant."""
    parts = []
    for quantity, prior, plant in system.prior_against_plant():
        if prior == plant:
            parts.append(f"{quantity} {prior:g}, the plant's")
        elif prior == 0:
            parts.append(f"{quantity} assumed 0, the plant's {plant:g}")
        elif plant != 0:
            parts.append(f"{quantity} {prior:g} against the plant's {plant:g} ({prior / plant - 1:+.0%})")
        else:
            parts.append(f"{quantity} {prior:g} against the plant's {plant:g}")
    return "the prior: " + "; ".join(parts)


def _lag_clause(system) -> str:
    """'.' where the prior's lag is the plant's; else what the difference does to the data."""
    if system.prior_is_the_plant:
        return "."
    return (
        f"; the plant's lag is {system.attitude_lag_s:g} s, not the prior's {system.controller_prior.attitude_lag_s:g} "
        "s, so its attitude does not follow the commanded reference exactly, and the data show it."
    )
