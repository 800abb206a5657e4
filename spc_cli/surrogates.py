"""Scenario objectives and control-aware surrogates: values and exact gradients.

For dynamics linear in (x, u) the scenario objective of eq. (8)
decomposes (docs/design.md §4.2): with ``W̄`` the mean residual sequence and
``δ^j`` the zero-input rollout of ``W_j - W̄``,

.. math:: F_i(U, θ) = J(x_{0,i}, U; θ, W̄) + c(A),
          \\quad c(A) = \\frac{1}{N} \\sum_j J(0, 0; θ, W_j - W̄),

because the cross terms average to zero. So ``U_i^*(θ)`` needs only ``W̄``
and ``F`` costs ``O(N)`` rollouts, not ``O(N²)``.

For a tracking model every scenario also carries the model's reference propagation term
``d_t(θ)`` (:mod:`spc_cli.reference_propagation`): it is the same for every j, so it joins W̄ in
the planning disturbance ``W̄ + d(θ)`` and drops out of the deviations. Its θ-dependence enters
each gradient through the objective's sensitivity to its disturbance (a costate), mapped to θ by
:meth:`~spc_cli.systems.base.AffineParametricModel.chain_drift`.

Gradients are exact: the envelope identity for ``F_i(U_i^*(θ), θ)`` and, for
the evaluation term, eq. (16) applied as an adjoint: one extra LQ solve
per scenario gives ``v = H_UU^{-1} ∂_U F_i(U^*, θ_emp)``, then a directional
derivative ``∇_θ (∇_U J · v)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from .errors import ShapeError
from .lq import (
    QuadraticCost,
    cost_gradient_wrt_dynamics,
    costate,
    input_gradient_sensitivity,
    lq_cost,
    riccati_factor,
    rollout,
    solve_affine_lq,
)
from .model import AffineParametricModel

__all__ = [
    "ScenarioSet",
    "SurrogateEvaluation",
    "scenario_optimal_control",
    "planning_disturbance",
    "planned_disturbance",
    "gradient_through_optimal_inputs",
    "spread_cost",
    "disturbance_spread_cost",
    "scenario_objective",
    "scenario_objective_bruteforce",
    "spc_surrogate",
    "plan_only_objective",
    "spread_share",
    "cw_reg_objective",
    "regret_objective",
]


@dataclass(frozen=True)
class ScenarioSet:
    """Training scenarios: initial states and residual disturbance sequences.

    Attributes
    ----------
    x0 : (N_tr, n) initial states ``x_{0,i}``.
    W : (N_tr, T, n) residuals ``w_{t,i}`` of eq. (5).
    """

    x0: np.ndarray
    W: np.ndarray
    _fixed_terms: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.W.ndim != 3 or self.x0.shape != (self.W.shape[0], self.W.shape[2]):
            raise ShapeError(f"scenarios need x0 (N, n) and W (N, T, n); got x0 {self.x0.shape}, W {self.W.shape}")

    @property
    def count(self) -> int:
        return self.W.shape[0]

    @property
    def horizon(self) -> int:
        return self.W.shape[1]

    @cached_property
    def w_bar(self) -> np.ndarray:
        """(T, n) mean residual sequence W̄ (computed once: every objective evaluation needs it)."""
        return self.W.mean(axis=0)

    @cached_property
    def deviations(self) -> np.ndarray:
        """(N, T, n) ``W_j - W̄``."""
        return self.W - self.w_bar

    def fixed_term(self, name: str, key: tuple[np.ndarray, ...], compute: Callable[[], Any]) -> Any:
        """A value (a number or an array) that depends only on these scenarios and the arrays in ``key``, computed once.

        The evaluation terms under θ_emp (its spread cost c(A_emp), the regret's floor) do not change
        while θ_emp is held, which is most of a refinement run; keyed by the matrices, they are
        computed once per θ_emp instead of at every iteration.
        """
        full_key = (name, *(np.asarray(a).tobytes() for a in key))
        if full_key not in self._fixed_terms:
            if len(self._fixed_terms) >= 16:  # θ_emp moved on: the old entries are not needed again
                self._fixed_terms.clear()
            self._fixed_terms[full_key] = compute()
        return self._fixed_terms[full_key]


@dataclass(frozen=True)
class SurrogateEvaluation:
    """Value and gradient of an objective at one θ.

    Attributes
    ----------
    value : objective value.
    gradient : (p,) exact gradient in θ.
    self_cost : mean_i F_i(U_i^*(θ), θ).
    emp_cost : mean_i F_i(U_i^*(θ), θ_emp), NaN where no θ_emp is involved.
    floor : a lower bound of the objective over Θ that it attains where known (the regret's 0 at θ_emp), else
        None; an iterate at it is a minimizer whatever its gradient's rounding says.
    """

    value: float
    gradient: np.ndarray
    self_cost: float
    emp_cost: float = float("nan")
    floor: float | None = None


def scenario_optimal_control(
    A: np.ndarray, B: np.ndarray, cost: QuadraticCost, w_bar: np.ndarray, x0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (9): ``U_i^*(θ) = argmin_U F_i(U, θ)`` for a batch of initial states.

    Parameters
    ----------
    A : (n, n), B : (n, m) model matrices A(θ), B(θ).
    w_bar : (T, n) mean residual sequence.
    x0 : (N, n) initial states.

    Returns
    -------
    U : (N, T, m) scenario-optimal inputs; X : (N, T+1, n) their model rollout under W̄.
    """
    factor = riccati_factor(A, B, cost, w_bar.shape[0])
    return solve_affine_lq(factor, x0, w=w_bar)


def spread_cost(A: np.ndarray, deviations: np.ndarray, cost: QuadraticCost) -> tuple[float, np.ndarray]:
    """``c(A) = mean_j J(0, 0; A, W_j - W̄)`` (docs/design.md §4.2), and the rollouts of the deviations.

    Parameters
    ----------
    A : (n, n); deviations : (N, T, n).

    Returns
    -------
    c : float; D : (N, T+1, n) the zero-input rollouts of the deviations from x0 = 0.
    """
    N, T, n = deviations.shape
    zeros_u = np.zeros((N, T, 0))
    D = rollout(A, np.zeros((n, 0)), np.zeros((N, n)), zeros_u, deviations)
    c = lq_cost(D, zeros_u, QuadraticCost(cost.Q, np.zeros((0, 0)), cost.P))
    return float(c.mean()), D


def disturbance_spread_cost(A: np.ndarray, deviations: np.ndarray, cost: QuadraticCost) -> tuple[float, np.ndarray]:
    """``c(A)`` (:func:`spread_cost`) and its gradient in A.

    Parameters
    ----------
    A : (n, n); deviations : (N, T, n).

    Returns
    -------
    c : float; dA : (n, n).
    """
    N, T, _ = deviations.shape
    c, D = spread_cost(A, deviations, cost)
    dA, _, _ = cost_gradient_wrt_dynamics(A, D, np.zeros((N, T, 0)), cost)
    return c, dA / N


def planning_disturbance(model: AffineParametricModel, A: np.ndarray, B: np.ndarray, scenarios: ScenarioSet):
    """``W̄_t + d_t(θ)`` (T, n): the disturbance U_i^*(θ) plans with (W̄ alone for a regulation model)."""
    return planned_disturbance(model, A, B, scenarios.w_bar)


def planned_disturbance(model: AffineParametricModel, A: np.ndarray, B: np.ndarray, w_bar: np.ndarray) -> np.ndarray:
    """``w_bar_t + d_t(θ)`` (T, n) for a given mean residual w_bar (T, n): what a plan of model (A, B) adds to
    its dynamics (w_bar alone for a regulation model)."""
    drift = model.drift(A, B, w_bar.shape[0])
    return w_bar if drift is None else w_bar + drift


def scenario_objective(
    A: np.ndarray,
    B: np.ndarray,
    U: np.ndarray,
    scenarios: ScenarioSet,
    cost: QuadraticCost,
    drift: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. (8) for every i, by the W̄ decomposition: ``J(x0_i, U_i; θ, W̄ + d) + c(A)``.

    Parameters
    ----------
    U : (N, T, m) one input sequence per training scenario i.
    drift : (T, n) the model's reference propagation term d_t(θ), or None.

    Returns
    -------
    F : (N,) values ``F_i(U_i, θ)``.
    """
    X = rollout(A, B, scenarios.x0, U, scenarios.w_bar if drift is None else scenarios.w_bar + drift)
    c, _ = spread_cost(A, scenarios.deviations, cost)
    return lq_cost(X, U, cost) + c


def scenario_objective_bruteforce(
    A: np.ndarray,
    B: np.ndarray,
    U: np.ndarray,
    scenarios: ScenarioSet,
    cost: QuadraticCost,
    drift: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. (8) literally: the average over all j of ``J(x0_i, U_i; θ, W_j + d)``. O(N²) rollouts."""
    N = scenarios.count
    x0 = np.repeat(scenarios.x0, N, axis=0)  # (i, j) pairs, i-major
    Ui = np.repeat(U, N, axis=0)
    Wj = np.tile(scenarios.W, (N, 1, 1)) + (0.0 if drift is None else drift)
    X = rollout(A, B, x0, Ui, Wj)
    return lq_cost(X, Ui, cost).reshape(N, N).mean(axis=1)


def _self_cost_and_gradient(A, cost, scenarios, U, X):
    """mean_i F_i(U_i^*, θ), its partial gradient in (A, B) at fixed U (envelope), and the costate of X."""
    N = scenarios.count
    c, dc_dA = disturbance_spread_cost(A, scenarios.deviations, cost)
    value = float(lq_cost(X, U, cost).mean()) + c
    dA, dB, mu = cost_gradient_wrt_dynamics(A, X, U, cost)
    return value, dA / N + dc_dA, dB / N, mu


def plan_only_objective(
    model: AffineParametricModel, theta: np.ndarray, scenarios: ScenarioSet, cost: QuadraticCost
) -> SurrogateEvaluation:
    """The `plan-only` ablation: ``mean_i F_i(U_i^*(θ), θ)`` with its exact gradient.

    By the envelope identity (appendix, eq. app_envelope) the gradient is the
    partial gradient in θ at fixed ``U^*``.
    """
    A, B = model.matrices(theta)
    U, X = scenario_optimal_control(A, B, cost, planning_disturbance(model, A, B, scenarios), scenarios.x0)
    value, dA, dB, mu = _self_cost_and_gradient(A, cost, scenarios, U, X)
    gradient = model.chain_gradient(dA, dB) + _drift_gradient(model, mu, scenarios.count)
    return SurrogateEvaluation(value=value, gradient=gradient, self_cost=value)


def spread_share(model: AffineParametricModel, theta: np.ndarray, scenarios: ScenarioSet, cost: QuadraticCost) -> float:
    """``c(A(θ)) / mean_i F_i(U_i^*(θ), θ)``: the disturbance spread's share of the self-evaluation (docs/design.md
    §4.2), the value of :func:`plan_only_objective` without its gradient.

    Parameters
    ----------
    theta : (p,); scenarios : the training scenarios (N, T, n).
    """
    A, B = model.matrices(theta)
    U, X = scenario_optimal_control(A, B, cost, planning_disturbance(model, A, B, scenarios), scenarios.x0)
    c, _ = spread_cost(A, scenarios.deviations, cost)
    return c / (float(lq_cost(X, U, cost).mean()) + c)


def _drift_gradient(model: AffineParametricModel, costates: np.ndarray, count: int) -> np.ndarray:
    """θ-gradient through d(θ) of a mean over ``count`` scenarios whose disturbance sensitivities are
    ``costates[:, 1:]`` (∂J/∂w_t = μ_{t+1})."""
    if model.propagation is None:
        return np.zeros(model.n_params)
    return model.chain_drift(costates[:, 1:].sum(axis=0) / count)


def spc_surrogate(
    model: AffineParametricModel,
    theta: np.ndarray,
    theta_emp: np.ndarray,
    scenarios: ScenarioSet,
    cost: QuadraticCost,
) -> SurrogateEvaluation:
    """Eq. (10): ``mean_i [2 F_i(U_i^*(θ), θ) - F_i(U_i^*(θ), θ_emp)]`` and its gradient.

    Parameters
    ----------
    model : parametric model, θ of shape (p,).
    theta, theta_emp : (p,).
    scenarios : training scenarios (N, T, n).
    cost : Q, R, P.

    Returns
    -------
    SurrogateEvaluation with the exact gradient (p,): the envelope term for
    the self-evaluation and eq. (16) as an adjoint for the evaluation term.
    """
    A, B = model.matrices(theta)
    factor = riccati_factor(A, B, cost, scenarios.horizon)
    U, X = solve_affine_lq(factor, scenarios.x0, w=planning_disturbance(model, A, B, scenarios))
    self_cost, dA_self, dB_self, mu = _self_cost_and_gradient(A, cost, scenarios, U, X)
    grad_self = model.chain_gradient(dA_self, dB_self) + _drift_gradient(model, mu, scenarios.count)
    emp_cost, grad_emp = _evaluation_term(model, A, factor, U, X, theta_emp, scenarios, cost, alpha=mu)
    return SurrogateEvaluation(
        value=2.0 * self_cost - emp_cost,
        gradient=2.0 * grad_self - grad_emp,
        self_cost=self_cost,
        emp_cost=emp_cost,
    )


def _evaluation_term(model, A, factor, U, X, theta_emp, scenarios, cost, alpha=None):
    """mean_i F_i(U_i^*(θ), θ_emp) and its total gradient in θ by eq. (16) as an adjoint.

    ``U, X`` are U^*(θ) and its model rollout; ``factor`` is θ's Riccati factor (H_UU(θ));
    ``alpha`` is the costate of X under θ when the caller has it already.

    Returns
    -------
    emp_cost : float; gradient : (p,).
    """
    emp_cost, lam = _evaluation_sensitivity(model, U, theta_emp, scenarios, cost)
    return emp_cost, gradient_through_optimal_inputs(model, A, factor, U, X, lam, cost, alpha=alpha)


def _evaluation_sensitivity(model, U, theta_emp, scenarios, cost) -> tuple[float, np.ndarray]:
    """(mean_i F_i(U_i, θ_emp), λ_i = ∂_U F_i(U_i, θ_emp) (N, T, m)) for the inputs U (N, T, m)."""
    Ae, Be = model.matrices(theta_emp)
    # F_i(U_i^*(θ), θ_emp) = J(x0_i, U_i^*; θ_emp, W̄ + d(θ_emp)) + c(A_emp)
    X_emp = rollout(Ae, Be, scenarios.x0, U, planning_disturbance(model, Ae, Be, scenarios))
    c_emp = scenarios.fixed_term(
        "spread cost",
        (Ae, cost.Q, cost.P),
        lambda: spread_cost(Ae, scenarios.deviations, cost)[0],
    )
    emp_cost = float(lq_cost(X_emp, U, cost).mean()) + c_emp
    mu_emp = costate(Ae, X_emp, cost)
    return emp_cost, 2.0 * U @ cost.R + mu_emp[:, 1:] @ Be


def gradient_through_optimal_inputs(
    model: AffineParametricModel,
    A: np.ndarray,
    factor,
    U: np.ndarray,
    X: np.ndarray,
    lam: np.ndarray,
    cost: QuadraticCost,
    alpha: np.ndarray | None = None,
) -> np.ndarray:
    """``mean_i (DU_i^*(θ))ᵀ λ_i`` (p,): eq. (16) as an adjoint, for any sensitivity λ_i = ∂L/∂U_i at U^*(θ).

    ``v_i = H_UU(θ)⁻¹ λ_i`` by one LQ solve with θ's Riccati factor; then ``−∇_θ φ_i`` with
    ``φ_i(θ) = ∇_U J(x0_i, U_i^*; θ, W̄ + d(θ)) · v_i`` at fixed (U_i^*, v_i). φ_i depends on θ through (A, B) and
    through d(θ), whose sensitivity is the costate β of Ξ.

    Parameters
    ----------
    U, X : (N, T, m) U^*(θ), (N, T+1, n) its model rollout; lam : (N, T, m); factor : θ's RiccatiFactor;
    alpha : (N, T+1, n) the costate of X when the caller has it.
    """
    N = U.shape[0]
    V, Xi = solve_affine_lq(factor, np.zeros((N, A.shape[0])), w=None, r=-0.5 * lam)
    dA_phi, dB_phi, beta = input_gradient_sensitivity(A, X, U, Xi, V, cost, alpha=alpha)
    return -(model.chain_gradient(dA_phi, dB_phi) / N + _drift_gradient(model, beta, N))


def regret_objective(
    model: AffineParametricModel,
    theta: np.ndarray,
    theta_emp: np.ndarray,
    scenarios: ScenarioSet,
    cost: QuadraticCost,
    theta0: np.ndarray,
    rho: float,
) -> SurrogateEvaluation:
    """The bounded `r-spc` surrogate: regret under θ_emp plus a proximal term.

    .. math:: R(θ) = \\frac{1}{N} \\sum_i [F_i(U_i^*(θ), θ_emp) − F_i(U_i^*(θ_emp), θ_emp)] + ρ ‖θ − θ_0‖²

    ``R ≥ 0`` (U_i^*(θ_emp) minimizes F_i(·, θ_emp)) and the regret is zero at θ = θ_emp. The
    gradient is the evaluation-term adjoint of eq. (16) plus ``2ρ(θ − θ0)``. The floor
    ``mean_i F_i(U_i^*(θ_emp), θ_emp)`` depends on θ_emp only and is computed once per θ_emp.

    The regret's value is computed without the cancellation of the difference: F_i(·, θ_emp) is quadratic in U
    with its minimum at U_i^*(θ_emp), so ``F_i(U) − F_i(U_i^*(θ_emp)) = ½ (U − U_i^*(θ_emp))ᵀ λ_i`` with
    ``λ_i = ∂_U F_i(U, θ_emp)``. Near θ_emp the difference of two costs of size |F| has a rounding floor of
    ε|F|, far above the regret itself; this form is accurate to ε × the regret, so an optimizer sees its descent.
    """
    A, B = model.matrices(theta)
    factor = riccati_factor(A, B, cost, scenarios.horizon)
    U, X = solve_affine_lq(factor, scenarios.x0, w=planning_disturbance(model, A, B, scenarios))
    emp_cost, lam = _evaluation_sensitivity(model, U, theta_emp, scenarios, cost)
    grad_emp = gradient_through_optimal_inputs(model, A, factor, U, X, lam, cost)
    Ae, Be = model.matrices(theta_emp)
    key = (Ae, Be, cost.Q, cost.R, cost.P)
    best = scenarios.fixed_term(
        "regret floor", key, lambda: plan_only_objective(model, theta_emp, scenarios, cost).value
    )
    U_emp = scenarios.fixed_term(
        "plan under θ_emp",
        key,
        lambda: solve_affine_lq(
            riccati_factor(Ae, Be, cost, scenarios.horizon),
            scenarios.x0,
            w=planning_disturbance(model, Ae, Be, scenarios),
        )[0],
    )
    regret = 0.5 * float(np.mean(np.sum((U - U_emp) * lam, axis=(1, 2))))
    diff = theta - theta0
    return SurrogateEvaluation(
        value=regret + rho * float(diff @ diff),
        gradient=grad_emp + 2.0 * rho * diff,
        self_cost=best,
        emp_cost=emp_cost,
        floor=0.0,  # R ≥ 0 everywhere, and 0 at θ = θ_emp when θ_emp = θ0 or ρ = 0
    )


def cw_reg_objective(
    model: AffineParametricModel,
    theta: np.ndarray,
    scenarios: ScenarioSet,
    cost: QuadraticCost,
    prediction_loss,
    lam: float,
    scale_prediction: float,
    scale_control: float,
) -> SurrogateEvaluation:
    """CW-Reg (Remark 1): ``L_pred(θ)/s_pred + λ · mean_i F_i(U_i^*(θ), θ)/s_ctrl``.

    A reweighted prediction loss: the control term is the plan-only objective. The scales
    (the two terms at θ_TPC) make λ dimensionless; the literal form
    ``L_pred + λ' F̄`` is the same minimizer with ``λ' = λ s_pred / s_ctrl``. With λ = 0 the
    minimizer is θ_TPC (the gradient vanishes there).

    Parameters
    ----------
    prediction_loss : :class:`~spc_cli.sysid.PredictionLoss` of the training data.
    """
    control = plan_only_objective(model, theta, scenarios, cost)
    value = prediction_loss.value(theta) / scale_prediction + lam * control.value / scale_control
    grad = prediction_loss.gradient(theta) / scale_prediction + lam * control.gradient / scale_control
    return SurrogateEvaluation(value=value, gradient=grad, self_cost=control.value)
