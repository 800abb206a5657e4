"""Θ: the compact convex parameter set of Assumption 2, the trust region inside it, and the box of a config."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ShapeError
from ..schema import config_error

__all__ = ["Box", "trust_region", "resolve_box"]


@dataclass(frozen=True)
class Box:
    """The compact convex parameter set Θ = {lower ≤ θ ≤ upper} (Assumption 2).

    Attributes
    ----------
    lower, upper : (p,) bounds, lower ≤ upper.
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        if self.lower.shape != self.upper.shape:
            raise ShapeError(f"box bounds differ in shape: {self.lower.shape} vs {self.upper.shape}")

    @classmethod
    def around(cls, center: np.ndarray, radius: float) -> Box:
        return cls(center - radius, center + radius)

    def project(self, theta: np.ndarray) -> np.ndarray:
        """Euclidean projection Π_Θ onto the box."""
        return np.clip(theta, self.lower, self.upper)

    def at_bound(self, theta: np.ndarray) -> np.ndarray:
        """(p,) bool: the coordinates at a bound (to relative tolerance 1e-9 of the box width)."""
        tol = 1e-9 * np.maximum(self.upper - self.lower, 1.0)
        return (theta <= self.lower + tol) | (theta >= self.upper - tol)

    def on_boundary_fraction(self, theta: np.ndarray) -> float:
        """Share of coordinates at a bound."""
        return float(np.mean(self.at_bound(theta)))

    @property
    def width(self) -> np.ndarray:
        return self.upper - self.lower

    @property
    def half_widths(self) -> np.ndarray:
        """(p,) the box half-widths, 1 where a coordinate's box is a point: the unit of box-scaled coordinates."""
        half = 0.5 * self.width
        return np.where(half > 0, half, 1.0)


def trust_region(box: Box, center: np.ndarray, radius: float) -> Box:
    """Θ ∩ {θ : |θ − center| ≤ radius · D} in box-scaled coordinates (D: Θ's half-widths), entry by entry."""
    reach = radius * box.half_widths
    return Box(np.maximum(box.lower, center - reach), np.minimum(box.upper, center + reach))


def resolve_box(
    box: Any,
    center: np.ndarray,
    admissible_lower: np.ndarray,
    admissible_upper: np.ndarray,
    source: str = "<config>",
    names: tuple[str, ...] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Θ = the config box around ``center`` (θ_TPC or θ_nominal), intersected with the admissible range.

    Returns
    -------
    (lower (p,), upper (p,)). Raises ConfigError naming ``refine.box`` when some parameter has no
    admissible value in the box.
    """
    if box.radius is not None:
        lo, hi = center - box.radius, center + box.radius
    elif box.relative is not None:
        half = box.relative * np.abs(center)
        lo, hi = center - half, center + half
    else:
        lo, hi = np.array(box.lower, dtype=float), np.array(box.upper, dtype=float)
    lo, hi = np.maximum(lo, admissible_lower), np.minimum(hi, admissible_upper)
    empty = np.flatnonzero(lo > hi)
    if empty.size:
        k = int(empty[0])
        label = names[k] if names is not None else f"parameter {k}"
        explicit = box.lower is not None and box.upper is not None
        raise config_error(
            source,
            "refine.box",
            f"[{box.lower[k]:g}, {box.upper[k]:g}] for {label}"  # explicit: both set
            if explicit
            else box.model_dump(exclude_none=True),
            f"a box that leaves every parameter an admissible value; {label}"
            + (f" (and {empty.size - 1} more)" if empty.size > 1 else "")
            + " has none: "
            f"its physical range is [{admissible_lower[k]:g}, {admissible_upper[k]:g}]"
            + (f" and the box around {center[k]:.4g} misses it" if box.lower is None else ""),
        )
    return lo, hi
