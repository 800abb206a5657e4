"""Typed errors. The CLI maps each class to an exit code and a one-line message.

Exit codes
----------
2  user error: invalid config, missing or stale input artifact, bad data.
3  numerical failure: solver not solved, non-finite iterate.
"""

from __future__ import annotations

__all__ = [
    "SpcError",
    "ConfigError",
    "ArtifactError",
    "StaleArtifactError",
    "DataError",
    "ShapeError",
    "NumericalError",
    "SolverError",
]


class SpcError(Exception):
    """Base class of every error the pipeline raises on purpose."""

    exit_code = 2


class ConfigError(SpcError, ValueError):
    """The YAML config is malformed or a field has an invalid value."""


class ArtifactError(SpcError):
    """An input artifact is missing, unreadable or has the wrong content."""


class StaleArtifactError(ArtifactError):
    """An input artifact comes from another config or was changed after it was written."""


class DataError(SpcError, ValueError):
    """Data contain NaN/Inf or otherwise cannot be used."""


class ShapeError(SpcError, ValueError):
    """An array has the wrong shape."""


class NumericalError(SpcError, ArithmeticError):
    """A numerical procedure failed (non-finite loss or gradient, singular system)."""

    exit_code = 3


class SolverError(NumericalError):
    """A QP solve did not return status Solved."""

    def __init__(self, message: str, status: str = "", step: int | None = None):
        super().__init__(message)
        self.status = status
        self.step = step
