"""The candidate P-weighted LS: eq. (4) with each one-step error weighted by the task's terminal weight P.

A closed form: one weighted least-squares solve (``sysid.weighted_least_squares``, S = P); its trace has two rows
(θ_TPC, then its θ), in the columns of the step-rule traces.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..sysid import prediction_mse, weighted_least_squares
from .base import DescriptionInputs, MethodInfo, MethodInputs, MethodUnit, labelled_item
from .least_squares import closed_form_diagnostics, closed_form_solve, closed_form_trace, deployment_diagnostics

if TYPE_CHECKING:  # pandas is imported where a frame is made (the config imports the methods: every start)
    import pandas as pd

__all__ = ["PW_LS"]


def _pw_ls(inputs: MethodInputs, E_tr, U_tr, V) -> tuple[np.ndarray, pd.DataFrame, dict, None]:
    """The `pw-ls` candidate: eq. (4) with each one-step error weighted by the task's terminal weight P."""
    model, P, theta0 = inputs.task.model, inputs.task.cost.P, inputs.theta0
    theta = weighted_least_squares(model, E_tr, U_tr, P).theta
    losses = [prediction_mse(model, th, E_tr, U_tr) for th in (theta0, theta)]
    frame = closed_form_trace(theta0, theta, 1, losses, V, E_tr.shape[0])
    diag = closed_form_diagnostics(
        "weighted least squares",
        "closed form",
        1,
        "one weighted least-squares solve (S = P, the task's terminal weight)",
        float(frame.loss.iloc[0]),
        float(frame.loss.iloc[1]),
        float(np.linalg.norm(theta - theta0)),
    )
    if V is not None:
        diag.update(deployment_diagnostics(frame["deployment_cost"].to_numpy()))
    diag["n_plant_flights"] = E_tr.shape[0]
    diag["result_counts"] = True  # a closed form: its own minimizer, exactly
    return theta, frame, diag, None


def _describe_pw_ls(about: DescriptionInputs) -> str:
    return labelled_item(
        PW_LS.info.label,
        "eq. (4) with each one-step error weighted by the terminal weight P (the cost-to-go, so "
        "eᵀPe is what the error costs the closed loop to second order): the one-step form of identification for "
        "control",
    )


PW_LS = MethodUnit(
    MethodInfo(
        "pw-ls",
        "P-weighted LS",
        "least squares, eq. (4), with each one-step error weighted by the terminal weight P",
        step_rule=False,
        needs_plant_data=True,
        candidate=True,
    ),
    _describe_pw_ls,
    solve=closed_form_solve(_pw_ls),
)
