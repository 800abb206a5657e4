"""The report's figures (spc_cli/report/figures.py): one colour and marker per model from one palette, legends that
say how each method stopped and which line is which seed, plain tick labels, and no empty panels."""

from __future__ import annotations

import io
import warnings

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from spc_cli.methods import DISTURBANCE_TREATMENTS, METHODS
from spc_cli.report.figures import (
    figure_bias_decomposition,
    figure_paths,
    figure_surrogate_and_bound,
    method_color,
    method_style,
)


def trace(n: int, start: float = 1.0, ratio: float = 0.97) -> pd.DataFrame:
    """A refine trace of ``n`` rows (iterations 0..n−1) whose loss and V fall geometrically from ``start``."""
    k = np.arange(n)
    values = start * ratio**k
    return pd.DataFrame(
        {
            "iter": k,
            "evaluations": k + 1,
            "loss": values,
            "deployment_cost": values,
            "bias": 0.0 * values,
            "min_gm_sq": values,
            "gm_bound": 2 * values,
            "theta_emp_updated": np.zeros(n, dtype=bool),
        }
    )


def tick_texts(fig: plt.Figure) -> list[str]:
    fig.canvas.draw()
    return [t.get_text() for ax in fig.axes for axis in (ax.xaxis, ax.yaxis) for t in axis.get_ticklabels(which="both")]


def legend_texts(fig: plt.Figure) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def test_every_model_has_its_own_colour_and_marker_and_a_treatment_keeps_them_with_its_own_line_style():
    styles = [method_style(m, 40) for m in METHODS]
    assert len({tuple(s["color"]) for s in styles}) == len(METHODS)  # e.g. F-SPC and PC-DiffCtrl are not both blue
    assert len({s["marker"] for s in styles}) == len(METHODS)
    plain = method_style("tpc", 40)
    lines = {plain["ls"]}
    for t in DISTURBANCE_TREATMENTS:
        treated = method_style(f"tpc+{t}", 40)
        assert treated["color"] == plain["color"] and treated["marker"] == plain["marker"]
        lines.add(treated["ls"])
    assert len(lines) == 1 + len(DISTURBANCE_TREATMENTS)
    assert method_color("cw-reg@0.1") == method_color("cw-reg") == method_color("cw-reg@lipschitz")


def test_a_paths_legend_says_how_each_method_stopped_and_no_panel_is_titled_converged():
    traces = {"f-spc": [trace(30), trace(12)], "f-spc@lipschitz": [trace(10), trace(10)]}
    traces["u-spc-onpolicy"] = [trace(25), trace(25)]
    stops = {"f-spc": "converged 1/2, iteration-limit 1/2", "f-spc@lipschitz": "iteration-limit 2/2"}
    stops["u-spc-onpolicy"] = (
        "5 rounds over 2 seeds: converged ×3, stationary ×2; flights unusable (an update failed) 1/2"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a long stop summary still fits: no "tight layout not applied"
        fig = figure_paths(traces, "deployment_cost", "V / V(0)", "V along the paths", stops)
        fig.savefig(io.BytesIO(), format="png")
    legends = [" ".join(text.split()) for text in legend_texts(fig)]  # an entry is wrapped onto lines
    assert "F-SPC (stopped: converged 1/2, iteration-limit 1/2)" in legends
    assert "F-SPC @lipschitz (stopped: iteration-limit 2/2)" in legends
    assert not any("converged" in ax.get_title() for ax in fig.axes)
    plt.close(fig)


def test_log_axes_have_plain_tick_labels():
    narrow = {"f-spc": [trace(40, start=1.2, ratio=0.995)]}  # within one decade: the minor ticks are the labels
    wide = {"f-spc": [trace(200, start=1e3, ratio=0.9)]}
    for traces in (narrow, wide):
        fig = figure_paths(traces, "deployment_cost", "V", "V", {"f-spc": "converged 1/1"}, relative_to_start=False)
        texts = [t for t in tick_texts(fig) if t]
        assert texts and not [t for t in texts if "10^" in t or "×" in t or "$" in t], texts
        plt.close(fig)


def test_a_method_stopped_at_its_start_gets_no_empty_panel_but_is_named():
    traces = {"f-spc": [trace(20), trace(20)], "u-spc": [trace(1), trace(1)]}
    for fig in (figure_surrogate_and_bound(traces, [3, 7]), figure_bias_decomposition(traces, [3, 7])):
        titled = [ax.get_title() for ax in fig.axes if ax.get_visible() and ax.get_title()]
        assert titled and all("U-SPC" not in title for title in titled)
        assert "U-SPC" in fig._suptitle.get_text() and "stopped at its start" in fig._suptitle.get_text()
        plt.close(fig)


@pytest.mark.parametrize("seeds", [[3, 7], [0, 1, 2, 3, 4, 5]])
def test_the_seed_legend_names_the_seed_of_each_line_style(seeds):
    fig = figure_surrogate_and_bound({"f-spc": [trace(20) for _ in seeds]}, seeds)
    legends = legend_texts(fig)
    if len(seeds) == 2:
        assert "seed 3" in legends and "seed 7" in legends
    else:  # four line styles: the fifth and sixth seeds share the first two
        assert "seed 0, 4" in legends and "seed 1, 5" in legends and "seed 2" in legends
    bias = figure_bias_decomposition({"f-spc": [trace(20) for _ in seeds]}, seeds)
    assert bias.axes[0].get_title() == f"F-SPC (seed {seeds[0]})"
    plt.close(fig)
    plt.close(bias)
