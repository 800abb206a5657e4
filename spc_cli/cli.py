"""The `spc` command line: one command per stage, plus `run`. No numerics here.

Exit codes: 0 success, 2 user error (config, missing/stale artifact, bad data),
3 numerical failure (solver not solved, non-finite iterate).
"""

from __future__ import annotations

import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer

from .config import load_config
from .errors import SpcError

app = typer.Typer(
    name="spc",
    help=(
        "Smart Predict-Then-Control experiment pipeline.\n\n"
        "Stages, each reading the previous one's artifacts under the run directory "
        "(default data/<experiment>/seed-<seed>):\n\n"
        "collect -> identify -> build-scenarios -> refine -> evaluate, then report over seeds.\n\n"
        "Exit codes: 0 ok, 2 user error (config, missing or stale input), 3 numerical failure."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        from . import __version__

        print(f"spc {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_print_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Smart Predict-Then-Control experiment pipeline."""


ConfigOpt = Annotated[Path, typer.Option("--config", "-c", help="Experiment YAML (configs/*.yaml).")]
SeedOpt = Annotated[int, typer.Option("--seed", "-s", min=0, help="Seed of noise, excitation and initial states.")]
WorkdirOpt = Annotated[
    Path | None, typer.Option("--workdir", "-w", help="Run directory. Default: data/<experiment>/seed-<seed>.")
]
ForceOpt = Annotated[bool, typer.Option("--force", help="Recompute even if the outputs are up to date.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")]
DebugOpt = Annotated[bool, typer.Option("--debug", help="Show the full traceback on errors.")]
MethodOpt = Annotated[
    list[str] | None, typer.Option("--method", "-m", help="Only this method (repeatable). Default: the config's list.")
]
SeedsOpt = Annotated[
    str | None, typer.Option("--seeds", help="Comma list or range, e.g. 0,1,2 or 0-9. Default: report.seeds.")
]
StageSeedsOpt = Annotated[
    str | None,
    typer.Option(
        "--seeds",
        help="Run the stage for each of these seeds in turn, in one process (comma list or range, e.g. 0-9); "
        "each seed uses its default run directory. Overrides --seed.",
    ),
]


def _guard(debug: bool, fn, *args, **kwargs):
    """Run a stage; map SpcError to its exit code and a one-line message on stderr."""
    try:
        return fn(*args, **kwargs)
    except SpcError as exc:
        if debug:
            traceback.print_exc()
        print(f"spc: error: {exc}", file=sys.stderr)
        raise typer.Exit(code=exc.exit_code) from None


def _context(config: Path, seed: int, workdir: Path | None, force: bool, quiet: bool):
    from .stages.common import RunContext

    return RunContext.create(load_config(config), config, seed, workdir, force=force, quiet=quiet)


def _stage(module: str, config, seed, workdir, force, quiet, debug, seeds=None, **kw):
    """One stage for ``seed``, or for every seed of ``seeds`` in this process (one start-up, not many)."""
    import importlib

    stage = importlib.import_module(f".stages.{module}", __package__)

    def go():
        seed_list = [seed] if seeds is None else _parse_stage_seeds(seeds, workdir)
        for s in seed_list:
            stage.run(_context(config, s, workdir, force, quiet), **kw)

    _guard(debug, go)


def _parse_stage_seeds(seeds: str, workdir: Path | None) -> list[int]:
    from .errors import ConfigError

    if workdir is not None:
        raise ConfigError("--workdir names one run directory: use it with --seed, not with --seeds")
    return parse_seeds(seeds, [])


@app.command()
def collect(
    config: ConfigOpt,
    seed: SeedOpt = 0,
    seeds: StageSeedsOpt = None,
    workdir: WorkdirOpt = None,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Fly the plant under the data policy. Reads: the config. Writes: collect/trajectories.parquet."""
    _stage("collect", config, seed, workdir, force, quiet, debug, seeds=seeds)


@app.command()
def identify(
    config: ConfigOpt,
    seed: SeedOpt = 0,
    seeds: StageSeedsOpt = None,
    workdir: WorkdirOpt = None,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """θ_TPC by least squares, eq. (init). Reads: collect/trajectories.parquet. Writes: identify/model.npz."""
    _stage("identify", config, seed, workdir, force, quiet, debug, seeds=seeds)


@app.command("build-scenarios")
def build_scenarios(
    config: ConfigOpt,
    seed: SeedOpt = 0,
    seeds: StageSeedsOpt = None,
    workdir: WorkdirOpt = None,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Residual scenarios eq. (dist_est) and θ_emp eq. (emp_init_revised).

    Reads: collect/trajectories.parquet, identify/model.npz. Writes: scenarios/scenarios.npz.
    """
    _stage("build_scenarios", config, seed, workdir, force, quiet, debug, seeds=seeds)


@app.command()
def refine(
    config: ConfigOpt,
    seed: SeedOpt = 0,
    seeds: StageSeedsOpt = None,
    workdir: WorkdirOpt = None,
    method: MethodOpt = None,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Refine every method of refine.methods by refine.optimizer (and as <method>@lipschitz), with diagnostics.

    Methods: f-spc, u-spc, plan-only, cw-reg (and cw-reg@<λ>), diffctrl, u-spc-onpolicy, r-spc, iter-ls, ceiling.
    Reads: scenarios/scenarios.npz (and the trajectories). Writes: refine/<method>/model.npz, trace.parquet.
    """
    _stage("refine", config, seed, workdir, force, quiet, debug, seeds=seeds, methods=method)


@app.command()
def evaluate(
    config: ConfigOpt,
    seed: SeedOpt = 0,
    seeds: StageSeedsOpt = None,
    workdir: WorkdirOpt = None,
    method: MethodOpt = None,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Deployment metric V, test prediction MSE and closed-loop Clarabel MPC per controller.

    Controllers: a model (tpc, nominal, oracle, a refine method) plus a disturbance treatment suffix: none,
    +preview (the wind rows of W̄), +preview-full (all rows), +dob (an online observer).

    Reads: trajectories, scenarios, identify/ and refine/ models.
    Writes: evaluate/<method>/metrics.json, rollout.parquet.
    """
    _stage("evaluate", config, seed, workdir, force, quiet, debug, seeds=seeds, methods=method)


def parse_seeds(text: str | None, default: list[int]) -> list[int]:
    """``0,1,2`` or ``0-9`` (or both, comma-separated) as a list; ``default`` when empty.

    Raises ConfigError naming the option when the text is not such a list.
    """
    from .errors import ConfigError

    if text is None:
        return list(default)
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if not part:  # "" or "0,,1": an empty entry is a typo, not "the default"
                raise ValueError(part)
            if "-" in part:
                lo, hi = part.split("-", 1)
                if int(hi) < int(lo):
                    raise ValueError(part)
                seeds.extend(range(int(lo), int(hi) + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0:
        raise ConfigError(
            f"--seeds: got {text!r}; expected non-negative seeds as a comma list or range, e.g. 0,1,2 or 0-9"
        )
    return seeds


def _report(config: Path, seeds: str | None, data_root: Path, out: Path | None, quiet: bool, index: bool = False):
    from .stages import report as report_stage

    cfg = load_config(config)
    out = out if out is not None else data_root / cfg.experiment / "report"
    seed_list = parse_seeds(seeds, cfg.report.seeds)
    return report_stage.run(cfg, config, seed_list, data_root, out, quiet=quiet, index=index)


OutOpt = Annotated[
    Path | None,
    typer.Option(
        help="Report folder. Default: <data-root>/<experiment>/report (reports/ is make reproduce's committed output)."
    ),
]
IndexOpt = Annotated[
    bool, typer.Option("--index", help="Also rebuild index.md in the report folder's parent (make reproduce does).")
]


@app.command()
def report(
    config: ConfigOpt,
    seeds: SeedsOpt = None,
    data_root: Annotated[Path, typer.Option(help="Folder holding <experiment>/seed-<s>.")] = Path("data"),
    out: OutOpt = None,
    index: IndexOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Tables and figures over seeds. Reads: every seed's evaluate/ and refine/. Writes: results.md, CSVs, figures/."""
    _guard(debug, _report, config, seeds, data_root, out, quiet, index)


@app.command()
def run(
    config: ConfigOpt,
    seeds: SeedsOpt = None,
    data_root: Annotated[Path, typer.Option(help="Folder holding <experiment>/seed-<s>.")] = Path("data"),
    out: OutOpt = None,
    index: IndexOpt = False,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """All stages for every seed, then the report. Up-to-date stages are skipped."""
    from .stages import run_chain
    from .stages.common import RunContext

    def everything():
        cfg = load_config(config)
        for seed in parse_seeds(seeds, cfg.report.seeds):
            ctx = RunContext.create(
                cfg, config, seed, data_root / cfg.experiment / f"seed-{seed}", force=force, quiet=quiet
            )
            run_chain(ctx)
        return _report(config, seeds, data_root, out, quiet, index)

    _guard(debug, everything)


@app.command()
def sweep(
    config: ConfigOpt,
    seeds: SeedsOpt = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override grid, e.g. refine.tau=5,10,20 (repeatable; values are YAML)."),
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Address of an existing Dask scheduler, e.g. tcp://host:8786.")
    ] = None,
    workers: Annotated[int, typer.Option(min=1, help="Processes of the local cluster (without --scheduler).")] = 2,
    data_root: Annotated[Path, typer.Option(help="Folder for <experiment>/sweep/<label>/seed-<s>.")] = Path("data"),
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Run the grid (seeds × overrides) on Dask. Writes each task's run directory and sweep/summary.csv.

    Each task is the stage chain collect → evaluate for one seed with one override combination, with the
    same artifacts as the CLI; a failed task is reported with its seed and error and the others finish.
    """
    from .stages.sweep import parse_overrides, run_sweep

    def go():
        cfg = load_config(config)
        seed_list = parse_seeds(seeds, cfg.report.seeds)
        log = (lambda _m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
        summary = run_sweep(config, seed_list, parse_overrides(set_ or []), data_root, scheduler, workers, log)
        return summary

    summary = _guard(debug, go)
    if (summary.status != "ok").any():
        raise typer.Exit(code=3)


@app.command()
def show(
    run_dir: Annotated[Path, typer.Argument(help="A run directory, e.g. data/<experiment>/seed-0.")],
    debug: DebugOpt = False,
):
    """What a run directory holds: stages done, their manifests' status and wall time, the key numbers."""
    from .stages.show import describe

    for line in _guard(debug, describe, run_dir):
        print(line)


@app.command()
def bench(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("reports/bench"),
    config: Annotated[Path, typer.Option(help="Quadrotor config for the MPC benchmark.")] = Path(
        "configs/quadrotor.yaml"
    ),
    data_root: Annotated[Path, typer.Option(help="Run directories whose manifests give the stage times.")] = Path(
        "data"
    ),
    quick: Annotated[bool, typer.Option(help="Fewer sizes and repeats (a smoke run of the benchmark).")] = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Time the hot paths side by side. Reads: a quadrotor config, data/ manifests. Writes: bench.csv, bench.md."""
    from .bench import run_benchmarks

    def log(message: str) -> None:
        if not quiet:
            print(message, file=sys.stderr, flush=True)

    path = _guard(debug, run_benchmarks, out, config, data_root, quick, log)
    log(f"bench: wrote {path} and {path.with_name('bench.csv')}")


def main() -> None:
    """The `spc` script and `python -m spc_cli`: a usage error is one `spc: error:` line and exit 2, like any other."""
    # typer vendors click: its usage-error class is the base of typer.BadParameter
    usage_error = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")
    try:
        code = app(standalone_mode=False)
    except usage_error as exc:
        if not exc.format_message().strip():  # `spc` alone: the help was the answer
            sys.exit(0)
        ctx = getattr(exc, "ctx", None)
        where = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        print(f"spc: error: {exc.format_message()}{where}", file=sys.stderr)
        sys.exit(2)
    except typer.Abort:
        print("spc: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
