"""spc: Smart Predict-Then-Control experiment pipeline."""

__version__ = "0.1.0"
