"""The on-policy methods: U-SPC (on-policy) and R-SPC fly new plant flights at each data update.

Each update flies ``refine.onpolicy.flights_per_update`` flights with the LQR of the current θ, pools them,
refits θ_emp by least squares on the pool and refreshes the residual scenarios (eq. (5)) from it; between
updates the method optimizes to its stopping rule. iter-LS (:mod:`.least_squares`) spends the same budget on
plain repeated least squares.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field

from ..errors import DataError, NumericalError
from ..optim import RefineResult, concatenate_rounds, optimize, warm_start
from ..schema import Strict
from ..surrogates import ScenarioSet, regret_objective, spc_surrogate
from ..sysid import PooledLeastSquares, residuals
from .base import DescriptionInputs, MethodInfo, MethodInputs, MethodUnit, Problem, stream_of, theta_only

__all__ = ["OnPolicyConfig", "OnPolicyData", "data_rounds", "U_SPC_ONPOLICY", "R_SPC"]


class OnPolicyConfig(Strict):
    """On-policy evaluation model: ``updates`` times, fly the LQR of the current θ and refit θ_emp on the pool."""

    flights_per_update: Annotated[int, Field(ge=1)] = 4
    """New plant flights per update (same seeds policy as collect), flown with the LQR of the current θ."""
    rho: Annotated[float, Field(ge=0)] = 0.0
    """Proximal weight ρ of r-spc: regret + ρ‖θ − θ_TPC‖²."""
    updates: Annotated[int, Field(ge=1)] = 10
    """Data updates: each flies the new flights, refits θ_emp and the scenarios; between them the
    method optimizes to its stopping rule (the @lipschitz ablation: max_iterations / updates steps)."""


class OnPolicyData:
    """Pooled training data that grows with on-policy flights (all in model coordinates).

    Each update flies ``budget`` new flights with the LQR of the current θ through the task's
    collect (the same plant code as `spc collect`), pools them, refits θ_emp by least squares on
    the pool, and refreshes the residual scenarios from the pool (residuals under θ_emp).
    """

    def __init__(self, inputs: MethodInputs, E: np.ndarray, U: np.ndarray, budget: int):
        self.task, self.budget = inputs.task, budget
        self.E, self.U = E, U
        self.least_squares = PooledLeastSquares(self.task.model)
        self.least_squares.add(E, U)
        self.rng = inputs.rng(f"onpolicy-{stream_of(inputs.method.model)}")
        self.batches: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    @property
    def flights(self) -> int:
        return self.E.shape[0]

    def fly(self, theta: np.ndarray) -> None:
        X, U, R = self.task.collect(self.rng, self.budget, policy_theta=theta)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            raise NumericalError("on-policy flights with the current θ produced NaN or Inf (unstable controller)")
        grown = float(np.abs(X - R).max()) / (1.0 + float(np.abs(self.E).max()))
        if grown > 1e6:  # the current θ's LQR destabilized the plant: the pool would lose its rank to rounding
            raise NumericalError(
                f"the LQR of the current θ destabilized the plant: its flights grew to {grown:.1e} × the training data"
            )
        E, dU = self.task.model_coordinates(X, U, R)
        self.batches.append((X, U, R, theta.copy()))
        self.E, self.U = np.concatenate([self.E, E]), np.concatenate([self.U, dU])
        self.least_squares.add(E, dU)

    def refit(self):
        """(θ_emp, scenarios) from the pool: LS, then the pool's residuals under θ_emp."""
        model = self.task.model
        theta_emp = self.least_squares.fit().theta
        return theta_emp, ScenarioSet(x0=self.E[:, 0].copy(), W=residuals(model, theta_emp, self.E, self.U))


