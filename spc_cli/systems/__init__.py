"""Plants (true simulators) and parametric prediction models."""

from .base import AffineParametricModel, Plant
from .linear import AR1Disturbance, LinearPlant, full_linear_model

__all__ = ["AffineParametricModel", "Plant", "AR1Disturbance", "LinearPlant", "full_linear_model"]
