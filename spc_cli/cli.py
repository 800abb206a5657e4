"""The `spc` command line: one command per stage, plus `run`. No numerics here.

Exit codes: 0 success, 2 user error (config, missing/stale artifact, bad data),
3 numerical failure (solver not solved, non-finite iterate).
"""

from __future__ import annotations

import sys
import traceback
from pathlib import Path
from typing import Annotated, Any

import typer

from .config import load_config
from .errors import PENDING, Interrupted, SpcError

__all__ = [
    "app",
    "config_app",
    "main",
    "run_directories",
    "parse_seeds",
    "report",
    "run",
    "sweep",
    "show",
    "config_show",
]

app = typer.Typer(
    name="spc",
    help=(
        "Smart Predict-Then-Control experiment pipeline.\n\n"
        "Stages, each reading the previous one's artifacts under the run directory "
        "(default data/<experiment>/seed-<seed>; a run with --set items a stage reads: "
        "data/<experiment>/<item,...>/seed-<seed>):\n\n"
        "collect -> identify -> build-scenarios -> refine -> evaluate, then report over seeds.\n\n"
        "Every config key, its default and what it sets: docs/config.md (`spc config show --config C` prints a "
        "config with every default filled in).\n\n"
        "Exit codes: 0 ok, 2 user error (config, missing or stale input), 3 numerical failure."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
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
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="<field=value>",
        help="Override one config field for this command: field.path=value, the value in YAML, e.g. "
        "--set refine.optimizer.max_iterations=20 or --set 'cost.Q=[10,1]' (repeatable). The effective config "
        "is what the stages hash, and every manifest records the overrides.",
    ),
]
SeedOpt = Annotated[
    int | None,
    typer.Option("--seed", "-s", min=0, metavar="<seed>", help="One seed (noise, excitation, initial states)."),
]
SeedsOpt = Annotated[
    str | None,
    typer.Option(
        "--seeds",
        metavar="<seeds>",
        help="Several seeds, as a comma list or range, e.g. 0,1,2 or 0-9, run in turn in one process.",
    ),
]
WorkdirOpt = Annotated[
    Path | None,
    typer.Option(
        "--workdir",
        "-w",
        help="The run directory of one seed. Default: <data-root>/<experiment>/seed-<s>, and "
        "<data-root>/<experiment>/<the --set items>/seed-<s> with --set items a stage reads (never the plain run's).",
    ),
]
DataRootOpt = Annotated[Path, typer.Option("--data-root", help="The folder of run directories <experiment>/seed-<s>.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Recompute even if the outputs are up to date.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")]
DebugOpt = Annotated[bool, typer.Option("--debug", help="Show the full traceback on errors.")]
MethodOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--method", "-m", metavar="<controller>", help="Only this method (repeatable). Default: the config's list."
    ),
]
DATA = Path("data")


def _guard(debug: bool, fn, *args, **kwargs):
    """Run a stage; map SpcError to its exit code and a one-line message on stderr."""
    try:
        return fn(*args, **kwargs)
    except SpcError as exc:
        if debug:
            traceback.print_exc()
        print(f"spc: error: {exc}", file=sys.stderr)
        raise typer.Exit(code=exc.exit_code) from None


def run_directories(
    experiment: str,
    seed: int | None,
    seeds: str | None,
    workdir: Path | None,
    data_root: Path,
    default_seeds: list[int],
    overrides: tuple[str, ...] | list[str] = (),
) -> dict[int, Path]:
    """{seed: run directory} from the options every command shares (--seed, --seeds, --workdir, --data-root), in the
    experiment's folder for ``overrides`` (:func:`~spc_cli.stages.provenance.experiment_folder`).

    Raises ConfigError when --seed and --seeds are both given, or --workdir names one run for several seeds.
    """
    from .errors import ConfigError

    if seed is not None and seeds is not None:
        raise ConfigError("--seed and --seeds: give one of them (--seed 3, or --seeds 0-9)")
    seed_list = [seed] if seed is not None else parse_seeds(seeds, default_seeds)
    if workdir is not None:
        if len(seed_list) != 1:
            raise ConfigError(
                f"--workdir names one run directory, but {len(seed_list)} seeds were asked for: give one --seed, "
                "or drop --workdir (each seed then uses <data-root>/<experiment>/seed-<s>)"
            )
        return {seed_list[0]: Path(workdir)}
    from .stages.provenance import experiment_folder

    folder = experiment_folder(data_root, experiment, overrides)
    return {s: folder / f"seed-{s}" for s in seed_list}


