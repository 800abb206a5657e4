"""The least-squares methods without a step rule: iter-LS (repeated least squares on its own flights) and the
candidate AR-LS (an AR(1) noise model with intercept), and what every closed form shares (P-weighted LS, in
``pw_ls.py``, is one too).

Each is a closed form (or a solve to its own stationarity test); its trace has one row per update, or two
(θ_TPC, then its θ), in the columns of the step-rule traces.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..errors import DataError, NumericalError
from ..sysid import noise_model_least_squares, prediction_mse
from .base import DescriptionInputs, MethodInfo, MethodInputs, MethodResult, MethodUnit, labelled_item
from .onpolicy import OnPolicyConfig, OnPolicyData

if TYPE_CHECKING:  # pandas is imported where a frame is made (the config imports the methods: every start)
    import pandas as pd

__all__ = [
    "ITER_LS",
    "AR_LS",
    "closed_form_trace",
    "closed_form_diagnostics",
    "deployment_diagnostics",
    "closed_form_solve",
]


def closed_form_trace(theta0, theta, iterations: int, losses: list, V, flights: int) -> pd.DataFrame:
    """The two-row trace of a closed-form method (θ_TPC, then its θ), in the columns of the step-rule traces."""
    import pandas as pd

    thetas = [theta0, theta]
    frame = pd.DataFrame(
        {
            "iter": [0, iterations],
            "loss": losses,
            "deployment_cost": [V(th) if V is not None else np.nan for th in thetas],
            "flights": [flights] * 2,
            "theta_emp_updated": [False, False],
            "theta_emp_distance": [np.nan] * 2,
            "step": [np.nan, float(np.linalg.norm(theta - theta0))],
            "grad_norm": [np.nan] * 2,
            "gradient_mapping_norm": [np.nan] * 2,
            "on_boundary_fraction": [0.0] * 2,
            "bias": [np.nan] * 2,
        }
    )
    for k in range(theta0.size):
        frame[f"theta{k}"] = np.array(thetas)[:, k]
    return frame


def closed_form_diagnostics(rule, stop, iterations, diagnosis, initial, final, displacement) -> dict:
    """The diagnostics row of a method without a step rule (iter-LS, AR-LS): the step-rule columns empty."""
    return {
        "rule": rule,
        "stop_reason": stop,
        "iterations": iterations,
        "evaluations": float(iterations + 1),
        "displacement_box_final": np.nan,
        "diagnosis": diagnosis,
        "covered_by_theory": False,
        "step_size": np.nan,
        "lipschitz_estimate": np.nan,
        "max_path_lipschitz": np.nan,
        "eta_times_path_lipschitz": np.nan,
        "theorem1_bound_holds": None,
        "surrogate_initial": initial,
        "surrogate_final": final,
        "surrogate_decrease": initial - final,
        "surrogate_still_falling": False,
        "boundary_fraction_final": 0.0,
        "theta_displacement": displacement,
    }


def deployment_diagnostics(Vs: np.ndarray) -> dict:
    return {
        "deployment_cost_initial": float(Vs[0]),
        "deployment_cost_final": float(Vs[-1]),
        "deployment_cost_fell": bool(Vs[-1] < Vs[0]),
        "bias_lipschitz_empirical": np.nan,
        "transfer_condition_holds": None,
    }


def _iter_ls(inputs: MethodInputs, E_tr, U_tr, V) -> tuple[np.ndarray, pd.DataFrame, dict, OnPolicyData]:
    """The `iter-ls` baseline: the same flight budget as the on-policy methods, plain repeated least squares.

    At each of the ``refine.onpolicy.updates`` updates: fly the LQR of the current θ, pool, θ ← LS(pool).
    One trace row per update; the ``flights`` column aligns it with the other on-policy methods.
    """
    import pandas as pd

    refine = inputs.refine
    pool = OnPolicyData(inputs, E_tr, U_tr, refine.onpolicy.flights_per_update)
    start = inputs.start
    theta, thetas, rows = start.copy(), [start.copy()], []
    for j in range(refine.n_updates + 1):
        if j > 0:
            pool.fly(theta)
            theta = pool.least_squares.fit().theta
            thetas.append(theta.copy())
        rows.append(
            {
                "iter": j,
                "loss": prediction_mse(inputs.task.model, theta, pool.E, pool.U),
                "grad_norm": np.nan,
                "gradient_mapping_norm": np.nan,
                "step": float(np.linalg.norm(thetas[-1] - thetas[-2])) if j > 0 else np.nan,
                "on_boundary_fraction": 0.0,
                "theta_emp_updated": j > 0,
                "theta_emp_distance": np.nan,
                "deployment_cost": V(theta) if V is not None else np.nan,
                "flights": pool.flights,
            }
        )
    frame = pd.DataFrame(rows)
    frame["bias"] = np.nan
    for k in range(theta.size):
        frame[f"theta{k}"] = np.array(thetas)[:, k]
    diag = closed_form_diagnostics(
        "least squares",
        "updates done",
        refine.n_updates,
        f"{refine.n_updates} least-squares refits on the growing pool (no step rule)",
        float(frame.loss.iloc[0]),
        float(frame.loss.iloc[-1]),
        float(np.linalg.norm(theta - start)),
    )
    if V is not None:
        diag.update(deployment_diagnostics(frame["deployment_cost"].to_numpy()))
    diag["n_plant_flights"] = pool.flights
    diag["result_counts"] = True  # a closed form at every update: its whole flight budget spent
    return theta, frame, diag, pool


def _ar_ls(inputs: MethodInputs, E_tr, U_tr, V) -> tuple[np.ndarray, pd.DataFrame, dict, None]:
    """The `ar-ls` candidate: least squares with an AR(1) noise model with intercept on the training flights, θ in Θ.

    :func:`~spc_cli.sysid.noise_model_least_squares` to its optimizer's ``tol`` and ``max_evaluations``;
    two trace rows (θ_TPC, the fit), no new flights.
    """
    settings, box, theta0 = inputs.refine.optimizer_for(inputs.method.model), inputs.box, inputs.theta0
    fit = noise_model_least_squares(
        inputs.task.model,
        E_tr,
        U_tr,
        tol=settings.tol,
        max_evaluations=settings.max_evaluations,
        bounds=(box.lower, box.upper),
    )
    frame = closed_form_trace(theta0, fit.theta, fit.evaluations, [np.nan, fit.losses[-1]], V, E_tr.shape[0])
    stop = "converged" if fit.converged else "evaluation-limit"
    diag = closed_form_diagnostics(
        "noise-model least squares",
        stop,
        fit.evaluations,
        f"trust-region least squares on (θ, Φ, c) jointly, θ in Θ, {fit.evaluations} evaluations ({stop}: the "
        f"projected gradient fell to {fit.gradient_ratio:.1e} × its start); {int(box.at_bound(fit.theta).sum())} of "
        f"{fit.theta.size} parameters at a bound of Θ; noise model Φ with spectral radius "
        f"{max(abs(np.linalg.eigvals(fit.noise_dynamics))):.3g}, intercept ‖c‖ = {np.linalg.norm(fit.intercept):.3g}",
        fit.losses[0],
        fit.losses[-1],
        float(np.linalg.norm(fit.theta - theta0)),
    )
    if V is not None:
        diag.update(deployment_diagnostics(frame["deployment_cost"].to_numpy()))
    diag["n_plant_flights"] = E_tr.shape[0]
    diag["result_counts"] = fit.converged  # at its stationarity test, not its evaluation limit
    return fit.theta, frame, diag, None


def closed_form_solve(fit: Callable) -> Callable[[MethodInputs], MethodResult]:
    """A least-squares method's solve: its fit on the training flights, V along its trace, its result."""

    def solve(inputs: MethodInputs) -> MethodResult:
        method = inputs.method.model
        V = (lambda th: inputs.deployment_cost(th)) if inputs.has_deployment else None
        try:
            E_tr, U_tr = inputs.training_data()
            theta, frame, diag, pool = fit(inputs, E_tr, U_tr, V)
        except (NumericalError, DataError) as exc:
            raise NumericalError(f"refine {method}, seed {inputs.seed}: {exc}") from None
        diag["theta_relative_change"] = float(np.linalg.norm(theta - inputs.theta0) / np.linalg.norm(inputs.theta0))
        inputs.log(
            f"refine {method}: {diag['n_plant_flights']} flights, {diag['stop_reason']}, "
            f"‖Δθ‖/‖θ‖ {diag['theta_relative_change']:.2e}"
        )
        return MethodResult(theta, None, frame, diag, pool.batches if pool is not None else [])

    return solve


