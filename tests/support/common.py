"""Paths and helpers shared by test modules in several directories (a test module imports no other test module)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

#: the repository root (this file is tests/support/common.py)
ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
SMOKE_QUAD = ROOT / "configs" / "smoke-quadrotor.yaml"
QUADROTOR = ROOT / "configs" / "quadrotor.yaml"
#: the plugin systems the tests run (msd: a user's own system; cubic: one a wrong controller destabilizes)
PLUGINS = Path(__file__).resolve().parent / "plugins"


def smoke_raw() -> dict:
    """The smoke config as a fresh dict (to edit and write back)."""
    return yaml.safe_load(SMOKE.read_text())


def central_difference(f, theta: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite-difference gradient of a scalar function of θ (relative step)."""
    grad = np.zeros_like(theta)
    for k in range(theta.size):
        e = np.zeros_like(theta)
        e[k] = h * max(1.0, abs(theta[k]))
        grad[k] = (f(theta + e) - f(theta - e)) / (2 * e[k])
    return grad