def _stage(module: str, config, overrides, seed, seeds, workdir, data_root, force, quiet, debug, **kw):
    """One stage for every selected seed, in this process (one start-up, not many)."""
    import importlib

    from .stages.common import RunContext

    stage = importlib.import_module(f".stages.{module}", __package__)

    def go():
        cfg = load_config(config, overrides or ())
        runs = run_directories(cfg.experiment, seed, seeds, workdir, data_root, [0], overrides or ())
        for s, run_dir in runs.items():
            ctx = RunContext.create(cfg, config, s, run_dir, force=force, quiet=quiet, overrides=tuple(overrides or ()))
            stage.run(ctx, **kw)

    _guard(debug, go)


def _stage_command(name: str, module: str, help_text: str) -> None:
    """Register one stage (without --method) as a command with the options every command shares."""

    def command(
        config: ConfigOpt,
        seed: SeedOpt = None,
        seeds: SeedsOpt = None,
        workdir: WorkdirOpt = None,
        data_root: DataRootOpt = DATA,
        set_: SetOpt = None,
        force: ForceOpt = False,
        quiet: QuietOpt = False,
        debug: DebugOpt = False,
    ):
        _stage(module, config, set_, seed, seeds, workdir, data_root, force, quiet, debug)

    command.__name__ = module
    app.command(name, help=help_text)(command)


def _method_stage_command(name: str, module: str, help_text: str) -> None:
    """Register one stage with methods (refine, evaluate): the shared options plus --method."""

    def command(
        config: ConfigOpt,
        seed: SeedOpt = None,
        seeds: SeedsOpt = None,
        workdir: WorkdirOpt = None,
        data_root: DataRootOpt = DATA,
        set_: SetOpt = None,
        method: MethodOpt = None,
        force: ForceOpt = False,
        quiet: QuietOpt = False,
        debug: DebugOpt = False,
    ):
        _stage(module, config, set_, seed, seeds, workdir, data_root, force, quiet, debug, methods=method)

    command.__name__ = module
    app.command(name, help=help_text)(command)


def _listing(rows: list[tuple[str, str]], width: int = 78) -> str:
    """Rows ``name  what it is`` (wrapped under its text to ``width``) as a block click prints as written
    (``\\b``: not rewrapped)."""
    import textwrap

    indent = max(len(name) for name, _ in rows) + 4
    lines = []
    for name, text in rows:
        wrapped = textwrap.wrap(text, width - indent, break_on_hyphens=False, break_long_words=False) or [""]
        lines.append(f"  {name.ljust(indent - 2)}{wrapped[0]}")
        lines += [" " * indent + more for more in wrapped[1:]]
    return "\b\n" + "\n".join(lines)


def _method_help() -> tuple[str, str]:
    """The refine methods, the controller models and the suffixes, one line each in plain words, from the one
    place that defines them (:mod:`spc_cli.methods`)."""
    from .methods import LIPSCHITZ_SUFFIX, METHODS, REFINE_METHODS, TREATMENT_SUMMARIES

    swept = ", ".join(METHODS[m].label for m in REFINE_METHODS if METHODS[m].has_sweep)
    suffixes = [
        ("<method>@<value>", f"one point of a method's sweep ({swept}; see each method)"),
        (
            f"<method>{LIPSCHITZ_SUFFIX}",
            "the method under the paper's constant step η = 1/L̂_∇ (Algorithm 1 as written), beside its converged run",
        ),
    ]
    refine_text = "\n\n".join(
        [
            "Methods (refine.methods):",
            _listing([(m, METHODS[m].summary) for m in REFINE_METHODS]),
            "Suffixes:",
            _listing(suffixes),
        ]
    )
    models = [m for m in METHODS if not METHODS[m].refined]
    evaluate_text = "\n\n".join(
        [
            "Controllers (evaluate.methods): <model>[@<value>][@lipschitz][+<treatment>], the model a refine method "
            "(spc refine --help lists them) or one of:",
            _listing([(m, METHODS[m].summary) for m in models]),
            "Disturbance treatments (a plain name plans with no disturbance model):",
            _listing([(f"+{t}", text) for t, text in TREATMENT_SUMMARIES.items()]),
        ]
    )
    return refine_text, evaluate_text


