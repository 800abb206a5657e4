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
    "Interrupted",
    "on_signal",
    "raise_if_interrupted",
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


class Interrupted(BaseException):
    """Ctrl-C (SIGINT) or SIGTERM: stop at once. A BaseException, so that no ``except Exception`` swallows it,
    and not a KeyboardInterrupt, so that click does not turn it into an Abort. Exit code 128 + the signal."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum
        self.exit_code = 128 + signum


#: signals received and not yet acted on (a signal raised inside a C callback can be swallowed there)
PENDING: list[int] = []


def on_signal(signum, _frame) -> None:
    """The CLI's handler of SIGINT and SIGTERM: remember the signal and raise :class:`Interrupted`."""
    PENDING.append(signum)
    raise Interrupted(signum)


def raise_if_interrupted() -> None:
    """Raise :class:`Interrupted` for a signal that arrived but was swallowed (stages call it between methods)."""
    if PENDING:
        raise Interrupted(PENDING[0])