def data_rounds(problem: Problem, settings, emp0, V, rng, progress=None, *, updates: int, detail) -> RefineResult:
    """One run per data round: before each but the first, new flights with the current θ and θ_emp and the
    scenarios refitted on the pool; each round to the stopping rule, its line search from the step the previous
    round last accepted. A round whose flights least squares cannot use ends the method there."""
    if problem.update_theta_emp is None:
        raise TypeError("data_rounds: an on-policy problem without its data update")  # a bug, not data
    theta, emp, failure = problem.start, emp0, None
    rounds: list[RefineResult] = []
    for r in range(updates + 1):
        distance = np.nan
        if r > 0:  # new flights with the current θ, θ_emp and the scenarios refitted on the pool
            try:
                emp, distance = problem.update_theta_emp(theta)
            except (DataError, NumericalError) as exc:
                # the current θ's controller made flights least squares cannot use (it destabilized the plant):
                # the method ends here, with the θ that flew them; the flights are counted, the report says so
                failure = f"update {r} failed: {exc}"
                detail(failure)
                break
        res = optimize(problem.objective, theta, emp, problem.box, warm_start(settings, rounds), rng, deployment_cost=V)
        res.trace["theta_emp_updated"][0] = r > 0
        res.trace["theta_emp_distance"][0] = distance
        rounds.append(res)
        theta = res.theta
        if progress is not None:
            progress(r, updates)
    combined = concatenate_rounds(rounds, problem.start, problem.box)
    if failure is not None:  # its own controller destabilized the plant: a result (the flights are counted)
        combined.stop_reason = f"{combined.stop_reason}; {failure}"
        combined.inner_reasons = (*combined.inner_reasons, "diverged")
    return combined


def _build(inputs: MethodInputs, regret: bool) -> Problem:
    """New flights at each update, θ_emp refitted on the pool; the surrogate (U-SPC) or the regret (R-SPC)."""
    refine, model, cost = inputs.refine, inputs.task.model, inputs.task.cost
    E_tr, U_tr = inputs.training_data()
    pool = OnPolicyData(inputs, E_tr, U_tr, refine.onpolicy.flights_per_update)
    state = {"scenarios": inputs.scenarios}
    rho, theta0 = refine.onpolicy.rho, inputs.theta0
    if regret:

        def objective(th, emp):
            return regret_objective(model, th, emp, state["scenarios"], cost, theta0, rho)
    else:

        def objective(th, emp):
            return spc_surrogate(model, th, emp, state["scenarios"], cost)

    def update(th):
        pool.fly(th)
        emp, state["scenarios"] = pool.refit()
        return emp, float(np.linalg.norm(emp - th))

    method, updates = inputs.method.model, refine.n_updates

    def solve(problem, settings, emp0, V, rng, progress=None):
        return data_rounds(
            problem,
            settings,
            emp0,
            V,
            rng,
            progress,
            updates=updates,
            detail=lambda m: inputs.detail(f"refine {method}: {m}"),
        )

    return Problem(
        objective,
        inputs.start,
        inputs.box,
        theta_only,
        update,
        0,
        pool,
        solve=solve,
        rounds=("data rounds", updates),
        fixed_objective=False,
    )


def _describe_u_spc_onpolicy(about: DescriptionInputs) -> str:
    return "U-SPC (on-policy) is the paper's surrogate with that θ_emp"


def _describe_r_spc(about: DescriptionInputs) -> str:
    return (
        "R-SPC minimizes the regret under θ_emp, mean_i [F_i(U_i*(θ), θ_emp) − F_i(U_i*(θ_emp), θ_emp)] ≥ 0, plus "
        f"ρ‖θ − θ_TPC‖² (ρ = {about.config.refine.onpolicy.rho:g})"
    )


U_SPC_ONPOLICY = MethodUnit(
    MethodInfo(
        "u-spc-onpolicy",
        "U-SPC (on-policy)",
        "the paper's surrogate with θ_emp refit on new flights of its current θ",
        needs_plant_data=True,
        onpolicy=True,
        covered_by_theory=False,
    ),
    _describe_u_spc_onpolicy,
    sections=(("onpolicy", OnPolicyConfig, OnPolicyConfig()),),
    build=lambda inputs: _build(inputs, regret=False),
)
R_SPC = MethodUnit(
    MethodInfo(
        "r-spc",
        "R-SPC",
        "the regret of its plan under θ_emp, refit on new flights, plus ρ‖θ − θ_TPC‖²",
        needs_plant_data=True,
        onpolicy=True,
        covered_by_theory=False,
    ),
    _describe_r_spc,
    sections=(("onpolicy", OnPolicyConfig, OnPolicyConfig()),),
    build=lambda inputs: _build(inputs, regret=True),
)
