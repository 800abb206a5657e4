"""A run that continues earlier rounds starts Armijo's search at the step the last round accepted last, and
keeps its settings when there is no such step (no rounds yet, or a rule without Armijo steps)."""

from __future__ import annotations

import numpy as np

from spc_cli.optim import OptimizerSettings, RefineResult, warm_start


def result(last_step):
    return RefineResult(theta=np.zeros(2), step_size=0.1, lipschitz_estimate=np.nan, stop_reason="converged",
                        evaluations=3, last_step=last_step)  # fmt: skip


def test_a_continued_run_starts_from_the_last_accepted_step():
    settings = OptimizerSettings(rule="armijo", initial_step=1.0, sigma=0.3)
    continued = warm_start(settings, [result(0.5), result(0.25), result(0.125)])  # the last round's, not another's
    assert continued.initial_step == 0.125 and continued.sigma == 0.3 and continued.rule == "armijo"
    assert warm_start(settings, []) is settings
    assert warm_start(settings, [result(0.5), result(0.25), result(np.nan)]) is settings
