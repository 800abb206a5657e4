"""Runs in rounds: a round that continues the last one (its warm start), the rounds as one result, and the
held-out rule's test (a round replaces the incumbent only if its paired cost is lower)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .box import Box
from .projected_gradient import OptimizerSettings
from .results import RefineResult

__all__ = ["warm_start", "concatenate_rounds", "paired_improvement_p_value"]


def concatenate_rounds(rounds: list[RefineResult], start: np.ndarray, box: Box) -> RefineResult:
    """One result of a run in rounds: their traces end to end, evaluations summed, each row's displacement from
    ``start`` (p,) in Θ's half-widths; the stop reason counts the rounds' reasons, the inner reasons are theirs."""
    trace = {}
    offset = 0
    for res in rounds:
        res.trace["evaluations"] = res.trace["evaluations"] + offset
        offset = res.trace["evaluations"][-1]
    for name in rounds[0].trace:
        trace[name] = np.concatenate([res.trace[name] for res in rounds])
    trace["iter"] = np.arange(trace["loss"].size)
    trace["round"] = np.concatenate([np.full(res.trace["loss"].size, r) for r, res in enumerate(rounds)])
    thetas = np.concatenate([res.thetas for res in rounds])
    trace["displacement_box"] = np.max(np.abs(thetas - start) / box.half_widths, axis=1)
    steps = [res.step_size for res in rounds if np.isfinite(res.step_size)]
    reasons = [res.stop_reason for res in rounds]
    summary = ", ".join(f"{reason} ×{reasons.count(reason)}" for reason in dict.fromkeys(reasons))
    return RefineResult(
        theta=rounds[-1].theta,
        step_size=min(steps) if steps else float("nan"),
        lipschitz_estimate=float("nan"),
        stop_reason=f"{len(rounds)} rounds: {summary}",
        evaluations=int(offset),
        trace=trace,
        thetas=thetas,
        scale=rounds[0].scale,
        steps=sum(res.steps for res in rounds),
        stop_detail="; ".join(f"round {r + 1}: {res.stop_detail}" for r, res in enumerate(rounds) if res.stop_detail),
        inner_reasons=tuple(reasons),
    )


def warm_start(settings: OptimizerSettings, rounds: list[RefineResult]) -> OptimizerSettings:
    """The settings of a run that continues ``rounds``: Armijo's first trial step is the step the last round
    accepted last (the settings unchanged before the first round, or when that round took no Armijo step)."""
    if not rounds or not np.isfinite(rounds[-1].last_step):
        return settings
    return replace(settings, initial_step=rounds[-1].last_step)


def paired_improvement_p_value(candidate: np.ndarray, incumbent: np.ndarray) -> float:
    """The p-value of a one-sided paired t-test that ``candidate``'s mean cost is below ``incumbent``'s.

    Both (K,) are costs of the same K flights (common random numbers: the same initial states and noise),
    so the test is on the K differences d = candidate − incumbent (scipy's ``ttest_rel``, ``alternative =
    'less'``). A flight the candidate diverged on (+inf) and the incumbent did not makes it worse (p = 1); one
    only the incumbent diverged on is a win (p = 0 when the candidate is finite everywhere). Identical costs give
    p = 1, differences of one sign and no spread p = 0 (below) or 1.
    """
    candidate, incumbent = np.asarray(candidate, dtype=float), np.asarray(incumbent, dtype=float)
    if candidate.shape != incumbent.shape or candidate.ndim != 1 or candidate.size < 2:
        raise ValueError(
            f"a paired test needs two (K,) cost arrays with K ≥ 2; got {candidate.shape}, {incumbent.shape}"
        )
    if not np.all(np.isfinite(candidate)):
        return 1.0
    if not np.all(np.isfinite(incumbent)):
        return 0.0
    d = candidate - incumbent
    if np.ptp(d) == 0.0:
        return 0.0 if d[0] < 0 else 1.0
    from scipy.stats import ttest_rel  # here, not at import: scipy.stats costs ~0.5 s of every command's start

    return float(ttest_rel(candidate, incumbent, alternative="less").pvalue)
