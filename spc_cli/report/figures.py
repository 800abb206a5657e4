"""The report's figures: the refine paths, the bias decomposition, the flight budget and the test flights. The one
module of the report that draws (and the only one that imports matplotlib). Pure: frames in, Figures out."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.ticker import FuncFormatter, NullFormatter  # noqa: E402

from ..methods import METHODS, base_method, split_method  # noqa: E402
from .labels import method_label  # noqa: E402

__all__ = [
    "GRID_COLUMNS",
    "method_color",
    "method_style",
    "figure_surrogate_and_bound",
    "figure_paths",
    "figure_bias_decomposition",
    "figure_trajectories",
    "figure_position_error",
    "figure_deployment_vs_flights",
]

_SEED_STYLES = ("-", "--", ":", "-.")

#: one palette for every figure of a report: a colour and a marker per model, in the registry's order (tab10's
#: grey first, for TPC, then its other nine, then tab20's light shades), so that no two models share either;
#: a disturbance treatment keeps its model's colour and marker and draws its own line style
_PALETTE = [
    matplotlib.colormaps["tab10"](7),
    *(matplotlib.colormaps["tab10"](i) for i in range(10) if i != 7),
    *(matplotlib.colormaps["tab20"](i) for i in range(1, 20, 2) if i != 15),
]
_MARKERS = ("o", "s", "D", "^", "v", "P", "X", "*", "<", ">", "h", "p", "d", "8", "H", "1", "2", "3", "4")
_MODEL_STYLE = {name: (_PALETTE[i], _MARKERS[i]) for i, name in enumerate(METHODS)}
_TREATMENT_LINES = {"none": "-", "preview": "--", "preview-full": ":", "dob": "-."}


def method_color(name: str):
    """The plot colour of a controller: its model's (a treatment or a reading keeps it)."""
    return _MODEL_STYLE[base_method(name)][0]