_REFINE_HELP, _EVALUATE_HELP = _method_help()
_stage_command("collect", "collect", "Fly the plant under the data policy.\n\nWrites: collect/trajectories.parquet.")
_stage_command(
    "identify",
    "identify",
    "θ_TPC by least squares: the paper's equation (4).\n\n"
    "Reads: collect/trajectories.parquet. Writes: identify/model.npz.",
)
_stage_command(
    "build-scenarios",
    "build_scenarios",
    "Residual scenarios and θ_emp: the paper's equations (5) and (7).\n\n"
    "Reads: collect/trajectories.parquet, identify/model.npz. Writes: scenarios/scenarios.npz.",
)
_method_stage_command(
    "refine",
    "refine",
    "Refine every method of refine.methods by refine.optimizer (and as <method>@lipschitz), with diagnostics."
    f"\n\n{_REFINE_HELP}\n\nReads: scenarios/scenarios.npz (and the trajectories). "
    "Writes: refine/<method>/model.npz, trace.parquet, each as soon as the method is done.",
)
_method_stage_command(
    "evaluate",
    "evaluate",
    "Deployment metric V, test prediction MSE and closed-loop Clarabel MPC per controller."
    f"\n\n{_EVALUATE_HELP}\n\nReads: trajectories, scenarios, identify/ and refine/ models. "
    "Writes: evaluate/<method>/metrics.json, rollout.parquet.",
)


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


OutOpt = Annotated[
    Path | None,
    typer.Option(
        help="Report folder. Default: <data-root>/<experiment>/report (reports/ is make reproduce's committed output)."
    ),
]
IndexOpt = Annotated[
    bool, typer.Option("--index", help="Also rebuild index.md in the report folder's parent (make reproduce does).")
]
FiguresOpt = Annotated[
    bool,
    typer.Option(
        "--figures/--no-figures",
        help="Draw figures/*.png (most of a report's time); --no-figures writes the text and CSVs only.",
    ),
]


def _report_runs(config, overrides, seed, seeds, workdir, data_root, out, force, quiet, index, figures, chain: bool):
    """The stage chain for every selected seed (when ``chain``), then the report over them."""
    from .stages import run_experiment

    cfg = load_config(config, overrides or ())
    from .stages.provenance import experiment_folder

    runs = run_directories(cfg.experiment, seed, seeds, workdir, data_root, cfg.report.seeds, overrides or ())
    out = out if out is not None else experiment_folder(data_root, cfg.experiment, overrides or ()) / "report"
    return run_experiment(
        cfg,
        config,
        runs,
        out,
        chain=chain,
        force=force,
        quiet=quiet,
        index=index,
        overrides=overrides or (),
        figures=figures,
    )


