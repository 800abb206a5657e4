"""`make bench`'s rounding-probe section: the probe's second run computed beside the first, against after it.

The rounding probe runs every method again (refine) and evaluates every controller again (evaluate) in a worker
process under another BLAS kernel. The stages start that second run before their own and take its result after
(``OtherRounding.submit``), so a method costs the longer of its two runs where a core is free, not their sum. This
times the refine and evaluate stages of one seed both ways, side by side in one run (the "after" way by switching
the early start off), and checks that every number they write is the same.
"""

from __future__ import annotations

import json
import tempfile
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["bench_probe_beside", "probe_section"]


@contextmanager
def _probe_after_the_run():
    """The stages as before the probe computed beside them: its second run started when its result is needed."""
    import spc_cli.methods.step_rule as step_rule
    import spc_cli.stages.evaluate as evaluate

    saved = step_rule.started_rerun, evaluate._start_probe
    step_rule.started_rerun = lambda inputs, problem: None
    evaluate._start_probe = lambda *args: None
    try:
        yield
    finally:
        step_rule.started_rerun, evaluate._start_probe = saved


def _written_numbers(work: Path) -> dict:
    """Every method's θ and rerun θ, and every controller's metrics but times (to compare the two ways)."""
    numbers: dict = {}
    for path in sorted((work / "refine").glob("*/model.npz")):
        arrays = np.load(path)
        numbers[f"refine/{path.parent.name}"] = {k: arrays[k].tolist() for k in arrays.files}
    for path in sorted((work / "evaluate").glob("*/metrics.json")):
        metrics = json.loads(path.read_text())
        numbers[f"evaluate/{path.parent.name}"] = {k: v for k, v in metrics.items() if not k.endswith("_s")}
    return numbers


def bench_probe_beside(config_path: Path, methods: list[str], log=print) -> list[dict]:
    """The refine and evaluate stages of seed 0 of ``config_path`` for ``methods``, the probe beside the run and
    after it: wall time of each stage both ways, and whether every number written is the same."""
    from spc_cli.api import run_stage

    times: dict[str, dict[str, float]] = {"beside": {}, "after": {}}
    numbers = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) / "run"
        for stage in ("collect", "identify", "build-scenarios"):
            run_stage(stage, config_path, 0, workdir=work)
        for stage in ("refine", "evaluate"):  # untimed, once: the compiled kernels and files loaded for both ways
            run_stage(stage, config_path, 0, workdir=work, methods=methods[:1], force=True)
        for way in ("after", "beside"):
            with _probe_after_the_run() if way == "after" else nullcontext():
                for stage in ("refine", "evaluate"):
                    log(f"bench: {stage} of {config_path.name}, the rounding probe {way} the run")
                    started = time.perf_counter()
                    run_stage(stage, config_path, 0, workdir=work, methods=methods, force=True)
                    times[way][stage] = time.perf_counter() - started
            numbers[way] = _written_numbers(work)
    same = numbers["beside"] == numbers["after"]
    return [
        {
            "benchmark": "probe_beside",
            "variant": f"{config_path.stem} {stage}",
            "fast_s": times["beside"][stage],
            "reference_s": times["after"][stage],
            "ratio": times["after"][stage] / times["beside"][stage],
            "same_numbers": same,
            "methods": len(methods),
        }
        for stage in ("refine", "evaluate")
    ]


def probe_section(frame: pd.DataFrame) -> list[str]:
    """The markdown of the rounding-probe section (empty when it was not run)."""
    rows = frame[frame.benchmark == "probe_beside"] if "benchmark" in frame else frame.iloc[:0]
    if rows.empty:
        return []
    same = bool(rows.same_numbers.astype(bool).all())
    return [
        "## The rounding probe beside the run it probes",
        "",
        f"The refine and evaluate stages of seed 0 ({int(rows.methods.iloc[0])} methods), the probe's second run "
        "started before the stage's own run of each method and controller (as the stages do) against started after "
        "it (as before): one run each, side by side. Every number the two ways wrote (each method's θ and its rerun "
        f"θ, each controller's metrics and its probe's changes) is {'the same' if same else 'NOT the same'}.",
        "",
        "| stage | probe beside (s) | probe after (s) | after / beside |",
        "|---|---|---|---|",
        *[f"| {r.variant} | {r.fast_s:.1f} | {r.reference_s:.1f} | {r.ratio:.2f}× |" for r in rows.itertuples()],
        "",
    ]
