"""Stages: read artifacts, call the numerical core, write artifacts."""

__all__ = ["run_chain", "run_experiment"]


def run_chain(ctx) -> None:
    """collect → identify → build-scenarios → refine → evaluate for one run context (each skips if up to date)."""
    from ..errors import raise_if_interrupted
    from . import build_scenarios, collect, evaluate, identify, refine

    for stage in (collect, identify, build_scenarios, refine, evaluate):
        raise_if_interrupted()
        stage.run(ctx)


def run_experiment(
    cfg,
    config_path,
    run_dirs: dict,
    out,
    *,
    chain=True,
    force=False,
    quiet=False,
    index=False,
    overrides=(),
    figures=True,
) -> dict:
    """The stage chain in every run directory ({seed: run directory}; skipped when ``chain`` is False), then
    the report over them into ``out``: what ``spc run``, ``spc report`` and :func:`spc_cli.api.run` do."""
    from pathlib import Path

    from . import report
    from .common import RunContext

    report.check_reportable(cfg, config_path, overrides)  # before any stage writes
    if chain:
        for seed, run_dir in run_dirs.items():
            ctx = RunContext.create(
                cfg, config_path, seed, run_dir, force=force, quiet=quiet, overrides=tuple(overrides)
            )
            run_chain(ctx)
    return report.run(
        cfg, Path(config_path), run_dirs, out, quiet=quiet, index=index, overrides=tuple(overrides), figures=figures
    )
