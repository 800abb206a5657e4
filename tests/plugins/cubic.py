"""Test plugin: an oscillator with a softening cubic spring, which a wrong controller can destabilize.

State x = [position (m), velocity (m/s)], input u = [force (N)]. The true spring force is
k·pos − k₃·pos³: it holds the mass near the origin, but past |pos| = sqrt(k/k₃) it pushes outward and
the plant escapes (the Euler step overflows within a few steps). The prediction model is the linear
part, the Euler discretization with θ = (k/m, c/m, 1/m), affine in θ:

    A(θ) = [[1, dt], [−θ₀ dt, 1 − θ₁ dt]],   B(θ) = [[0], [θ₂ dt]].
"""

from __future__ import annotations

import numpy as np


class CubicSpringOscillator:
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
        self.m, self.k, self.k3, self.c, self.dt = mass_kg, stiffness_n_m, cubic_softening_n_m3, damping_n_s_m, dt_s
        self.noise_std, self.x0_std = noise_std, x0_std
        self.nan_below = nan_below  # for the tests: a broken plugin, NaN for states of |pos| below this
        self.state_dim, self.input_dim = 2, 1
        self.parameter_names = ("stiffness_per_mass", "damping_per_mass", "inverse_mass")
        self.nominal_theta = np.array([stiffness_n_m / mass_kg, damping_n_s_m / mass_kg, 1.0 / mass_kg])
        self.input_bounds = (np.array([-force_max_n]), np.array([force_max_n]))
        self.theta_true = None  # the cubic term is outside the model class

    def matrices(self, theta):
        dt = self.dt
        A = np.array([[1.0, dt], [-theta[0] * dt, 1.0 - theta[1] * dt]])
        B = np.array([[0.0], [theta[2] * dt]])
        return A, B

    def derivatives(self, theta):
        dt = self.dt
        dA = np.zeros((3, 2, 2))
        dB = np.zeros((3, 2, 1))
        dA[0, 1, 0] = -dt
        dA[1, 1, 1] = -dt
        dB[2, 1, 0] = dt
        return dA, dB

    def sample_initial_states(self, rng, count):
        return rng.standard_normal((count, 2)) * self.x0_std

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
