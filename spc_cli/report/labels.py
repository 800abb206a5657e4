"""How the report names things: the methods' labels (with their treatment and the reference's †), the metrics',
and the marks beside a label. Pure: names in, text out."""

from __future__ import annotations

from ..methods import METHODS, REFERENCES

__all__ = ["METHOD_LABELS", "TREATMENT_LABELS", "METRIC_LABELS", "REFERENCE_NOTE", "NOT_COUNTED_MARK", "method_label"]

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
    if base_name == "nominal" and plus:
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