def method_style(name: str, points: int) -> dict:
    """Line keywords of a controller's bold line of ``points`` points: its model's colour and marker (about eight
    markers along the line) and its treatment's line style."""
    color, marker = _MODEL_STYLE[base_method(name)]
    treatment = split_method(name)[1]
    return {
        "color": color,
        "marker": marker,
        "ms": 4,
        "markevery": max(1, points // 8),
        "ls": _TREATMENT_LINES[treatment],
    }


def _wrapped(label: str, width: int = 46) -> str:
    """A legend entry on lines of at most ``width`` characters (a long stop summary does not widen the figure)."""
    import textwrap

    return "\n".join(textwrap.wrap(label, width, break_on_hyphens=False)) or label


def _plain(value: float, _position=None) -> str:
    return f"{value:g}"


def _finish(fig: plt.Figure) -> plt.Figure:
    """Plain tick labels on every log axis (1.1, 0.02, 300; never 1.1×10⁰), then the layout."""
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if axis.get_scale() in ("log", "symlog"):
                axis.set_major_formatter(FuncFormatter(_plain))
                axis.set_minor_formatter(FuncFormatter(_plain) if _narrow(axis) else NullFormatter())
    fig.tight_layout()
    return fig


def _narrow(axis) -> bool:
    """A log axis within one decade: its minor ticks are its only labels (plain, too)."""
    lo, hi = sorted(abs(v) for v in axis.get_view_interval())
    return lo > 0 and hi / lo < 10.0


def _seed_legend(ax, seeds: list[int]) -> None:
    """Which line style is which seed (styles repeat every four seeds)."""
    for k, style in enumerate(_SEED_STYLES[: len(seeds)]):
        named = ", ".join(str(s) for s in seeds[k :: len(_SEED_STYLES)])
        ax.plot([], [], color="0.35", ls=style, lw=1.2, label=f"seed {named}")


def _drawn(traces: dict[str, list[pd.DataFrame]]) -> tuple[dict[str, list[pd.DataFrame]], list[str]]:
    """The methods with a path to draw (a seed that took at least one step), and those without (an empty panel)."""
    drawn = {m: t for m, t in traces.items() if any(len(tr) > 1 for tr in t)}
    return drawn, [m for m in traces if m not in drawn]


def _not_drawn_note(fig: plt.Figure, left_out: list[str]) -> None:
    if left_out:
        names = ", ".join(method_label(m) for m in left_out)
        fig.suptitle(f"not drawn (stopped at its start on every seed): {names}", fontsize=8, y=1.0)


#: panels per row of a per-method figure: a grid that fits the page width, not one long row
GRID_COLUMNS = 4


def _per_method_axes(methods: list[str], height: float = 3.2, rows_per_method: int = 1):
    """A grid of panels, ``GRID_COLUMNS`` methods per row; each method gets ``rows_per_method`` stacked panels.

    Returns the figure and, per method, its list of axes (top to bottom); unused panels are hidden.
    """
    columns = min(GRID_COLUMNS, max(len(methods), 1))
    blocks = -(-len(methods) // columns)
    fig, axes = plt.subplots(
        blocks * rows_per_method, columns, figsize=(4.2 * columns, height * blocks * rows_per_method), squeeze=False
    )
    per_method = []
    for index in range(blocks * columns):
        block, column = divmod(index, columns)
        stack = [axes[block * rows_per_method + r, column] for r in range(rows_per_method)]
        if index < len(methods):
            per_method.append(stack)
        else:
            for ax in stack:
                ax.set_visible(False)
    return fig, per_method


def _spans_decades(values: np.ndarray, decades: float = 2.0) -> bool:
    """True when the positive finite values span more than ``decades`` orders of magnitude (then plot on log)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    return v.size > 1 and np.log10(v.max() / v.min()) > decades


def figure_surrogate_and_bound(traces: dict[str, list[pd.DataFrame]], seeds: list[int]) -> plt.Figure:
    """Per method: top, surrogate L̃(θ^(k)) per seed (``seeds``: the traces' seeds, in order; the legend says
    which line style is which); bottom, min_{j<k} ‖G_η‖² against Theorem 5's bound. A method that stopped at its
    start on every seed has nothing to draw: it is named above the panels instead of getting an empty one."""
    traces, left_out = _drawn(traces)
    methods = list(traces)
    fig, panels = _per_method_axes(methods, height=3.0, rows_per_method=2)
    for method, (top, bottom) in zip(methods, panels, strict=True):
        losses = []
        for s, tr in enumerate(traces[method]):
            ls = _SEED_STYLES[s % len(_SEED_STYLES)]
            top.plot(tr["iter"], tr["loss"], color=method_color(method), ls=ls, lw=1.2)
            losses.append(tr["loss"].to_numpy(dtype=float))
            bottom.semilogy(
                tr["iter"],
                tr["min_gm_sq"],
                color=method_color(method),
                lw=1.2,
                label="min_{j<k} ‖G(θ^(j))‖²" if s == 0 else None,
            )
            bottom.semilogy(
                tr["iter"],
                tr["gm_bound"],
                color="k",
                ls="--",
                lw=1.0,
                label="Theorem 5's bound (the form of the step rule)" if s == 0 else None,
            )
            upd = tr[tr["theta_emp_updated"]]
            if len(upd):
                top.plot(upd["iter"], upd["loss"], "k|", ms=8, label="θ_emp update" if s == 0 else None)
        values = np.concatenate(losses) if losses else np.array([])
        if np.nanmin(values, initial=np.inf) <= 0 and np.nanmax(np.abs(values), initial=0) > 1e2:
            top.set_yscale("symlog", linthresh=1.0)  # a surrogate that falls far below zero
        elif _spans_decades(values):
            top.set_yscale("log")
        top.set_title(method_label(method))
        top.set_xlabel("iteration k")
        top.set_ylabel("surrogate L̃(θ^(k))")
        bottom.set_xlabel("iteration k")
        bottom.set_ylabel("squared gradient mapping")
        _seed_legend(top, seeds[: len(traces[method])])
        top.legend(fontsize=7)
        bottom.legend(fontsize=7)
    _not_drawn_note(fig, left_out)
    return _finish(fig)


def _carried(curves: list[pd.Series]) -> pd.DataFrame:
    """Seeds' curves on one index, each carried forward past its own end (a stopped method stays where it is)."""
    frame = pd.concat(curves, axis=1).sort_index()
    return frame.ffill()


def figure_paths(
    traces: dict[str, list[pd.DataFrame]],
    column: str,
    ylabel: str,
    title: str,
    stops: dict[str, str],
    relative_to_start: bool = True,
) -> plt.Figure:
    """A trace column along the refine paths: rows the step rule of refine.optimizer / @lipschitz, columns against
    iterations / evaluations; each method's legend entry says how its runs stopped (``stops``: method -> its
    stop counts, e.g. ``converged 3/3``).

    Each seed faint, the median over seeds bold (seeds that stopped early carry their last value). The
    y axis is logarithmic; a column that changes sign (a surrogate that goes below zero) gets a
    symmetric log scale.
    """
    groups = {
        "the step rule of refine.optimizer": {m: t for m, t in traces.items() if not m.endswith("@lipschitz")},
        "@lipschitz (η = 1/L̂_∇, the paper's rule)": {m: t for m, t in traces.items() if m.endswith("@lipschitz")},
    }
    groups = {k: v for k, v in groups.items() if v}
    fig, axes = plt.subplots(len(groups), 2, figsize=(15.0, 3.8 * len(groups)), squeeze=False)
    signed = False
    for row, (group, methods) in enumerate(groups.items()):
        for col, x in enumerate(("iter", "evaluations")):
            ax = axes[row, col]
            for method, trs in methods.items():
                color = method_color(method)
                curves = []
                for tr in trs:
                    y = tr[column].to_numpy(dtype=float)
                    if relative_to_start:
                        y = y / abs(y[0]) if y[0] != 0 else y
                    signed = signed or bool(np.nanmin(y) <= 0)
                    # dropna: V traced every k-th iterate (refine.deployment_trace_every) is NaN between
                    curve = pd.Series(y, index=tr[x].to_numpy(dtype=float)).dropna().groupby(level=0).last()
                    curves.append(curve)
                    ax.plot(curve.index, curve.to_numpy(), color=color, lw=0.7, alpha=0.25)
                median = _carried(curves).median(axis=1)
                label = _wrapped(f"{method_label(method)} (stopped: {stops.get(method, 'n/a')})")
                ax.plot(median.index, median.to_numpy(), lw=2.0, label=label, **method_style(method, len(median)))
            ax.set_xlabel("iteration k" if x == "iter" else "objective evaluations")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{group}", fontsize=9)
            if relative_to_start:
                ax.axhline(1.0, color="0.5", lw=0.8, ls=":")
        # one legend per row, right of it: the two panels of a row draw the same methods
        axes[row, 1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    for ax in axes.ravel():
        if signed:
            ax.set_yscale("symlog", linthresh=1e-2)
        else:
            ax.set_yscale("log")
    fig.suptitle(title + " (median over seeds bold, each seed faint)", fontsize=10)
    return _finish(fig)


def figure_bias_decomposition(traces: dict[str, list[pd.DataFrame]], seeds: list[int]) -> plt.Figure:
    """Proposition 6 along the path: V(θ^(k)) − V(θ^(0)) = ΔL̃ + ΔB (the first of ``seeds``, the traces' seeds in
    order). A method that stopped at its start on that seed is named above the panels, not drawn empty."""
    traces, left_out = _drawn({m: t[:1] for m, t in traces.items()})
    methods = list(traces)
    fig, panels = _per_method_axes(methods)
    for (ax,), method in zip(panels, methods, strict=True):
        tr = traces[method][0]
        k = tr["iter"]
        dV = tr["deployment_cost"] - tr["deployment_cost"].iloc[0]
        dL = tr["loss"] - tr["loss"].iloc[0]
        dB = tr["bias"] - tr["bias"].iloc[0]
        traced = tr["deployment_cost"].notna().to_numpy()  # V is recorded every k-th iterate and at the last
        ax.plot(k[traced], dV[traced], color="k", lw=1.6, label="ΔV")
        ax.plot(k, dL, color=method_color(method), lw=1.2, label="ΔL̃ (surrogate)")
        ax.plot(k[traced], dB[traced], color="tab:purple", lw=1.2, ls="--", label="ΔB (bias)")
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_title(f"{method_label(method)} (seed {seeds[0]})")
        ax.set_xlabel("iteration k")
        ax.set_ylabel("change from θ_TPC")
        ax.legend(fontsize=7)
    _not_drawn_note(fig, left_out)
    return _finish(fig)


def _position_error(roll: pd.DataFrame) -> np.ndarray:
    """‖p − p_ref‖ along one flight (T+1,)."""
    return np.sqrt((roll.x0 - roll.r0) ** 2 + (roll.x1 - roll.r1) ** 2 + (roll.x2 - roll.r2) ** 2).to_numpy()


def figure_trajectories(rollouts: dict[str, pd.DataFrame], seed: int) -> plt.Figure:
    """One test flight of every controller: the top view against the reference, framed on the reference (a
    controller that leaves the frame is named in the legend), and the position error along the path (log scale),
    where the differences between controllers show."""
    fig, (top, along) = plt.subplots(1, 2, figsize=(12.0, 4.8), gridspec_kw={"width_ratios": [1.0, 1.35]})
    first = next(iter(rollouts.values()))
    top.plot(first.r0, first.r1, color="k", ls="--", lw=1.4, label="reference")
    span = np.array([[first.r0.min(), first.r0.max()], [first.r1.min(), first.r1.max()]])
    margin = 0.15 * max(float(np.ptp(span[0])), float(np.ptp(span[1])), 1e-3)
    path = np.concatenate(
        [[0.0], np.cumsum(np.hypot(np.diff(first.r0), np.diff(first.r1)) + np.abs(np.diff(first.r2)))]
    )
    for method, roll in rollouts.items():
        outside = bool(
            (roll.x0 < span[0, 0] - margin).any()
            or (roll.x0 > span[0, 1] + margin).any()
            or (roll.x1 < span[1, 0] - margin).any()
            or (roll.x1 > span[1, 1] + margin).any()
        )
        label = method_label(method) + (" (leaves the frame)" if outside else "")
        style = method_style(method, len(roll))
        top.plot(roll.x0, roll.x1, lw=1.0, label=label, **style)
        along.semilogy(path, np.maximum(_position_error(roll), 1e-4), lw=1.1, label=method_label(method), **style)
    top.set_xlim(span[0, 0] - margin, span[0, 1] + margin)
    top.set_ylim(span[1, 0] - margin, span[1, 1] + margin)
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_aspect("equal", adjustable="box")
    top.set_title(f"top view of one test flight (seed {seed})", fontsize=10)
    top.legend(fontsize=7, loc="best")
    along.set_xlabel("distance along the reference path (m)")
    along.set_ylabel("position error ‖p − p_ref‖ (m)")
    along.set_title("the position error along the path, the same flight", fontsize=10)
    along.grid(True, which="both", alpha=0.2)
    return _finish(fig)


def figure_position_error(rollouts: dict[str, list[pd.DataFrame]], dt_s: float, seed: int) -> plt.Figure:
    """‖p − p_ref‖ over time: mean over the test flights (line) and their range (band); log scale where the
    controllers' errors span decades, so that one diverging controller does not flatten the others."""
    fig, ax = plt.subplots(figsize=(8.0, 3.6))
    means = []
    for method, runs in rollouts.items():
        err = np.stack([_position_error(r) for r in runs])
        t = np.arange(err.shape[1]) * dt_s
        style = method_style(method, len(t))
        ax.plot(t, err.mean(0), lw=1.2, label=method_label(method), **style)
        ax.fill_between(t, err.min(0), err.max(0), color=style["color"], alpha=0.15, lw=0)
        means.append(err.mean(0))
    if means and _spans_decades(np.concatenate(means)):
        ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error ‖p − p_ref‖ (m)")
    ax.set_title(f"Tracking error over the flight (mean and range over test flights, seed {seed})")
    ax.legend(fontsize=7, ncol=2)
    return _finish(fig)


def figure_deployment_vs_flights(traces: dict[str, list[pd.DataFrame]]) -> plt.Figure:
    """V(θ) / V(θ_TPC) against the plant flights used: the median over seeds (bold) and each seed (faint)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for method, trs in traces.items():
        color = method_color(method)
        curves = []
        for tr in trs:
            # the iterate in force when each batch of flights arrives (and at the start)
            at = tr.groupby("flights", sort=True).tail(1) if METHODS[base_method(method)].step_rule else tr
            curve = (at.set_index("flights")["deployment_cost"] / tr["deployment_cost"].iloc[0]).dropna()
            curves.append(curve)
            ax.plot(curve.index, curve.to_numpy(), color=color, lw=0.7, alpha=0.25)
        median = pd.concat(curves, axis=1).median(axis=1)
        style = {**method_style(method, len(median)), "markevery": 1}  # one marker per batch of flights
        ax.plot(median.index, median.to_numpy(), lw=2.0, label=f"{method_label(method)} (median of {len(trs)} seeds)",
                **style)  # fmt: skip
    ax.axhline(1.0, color="0.5", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel("plant flights used (training + on-policy)")
    ax.set_ylabel("V(θ) / V(θ_TPC)  (log scale)")
    ax.set_title("Deployment cost against the flight budget")
    ax.legend(fontsize=8)
    return _finish(fig)