@app.command()
def report(
    config: ConfigOpt,
    seed: SeedOpt = None,
    seeds: SeedsOpt = None,
    workdir: WorkdirOpt = None,
    data_root: DataRootOpt = DATA,
    set_: SetOpt = None,
    out: OutOpt = None,
    index: IndexOpt = False,
    figures: FiguresOpt = True,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Tables and figures over seeds (default: report.seeds).

    Reads: every seed's evaluate/ and refine/. Writes: results.md, CSVs, figures/.
    """
    _guard(debug, _report_runs, config, set_, seed, seeds, workdir, data_root, out, False, quiet, index, figures, False)


@app.command()
def run(
    config: ConfigOpt,
    seed: SeedOpt = None,
    seeds: SeedsOpt = None,
    workdir: WorkdirOpt = None,
    data_root: DataRootOpt = DATA,
    set_: SetOpt = None,
    out: OutOpt = None,
    index: IndexOpt = False,
    figures: FiguresOpt = True,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """All stages for every seed (default: report.seeds), then the report. Up-to-date stages are skipped."""
    _guard(debug, _report_runs, config, set_, seed, seeds, workdir, data_root, out, force, quiet, index, figures, True)


@app.command()
def sweep(
    config: ConfigOpt,
    seed: SeedOpt = None,
    seeds: SeedsOpt = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="<field=values>",
            help="Override grid, e.g. refine.tau=5,10,20 (repeatable; values are YAML).",
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(metavar="<address>", help="Address of an existing Dask scheduler, e.g. tcp://host:8786."),
    ] = None,
    workers: Annotated[
        int, typer.Option(min=1, metavar="<n>", help="Processes of the local cluster (without --scheduler).")
    ] = 2,
    shared_disk: Annotated[
        bool | None,
        typer.Option(
            "--shared-disk/--no-shared-disk",
            help="Whether the workers write into --data-root (a disk they share with this machine). Default: yes on "
            "the local cluster, no with --scheduler: each worker then computes in a private scratch folder and sends "
            "its files back, and they are written here, checked.",
        ),
    ] = None,
    store: Annotated[
        str | None,
        typer.Option(
            metavar="<url>",
            help="An fsspec URL (file:///tmp/store, s3://bucket/sweep) through which workers without a shared disk "
            "send their files back, instead of through the scheduler.",
        ),
    ] = None,
    data_root: Annotated[
        Path, typer.Option("--data-root", help="Folder for <experiment>/sweep/<label>/seed-<s>.")
    ] = DATA,
    force: ForceOpt = False,
    quiet: QuietOpt = False,
    debug: DebugOpt = False,
):
    """Run the grid (seeds × overrides) on Dask. Writes each task's run directory, sweep/summary.csv (a row per task,
    controller and metric) and sweep/results.md (a table per metric: median and interquartile range over seeds).

    Each task is the stage chain collect → evaluate for one seed with one override combination, with the
    same artifacts as the CLI, in <data-root>/<experiment>/sweep/<label>/seed-<s> (so there is no --workdir);
    a failed task is reported with its seed and error and the others finish.
    """
    from .stages.sweep import parse_overrides, run_sweep

    def go():
        cfg = load_config(config)
        seed_list = list(run_directories(cfg.experiment, seed, seeds, None, data_root, cfg.report.seeds))
        log = (lambda _m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
        shared = shared_disk if shared_disk is not None else scheduler is None
        summary = run_sweep(
            config,
            seed_list,
            parse_overrides(set_ or []),
            data_root,
            scheduler,
            workers,
            log,
            force=force,
            shared_disk=shared and store is None,
            store=store,
        )
        return summary

    summary = _guard(debug, go)
    if (summary.status != "ok").any():
        raise typer.Exit(code=3)


@app.command()
def show(
    run_dir: Annotated[
        Path,
        typer.Argument(
            help="A run directory (data/<experiment>/seed-0), a folder of runs (data/<experiment>), or a sweep's "
            "folder (data/<experiment>/sweep: one line per task)."
        ),
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the description as JSON on stdout.")] = False,
    debug: DebugOpt = False,
):
    """What a run directory holds, run by run: stages done, their status and wall time, the key numbers.

    On a folder of runs (an experiment, a sweep) each run gets its own heading; the on-policy flights of a
    method are listed as numbered batches.
    """
    import json

    from .stages.show import describe, describe_lines, is_sweep, task_lines

    records = _guard(debug, describe, run_dir)
    if as_json:
        print(json.dumps(records, indent=2))
    else:
        for line in task_lines(records, run_dir) if is_sweep(run_dir) else describe_lines(records):
            print(line)


config_app = typer.Typer(
    name="config",
    help="The experiment config: every key with its default filled in (docs/config.md explains each key).",
    no_args_is_help=True,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)
app.add_typer(config_app, short_help="The experiment config: every key with its default filled in.")


@config_app.command("show")
def config_show(config: ConfigOpt, set_: SetOpt = None, debug: DebugOpt = False):
    """Print the effective config as YAML on stdout: the file with its --set items applied and every default
    filled in, as the stages read it (docs/config.md explains each key).

    A config that does not validate is the same one-line error as on any stage.
    """
    import yaml

    cfg = _guard(debug, load_config, config, set_ or ())
    shown = cfg.model_dump(mode="json", by_alias=True)
    print(yaml.safe_dump(shown, sort_keys=False, allow_unicode=True, width=120), end="")


def _interrupted_by(exc: BaseException | None) -> Interrupted | None:
    """The :class:`Interrupted` behind ``exc`` (itself, or in its chain: numba wraps it in a SystemError)."""
    seen = 0
    while exc is not None and seen < 20:
        if isinstance(exc, Interrupted):
            return exc
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return None


def _short_helps() -> None:
    """Each command's line in ``spc --help``: its help's first paragraph whole (click would cut it at the first
    period, "eq.", or at 45 characters)."""
    import inspect

    for info in [*app.registered_commands, *config_app.registered_commands]:
        if info.short_help is None:
            text = info.help or inspect.getdoc(info.callback) or ""
            info.short_help = " ".join(text.split("\n\n", 1)[0].split())


_short_helps()


def main() -> None:
    """The command line (``spc`` and ``python -m spc_cli`` start it through :mod:`spc_cli.__main__`).

    A usage error is one ``spc: error:`` line and exit 2, like any other. Ctrl-C or SIGTERM stops the command
    with one ``spc: interrupted`` line and exit 130 or 143; every method a stage had finished is already
    written, so the same command resumes where it stopped.
    """
    # typer vendors click: its usage-error class is the base of typer.BadParameter
    usage_error: Any = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")
    interrupted = None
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
        interrupted = Interrupted(2)
    except BaseException as exc:
        interrupted = _interrupted_by(exc)
        if interrupted is None and not isinstance(exc, KeyboardInterrupt):
            raise
        interrupted = interrupted or Interrupted(2)
    if interrupted is None and PENDING:  # a signal swallowed inside a C callback: the work went on, say so
        interrupted = Interrupted(PENDING[0])
    if interrupted is not None:
        print(
            "spc: interrupted; the finished stages and methods are written, the same command resumes from there",
            file=sys.stderr,
        )
        sys.exit(interrupted.exit_code)
    sys.exit(code if isinstance(code, int) else 0)
