"""The report's number formats: one sign convention (the typographic −), 4 significant digits, ``diverged`` for a
controller that destabilized the plant and ``n/a`` where a number is undefined. Pure: numbers in, text out."""

from __future__ import annotations

import numpy as np

__all__ = [
    "DIVERGED",
    "format_number",
    "format_value",
    "format_ratio",
    "format_change",
    "format_median_iqr",
    "format_gap",
    "format_gap_summary",
    "times",
    "on_seeds",
    "win_cell",
    "share",
    "size_of",
    "and_join",
    "seed_list",
    "count_flags",
]

#: what a table prints for a diverged evaluation (+inf): never a number
DIVERGED = "diverged"


def _signed(text: str) -> str:
    """One sign convention: a leading minus is the typographic − (an exponent's sign stays as it is)."""
    return "−" + text[1:] if text.startswith("-") else text


def format_number(value: float) -> str:
    """A reported number: 4 significant digits (``1.318e+07``, never ``13175055.4``), ``n/a`` when undefined."""
    if value is None or not np.isfinite(value):
        return "n/a"
    return _signed(f"{value:.4g}")


def format_value(value: float) -> str:
    """A metric's value: :func:`format_number`, and ``diverged`` for +inf (a controller that destabilized the plant)."""
    if value is not None and np.isposinf(value):
        return DIVERGED
    return format_number(value)


def format_ratio(ratio: float) -> str:
    """A ratio of a metric to a baseline's (3 significant digits); ``diverged`` for +inf, ``n/a`` when undefined."""
    if ratio is None or np.isnan(ratio):
        return "n/a"
    if np.isposinf(ratio):
        return DIVERGED
    return f"{ratio:.3g}"


def format_change(ratio: float) -> str:
    """The change new/old − 1 in the report's one sign convention: ``+12.3%`` (higher), ``−4.5%`` (lower).

    A change beyond ±1000% is a multiple instead (``×1.3e+05``), since a percentage of that size says less;
    +inf (the new one diverged) is ``diverged``.
    """
    if ratio is not None and np.isposinf(ratio):
        return DIVERGED
    if ratio is None or not np.isfinite(ratio):
        return "n/a"
    change = ratio - 1.0
    if abs(change) > 10:
        return f"×{ratio:.3g}"
    return _signed(f"{change:+.1%}")


def format_median_iqr(median: float, q1: float, q3: float, n_seeds: int = 2) -> str:
    """``median [q1, q3]`` over seeds (the report's one statistic); the median alone for one seed or where the
    quartiles agree to 1e-6 of the median (rounding, not spread); ``diverged`` where the median is +inf."""
    if np.isposinf(median):
        return DIVERGED
    if not np.isfinite(median):
        return "n/a"
    if n_seeds <= 1 or (np.isfinite(q3 - q1) and abs(q3 - q1) <= 1e-6 * abs(median)):
        return format_number(median)
    return f"{format_number(median)} [{format_value(q1)}, {format_value(q3)}]"


def format_gap(share: float) -> str:
    """A gap closed: a percentage, or a multiple of the gap where the method made it many times wider;
    ``diverged`` for −inf (the method's controller destabilized the plant)."""
    if share is not None and np.isneginf(share):
        return DIVERGED
    if share is None or not np.isfinite(share):
        return "n/a"
    return _signed(f"{share:.0%}" if abs(share) <= 10 else f"{share:.3g}×")


def format_gap_summary(median: float, q1: float, q3: float, n: int) -> str:
    """A gap closed over seeds with its quartiles and seed count: ``29% [12%, 40%] (n = 10)``; ``n/a (n = 0)``
    without one."""
    if not n:
        return "n/a (n = 0)"
    if n == 1 or format_gap(q1) == format_gap(q3):
        return f"{format_gap(median)} (n = {n})"
    return f"{format_gap(median)} [{format_gap(q1)}, {format_gap(q3)}] (n = {n})"


def times(ratio: float) -> str:
    """A ratio as a multiple: ``1.03×``, ``diverged`` for +inf, ``n/a`` when undefined."""
    text = format_ratio(ratio)
    return text if text in ("diverged", "n/a") else text + "×"


def on_seeds(k: int, n: int, total: int) -> str:
    """``3/10 seeds``; where fewer seeds count than there are, ``3/7 counted seeds (of 10)``."""
    if n == total:
        return f"{k}/{n} seeds"
    return f"{k}/{n} counted seed{'s' if n != 1 else ''} (of {total})"


def win_cell(k: int, n: int, total: int) -> str:
    """A win count over the seeds that count: ``7/10``, or ``5/7 (of 10)`` where fewer count."""
    return f"{k}/{n}" if n == total else f"{k}/{n} (of {total})"


def share(k: int, n: int) -> str:
    """``7/10 (70%)``; ``0/0`` for none."""
    return f"{k}/{n} ({k / n:.0%})" if n else "0/0"


def size_of(factor: float) -> str:
    """A gap's new size relative to the old: ``150% of its size``, ``1.09e+03× its size``."""
    return f"{factor:.3g}× its size" if factor > 10 else f"{factor:.0%} of its size"


def and_join(names: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def seed_list(seeds: list[int]) -> str:
    """``seed 3`` or ``seeds 0, 2``."""
    return f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"


def count_flags(flags) -> str:
    """``k/n``: the flags that are set of those recorded (None and NaN are not recorded)."""
    flags = [bool(f) for f in flags if f is not None and not (isinstance(f, float) and np.isnan(f))]
    return f"{sum(flags)}/{len(flags)}"
