"""How the report names things: the methods' labels (with their treatment and the reference's †), the metrics',
and the marks beside a label. Pure: names in, text out."""

from __future__ import annotations

from ..methods import METHODS, PRIOR, REFERENCES

__all__ = [
    "METHOD_LABELS",
    "TREATMENT_LABELS",
    "METRIC_LABELS",
    "DIAGNOSTIC_LABELS",
    "REFERENCE_NOTE",
    "NOT_COUNTED_MARK",
    "method_label",
]

#: the paper's names for the models, from the registry (a controller's label adds its treatment: method_label)
METHOD_LABELS = {name: info.label for name, info in METHODS.items()}

#: how a label shows a controller's disturbance treatment (the suffix of its name)
TREATMENT_LABELS = {"preview": "+preview", "preview-full": "+preview (all rows)", "dob": "+DOB"}

REFERENCE_NOTE = "† a reference, not a method: it uses knowledge no method has (the true plant, or the physics)."

#: appended to a controller's label in a table where its result does not count on some seed
NOT_COUNTED_MARK = "‡"


def method_label(name: str) -> str:
    """A controller's label: its model's label plus its disturbance treatment (``f-spc+preview`` -> F-SPC+preview).

    ``<method>@lipschitz`` is labelled ``<label> @lipschitz``; references get a †.
    """
    model, plus, treatment = name.partition("+")
    base_name, at, variant = model.partition("@")
    base = METHOD_LABELS.get(base_name, base_name)
    if base_name == PRIOR and plus:
        base = "nominal"
    if at:
        base += " @lipschitz" if variant == "lipschitz" else f"@{variant}"
    dagger = "†" if base_name in REFERENCES else ""
    return base + (TREATMENT_LABELS.get(treatment, "+" + treatment) if plus else "") + dagger


METRIC_LABELS = {
    "deployment_cost": "V (deployment cost)",
    "V_rel_tpc": "V / V(TPC)",
    "V_rel_oracle": "V / V(oracle)",
    "cl_cost": "closed-loop cost",
    "rmse": "closed-loop RMS ‖x‖",
    "control_effort": "control effort Σ‖u‖²",
    "pred_mse": "test one-step MSE",
    "n_plant_flights": "plant flights",
    "gap_closed": "gap closed (median)",
}


#: the diagnostics' columns in plain words (their diagnostics.csv names are the keys)
DIAGNOSTIC_LABELS = {
    "iterations": "iterations",
    "evaluations": "objective evaluations",
    "displacement_box_final": "final ‖Δz‖∞ (box half-widths)",
    "lipschitz_estimate": "L̂_∇ (sampled over Θ)",
    "max_path_lipschitz": "largest gradient secant on the path",
    "step_size": "step size η",
    "surrogate_initial": "objective at the start",
    "surrogate_final": "objective at the end",
    "spread_share_initial": "share of c(A) in F at θ_TPC",
    "boundary_fraction_final": "share of θ at a bound of Θ",
    "theta_displacement": "‖θ_K − θ_0‖",
    "theta_emp_distance": "‖θ_emp − θ_TPC‖",
    "deployment_cost_initial": "V at the start",
    "deployment_cost_final": "V at the end",
    "bias_lipschitz_empirical": "L_B measured on the path",
}
