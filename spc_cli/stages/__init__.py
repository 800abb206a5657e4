"""Stages: read artifacts, call the numerical core, write artifacts."""

__all__ = ["run_chain"]


def run_chain(ctx) -> None:
    """collect → identify → build-scenarios → refine → evaluate for one run context (each skips if up to date)."""
    from ..errors import raise_if_interrupted
    from . import build_scenarios, collect, evaluate, identify, refine

    for stage in (collect, identify, build_scenarios, refine, evaluate):
        raise_if_interrupted()
        stage.run(ctx)
