"""Example plugin: a mass-spring-damper whose true plant has Coulomb friction the model does not know.

State x = [position (m), velocity (m/s)], input u = [force (N)]. The prediction model is the
Euler discretization with θ = (k/m, c/m, 1/m), affine in θ:

    A(θ) = [[1, dt], [−θ₀ dt, 1 − θ₁ dt]],   B(θ) = [[0], [θ₂ dt]].
"""

from __future__ import annotations

import numpy as np


class MassSpringDamper:
    def __init__(
        self,
        mass_kg=1.0,
        stiffness_n_m=2.0,
        damping_n_s_m=0.4,
        friction_n=0.3,
        dt_s=0.05,
        noise_std=0.01,
        x0_std=1.0,
        force_max_n=5.0,
        fail_at_step=None,
    ):
        self.m, self.k, self.c, self.mu, self.dt = mass_kg, stiffness_n_m, damping_n_s_m, friction_n, dt_s
        self.noise_std, self.x0_std = noise_std, x0_std
        self.fail_at_step = fail_at_step  # for the tests: a plant that breaks down mid-run
        self.state_dim, self.input_dim = 2, 1
        self.parameter_names = ("stiffness_per_mass", "damping_per_mass", "inverse_mass")
        self.nominal_theta = np.array([stiffness_n_m / mass_kg, damping_n_s_m / mass_kg, 1.0 / mass_kg])
        self.input_bounds = (np.array([-force_max_n]), np.array([force_max_n]))
        self.theta_true = None  # the friction is outside the model class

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
        """The true plant: spring, damper and Coulomb friction, with process noise on the velocity."""
        if self.fail_at_step is not None and t == self.fail_at_step:
            raise RuntimeError(f"plant broke down at step {t}")
        pos, vel = x[:, 0], x[:, 1]
        force = u[:, 0] - self.k * pos - self.c * vel - self.mu * np.tanh(vel / 0.01)
        vel_next = vel + self.dt * force / self.m + self.noise_std * noise[:, 1]
        pos_next = pos + self.dt * vel
        return np.stack([pos_next, vel_next], axis=1)
