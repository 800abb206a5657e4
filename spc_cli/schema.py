"""What every part of the config schema shares: the strict model base, matrix types, the error format.

Below both :mod:`spc_cli.config` (the experiment schema) and the system kinds (each kind's own schema),
so that a kind defines its config model without importing the experiment config.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from .errors import ConfigError

__all__ = ["Strict", "Matrix", "Weight", "config_error", "matrix_shape", "weight_matrix", "check_weight"]

Matrix = list[list[float]]
Weight = float | list[float] | Matrix


class Strict(BaseModel):
    """A frozen config section: unknown keys, NaN and Inf are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, use_attribute_docstrings=True)


def config_error(source: str, field: str, value: Any, expected: str) -> ConfigError:
    """``<file>: <field>: got <value>; expected <what>`` (the value shortened to 80 characters)."""
    shown = json.dumps(value) if not isinstance(value, np.ndarray) else np.array2string(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return ConfigError(f"{source}: {field}: got {shown}; expected {expected}")


def matrix_shape(source: str, field: str, value: Any, rows: int | None = None, cols: int | None = None):
    """(rows, cols) of a list-of-rows matrix; ConfigError naming ``field`` if it is ragged or not that shape."""
    if not value or any(not isinstance(r, list) for r in value):
        raise config_error(source, field, value, "a non-empty list of rows")
    widths = {len(r) for r in value}
    if len(widths) != 1:
        raise config_error(source, field, value, "rows of equal length")
    shape = (len(value), widths.pop())
    if (rows is not None and shape[0] != rows) or (cols is not None and shape[1] != cols):
        want = f"a {rows if rows is not None else 'any'} x {cols if cols is not None else 'any'} matrix"
        raise config_error(source, field, f"{shape[0]} x {shape[1]} matrix", want)
    return shape


def weight_matrix(value: Any, size: int) -> np.ndarray:
    """A weight as a (size, size) matrix: a number (× identity), a list (the diagonal) or the matrix itself."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return float(arr) * np.eye(size)
    if arr.ndim == 1:
        return np.diag(arr)
    return arr


def check_weight(source: str, field: str, value: Any, size: int, positive_definite: bool) -> None:
    """A weight of eq. (2) for a (size, size) block: its shape, symmetry and (semi)definiteness."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.shape != (size,):
        raise config_error(source, field, value, f"a diagonal of length {size}")
    if arr.ndim == 2 and arr.shape != (size, size):
        raise config_error(source, field, f"{arr.shape[0]} x {arr.shape[1]} matrix", f"a {size} x {size} matrix")
    M = weight_matrix(value, size)
    if not np.allclose(M, M.T, atol=1e-12):
        raise config_error(source, field, value, "a symmetric matrix")
    eig = np.linalg.eigvalsh(M)
    if positive_definite and eig.min() <= 0:
        raise config_error(source, field, value, f"positive definite (smallest eigenvalue {eig.min():.3g})")
    if not positive_definite and eig.min() < -1e-12:
        raise config_error(source, field, value, f"positive semidefinite (smallest eigenvalue {eig.min():.3g})")
