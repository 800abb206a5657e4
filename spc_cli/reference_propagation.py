"""The reference propagation term of a tracking model, implemented once for every stage.

A tracking task writes its prediction model in error coordinates ``e_t = x_t − r_t``,
``δu_t = u_t − u_ff,t`` around a reference (r_t, u_ff,t). The affine model ``x⁺ = A(θ) x + B(θ) ū``
in the coordinates where it is linear (``ū`` the input as the model measures it, e.g. thrust
relative to hover) becomes, in error coordinates,

.. math::  e_{t+1} = A(θ) e_t + B(θ) δu_t + d_t(θ) + w_t,
           \\qquad d_t(θ) = A(θ) r_t + B(θ) ū_t + c − r_{t+1},

with ``ū_t`` the reference input in the model's input coordinates and ``c`` a known constant
drift of the model ``x⁺ = A x + B ū + c`` (the quadrotor's gravity; zero by default). ``d_t(θ)`` is the model's own
prediction of how the reference moves, minus how it does move: zero only when the reference obeys
the model (the physics it was built from), and affine in θ because A and B are. Leaving it out
makes least squares absorb it into θ (the quadrotor's identification issue: an unstable attitude
lag of 1.03 against the physics' 0.875 on wind-free data).

Everything that evaluates the model carries the term: least squares and the residuals of eqs.
(4) and (5) (through :meth:`~spc_cli.systems.base.AffineParametricModel.regressors`,
which regress in the linear coordinates ``e + r``, ``δu + ū``, the same equation), the scenario
objectives (the planning disturbance is ``W̄_t + d_t(θ)``), their adjoint gradients
(:meth:`ReferencePropagation.chain`), DiffCtrl and the MPC.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ShapeError

__all__ = ["ReferencePropagation", "propagation_term"]


def propagation_term(
    A: np.ndarray, B: np.ndarray, states: np.ndarray, inputs: np.ndarray, offset: np.ndarray | None = None
) -> np.ndarray:
    """``d_t = A r_t + B ū_t + c − r_{t+1}`` for a reference window, batched over leading axes.

    Parameters
    ----------
    A : (n, n), B : (n, m); states : (..., K+1, n) reference states r_0..r_K;
    inputs : (..., K, m) reference inputs ū_0..ū_{K-1} in the model's input coordinates;
    offset : (n,) the model's known constant drift c, or None (zero).

    Returns
    -------
    d : (..., K, n).
    """
    if states.shape[-2] != inputs.shape[-2] + 1 or states.shape[-1] != A.shape[0] or inputs.shape[-1] != B.shape[1]:
        raise ShapeError(
            f"reference propagation needs states (..., K+1, n={A.shape[0]}) and inputs (..., K, m={B.shape[1]}); "
            f"got {states.shape} and {inputs.shape}"
        )
    term = states[..., :-1, :] @ A.T + inputs @ B.T - states[..., 1:, :]
    return term if offset is None else term + offset


@dataclass(frozen=True)
class ReferencePropagation:
    """The reference a tracking model's error coordinates are taken around.

    Attributes
    ----------
    states : (K+1, n) reference states r_t (the error is e = x − r).
    inputs : (K, m) reference inputs ū_t in the model's input coordinates (the model's input is
        δu + ū, where δu = u − u_ff is the deviation from the applied feedforward).
    offset : (n,) the model's known constant drift c (``x⁺ = A x + B ū + c``), or None (zero).
    """

    states: np.ndarray
    inputs: np.ndarray
    offset: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.states.ndim != 2 or self.inputs.ndim != 2 or self.states.shape[0] != self.inputs.shape[0] + 1:
            raise ShapeError(
                f"reference needs states (K+1, n) and inputs (K, m); got {self.states.shape}, {self.inputs.shape}"
            )

    @property
    def length(self) -> int:
        """K: the number of steps the reference covers."""
        return self.inputs.shape[0]

    def _window(self, start: int, steps: int) -> tuple[slice, slice]:
        if start < 0 or start + steps > self.length:
            raise ShapeError(f"reference covers steps 0..{self.length - 1}; asked for {start}..{start + steps - 1}")
        return slice(start, start + steps + 1), slice(start, start + steps)

    def term(self, A: np.ndarray, B: np.ndarray, steps: int, start: int = 0) -> np.ndarray:
        """d_t(θ) for t = start .. start+steps−1: (steps, n)."""
        rs, us = self._window(start, steps)
        return propagation_term(A, B, self.states[rs], self.inputs[us], self.offset)

    def terms(self, A: np.ndarray, B: np.ndarray, steps: int, starts: np.ndarray) -> np.ndarray:
        """d_t(θ) over ``steps`` steps from each start: (S, steps, n)."""
        return np.stack([self.term(A, B, steps, int(s)) for s in starts]) if len(starts) else np.zeros((0, steps, 0))

    def linear_coordinates(self, E: np.ndarray, dU: np.ndarray, start: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(e + r, δu + ū): the coordinates where the model is the plain affine ``x⁺ = A x + B ū``.

        Parameters
        ----------
        E : (N, T+1, n) errors from step ``start``; dU : (N, T, m).
        """
        T = dU.shape[1]
        rs, us = self._window(start, T)
        return E + self.states[rs], dU + self.inputs[us]

    def chain(self, g: np.ndarray, starts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Gradients in (A, B) of ``Σ_t g_t · d_t``: ``(Σ_t g_t r_tᵀ, Σ_t g_t ū_tᵀ)``.

        ``d_t`` depends on A and B through ``A r_t + B ū_t``, so a sensitivity ``g_t = ∂L/∂d_t``
        (an objective's gradient in its disturbance, e.g. a costate) maps to A and B this way.

        Parameters
        ----------
        g : (T, n) sensitivities from step 0, or (S, T, n) with ``starts`` (S,) the first step of each window.

        Returns
        -------
        dA : (n, n), dB : (n, m).
        """
        if starts is None:
            rs, us = self._window(0, g.shape[0])
            return g.T @ self.states[rs][:-1], g.T @ self.inputs[us]
        n, m = self.states.shape[1], self.inputs.shape[1]
        dA, dB = np.zeros((n, n)), np.zeros((n, m))
        for gs, s in zip(g, starts, strict=True):
            rs, us = self._window(int(s), gs.shape[0])
            dA += gs.T @ self.states[rs][:-1]
            dB += gs.T @ self.inputs[us]
        return dA, dB