def _describe_iter_ls(about: DescriptionInputs) -> str:
    return f"iter-LS spends the budget, {about.flight_budget} flights, on repeated least squares"


def _describe_ar_ls(about: DescriptionInputs) -> str:
    return labelled_item(
        AR_LS.info.label,
        "least squares with an AR(1) noise model around the disturbance's mean, e_t = Φe_{t−1} + c + ν_t "
        "(the prediction-error method with a noise model, the direct method of closed-loop identification), in "
        "(θ, Φ, c) jointly over θ ∈ Θ by scipy's trust-region least squares, from θ_TPC to the optimizer's tolerance "
        "on its projected gradient",
    )


ITER_LS = MethodUnit(
    MethodInfo(
        "iter-ls",
        "iter-LS",
        "least squares refit on its own flights, flown with the LQR of its current θ",
        step_rule=False,
        needs_plant_data=True,
        onpolicy=True,
        covered_by_theory=False,
    ),
    _describe_iter_ls,
    sections=(("onpolicy", OnPolicyConfig, OnPolicyConfig()),),
    solve=closed_form_solve(_iter_ls),
)
AR_LS = MethodUnit(
    MethodInfo(
        "ar-ls",
        "AR-LS",
        "least squares with an AR(1) noise model and an intercept",
        step_rule=False,
        needs_plant_data=True,
        candidate=True,
    ),
    _describe_ar_ls,
    solve=closed_form_solve(_ar_ls),
)
