"""Known-answer objectives the optimizer's tests share (tests/optim/, and the rounding probe's in tests/methods/)."""

from __future__ import annotations

import numpy as np

from spc_cli.optim import OptimizerSettings, optimize
from spc_cli.surrogates import SurrogateEvaluation


def quadratic(H, c):
    def objective(theta, _emp):
        d = theta - c
        return SurrogateEvaluation(value=0.5 * d @ H @ d, gradient=H @ d, self_cost=0.5 * d @ H @ d)

    return objective


def run(objective, start, box, rng_seed=0, update=None, **settings):
    return optimize(
        objective,
        start,
        start,
        box,
        OptimizerSettings(**settings),
        np.random.default_rng(rng_seed),
        update_theta_emp=update,
    )
