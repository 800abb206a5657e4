"""Test plugin: an oscillator with a softening cubic spring, which a wrong controller can destabilize.

State x = [position (m), velocity (m/s)], input u = [force (N)]. The true spring force is
k·pos − k₃·pos³: it holds the mass near the origin, but past |pos| = sqrt(k/k₃) it pushes outward and
the plant escapes (the Euler step overflows within a few steps). The prediction model is the linear
part, the Euler discretization with θ = (k/m, c/m, 1/m), affine in θ:

    A(θ) = [[1, dt], [−θ₀ dt, 1 − θ₁ dt]],   B(θ) = [[0], [θ₂ dt]].
"""

from __future__ import annotations

import numpy as np

from .msd import MassSpringDamper


class CubicSpringOscillator(MassSpringDamper):
    """The mass-spring-damper's model, state and inputs (no friction); only the true plant's spring differs."""

    def __init__(
        self,
        mass_kg=1.0,
        stiffness_n_m=2.0,
        cubic_softening_n_m3=0.5,
        damping_n_s_m=0.4,
        dt_s=0.05,
        noise_std=0.01,
        x0_std=0.3,
        force_max_n=5.0,
        nan_below=None,
    ):
        super().__init__(mass_kg, stiffness_n_m, damping_n_s_m, 0.0, dt_s, noise_std, x0_std, force_max_n)
        self.k3 = cubic_softening_n_m3
        self.nan_below = nan_below  # for the tests: a broken plugin, NaN for states of |pos| below this
        self.theta_true = None  # the cubic term is outside the model class

    def step(self, x, u, t, noise):
        """The true plant: the softening spring and the damper, with process noise on the velocity."""
        pos, vel = x[:, 0], x[:, 1]
        with np.errstate(over="ignore", invalid="ignore"):  # an escaping state overflows: the pipeline sees Inf
            force = u[:, 0] - self.k * pos + self.k3 * pos**3 - self.c * vel
            vel_next = vel + self.dt * force / self.m + self.noise_std * noise[:, 1]
            pos_next = pos + self.dt * vel
        out = np.stack([pos_next, vel_next], axis=1)
        if self.nan_below is not None:
            out[np.abs(pos) < self.nan_below] = np.nan
        return out
