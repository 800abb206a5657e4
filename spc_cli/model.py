"""The interfaces the numerical core computes on: a parametric model affine in θ, a plant, a feedback law.

They belong to the core (not to ``systems``), so that the core never imports the systems that implement
them: a system kind provides a :class:`Plant` and an :class:`AffineParametricModel`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .errors import ShapeError
from .reference_propagation import ReferencePropagation

__all__ = ["AffineParametricModel", "Plant", "Policy"]

#: A feedback law ``(t, X (N, n)) -> U (N, m)`` applied to a batch of plants.
Policy = Callable[[int, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class AffineParametricModel:
    """Prediction model ``x+ = A(θ) x + B(θ) u + d_t(θ)`` with A, B affine in θ.

    ``A(θ) = A_const + Σ_k θ_k A_basis[k]``, ``B(θ) = B_const + Σ_k θ_k B_basis[k]``.
    The full linear parametrization θ = concat(A.ravel(), B.ravel()) is the
    special case of unit basis matrices; structured models (the quadrotor)
    use a few physically meaningful entries.

    Attributes
    ----------
    A_const : (n, n); B_const : (n, m).
    A_basis : (p, n, n); B_basis : (p, n, m).
    names : (p,) parameter names.
    admissible_lower, admissible_upper : (p,) physically admissible range of each parameter
        (e.g. a velocity damping factor in [0, 1]); ±inf where the physics sets no limit.
        The refine box Θ is intersected with it.
    propagation : for a tracking model in error coordinates, the reference it is taken around;
        then ``d_t(θ) = A(θ) r_t + B(θ) ū_t − r_{t+1}`` (:mod:`spc_cli.reference_propagation`).
        None for a regulation model (d = 0). Every array of states the model sees starts at step 0
        of this reference unless a start is given.
    """

    A_const: np.ndarray
    B_const: np.ndarray
    A_basis: np.ndarray
    B_basis: np.ndarray
    names: tuple[str, ...]
    admissible_lower: np.ndarray | None = None
    admissible_upper: np.ndarray | None = None
    propagation: ReferencePropagation | None = None

    def drift(self, A: np.ndarray, B: np.ndarray, steps: int, start: int = 0) -> np.ndarray | None:
        """``d_t`` of the matrices (A, B) for t = start .. start+steps−1, (steps, n); None without a reference."""
        return None if self.propagation is None else self.propagation.term(A, B, steps, start)

    def chain_drift(self, g: np.ndarray, starts: np.ndarray | None = None) -> np.ndarray:
        """θ-gradient of ``Σ_t g_t · d_t(θ)`` for sensitivities g (T, n) (or (S, T, n) from ``starts``); zero without a reference."""
        if self.propagation is None:
            return np.zeros(self.n_params)
        return self.chain_gradient(*self.propagation.chain(g, starts))

    def admissible_range(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.n_params
        lo = np.full(p, -np.inf) if self.admissible_lower is None else self.admissible_lower
        hi = np.full(p, np.inf) if self.admissible_upper is None else self.admissible_upper
        return lo, hi

    @property
    def n_params(self) -> int:
        return len(self.names)

    @property
    def state_dim(self) -> int:
        return self.A_const.shape[0]

    @property
    def input_dim(self) -> int:
        return self.B_const.shape[1]

    def matrices(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(A(θ) (n, n), B(θ) (n, m))`` for θ of shape (p,)."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_params,):
            raise ShapeError(f"theta must have shape ({self.n_params},), got {theta.shape}")
        A = self.A_const + np.tensordot(theta, self.A_basis, axes=1)
        B = self.B_const + np.tensordot(theta, self.B_basis, axes=1)
        return A, B

    def chain_gradient(self, dA: np.ndarray, dB: np.ndarray) -> np.ndarray:
        """Map gradients in (A, B) to a gradient in θ: ``g_k = <dA, A_k> + <dB, B_k>``."""
        return np.tensordot(self.A_basis, dA, axes=([1, 2], [0, 1])) + np.tensordot(
            self.B_basis, dB, axes=([1, 2], [0, 1])
        )

    def regressors(
        self, X: np.ndarray, U: np.ndarray, target: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linear regression form of eq. (4): ``x+ - f_const = Φ θ``.

        With a reference (``propagation``) the regression runs in the model's linear coordinates
        ``e + r``, ``δu + ū``, which is eq. (4) with the term d_t(θ) on the right-hand side.

        Parameters
        ----------
        X : (N, T+1, n) states; U : (N, T, m) inputs (from step 0 of the reference, if any).
        target : optional (N, T, n) regressed instead of ``x_{t+1}``.

        Returns
        -------
        Phi : (N*T*n, p) regressor matrix.
        y : (N*T*n,) targets ``x_{t+1} - A_const x_t - B_const u_t`` (``- c``, a reference's constant drift).
        """
        if self.propagation is not None:
            if target is not None:
                target = target + self.propagation.states[1 : U.shape[1] + 1]
            X, U = self.propagation.linear_coordinates(X, U)
        xt, ut = X[:, :-1], U
        xn = X[:, 1:] if target is None else target
        y = xn - xt @ self.A_const.T - ut @ self.B_const.T
        if self.propagation is not None and self.propagation.offset is not None:
            y = y - self.propagation.offset  # the model's known constant drift c is not regressed
        p = self.n_params
        entries = self._unit_entries()
        if entries is None:
            # column k: A_k x_t + B_k u_t, for every (i, t)
            Phi = np.einsum("kab,ntb->ntak", self.A_basis, xt) + np.einsum("kab,ntb->ntak", self.B_basis, ut)
        else:
            # every A_k, B_k is one unit entry: the column is a copy of one state or input series,
            # exactly what the sums above give (1·x plus zeros), without the dense sums
            columns = np.zeros((p,) + xt.shape[:2] + (self.state_dim,))
            for k, (in_A, a, b) in enumerate(entries):
                columns[k, :, :, a] = (xt if in_A else ut)[:, :, b]
            return columns.reshape(p, -1).T, y.reshape(-1)  # (N T n, p), column-major like LAPACK wants
        return Phi.reshape(-1, p), y.reshape(-1)

    def _unit_entries(self) -> list[tuple[bool, int, int]] | None:
        """``[(in A?, row, column)]`` when every parameter moves exactly one entry of A or B by 1·θ_k; else None."""
        entries = []
        for k in range(self.n_params):
            nz_A, nz_B = np.argwhere(self.A_basis[k] != 0), np.argwhere(self.B_basis[k] != 0)
            if len(nz_A) + len(nz_B) != 1:
                return None
            in_A = len(nz_A) == 1
            a, b = (nz_A if in_A else nz_B)[0]
            if (self.A_basis[k] if in_A else self.B_basis[k])[a, b] != 1.0:
                return None
            entries.append((in_A, int(a), int(b)))
        return entries

    def predict(self, theta: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """One-step predictions ``A x_t + B u_t + d_t`` of shape (N, T, n)."""
        A, B = self.matrices(theta)
        prediction = X[:, :-1] @ A.T + U @ B.T
        drift = self.drift(A, B, U.shape[1])
        return prediction if drift is None else prediction + drift


class Plant(Protocol):
    """The true simulator of a regulation task (a linear benchmark, a plugin): what the deployment metric V
    (eq. (3)) and the regulation task fly. Models never see its internals.

    ``state_dim`` and ``input_dim`` are the measured state and the input the models see. ``simulate`` runs a
    batch in closed loop under given disturbances; ``apply_inputs`` runs an open-loop input sequence. A tracking
    plant (the quadrotor's, with its wind and reference) is flown by its own task and is not one of these.
    """

    state_dim: int
    input_dim: int

    def sample_initial_states(self, rng: np.random.Generator, count: int) -> np.ndarray: ...

    def sample_disturbances(self, rng: np.random.Generator, count: int, horizon: int) -> np.ndarray: ...

    def simulate(self, x0: np.ndarray, policy: Policy, disturbances: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def apply_inputs(self, x0: np.ndarray, U: np.ndarray, disturbances: np.ndarray) -> np.ndarray: ...
