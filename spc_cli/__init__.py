"""spc: Smart Predict-Then-Control experiment pipeline."""

__all__ = ["__version__"]

__version__ = "0.1.0"
