"""`spc show <dir>`: what a run directory (or every run under a folder) holds, stage by stage, with key numbers."""

from __future__ import annotations

import json
from pathlib import Path

from ..artifacts import MANIFEST, code_hash, sha256_file
from ..errors import ArtifactError
from ..systems.plugin import source_files_hash

__all__ = ["describe", "describe_lines", "task_lines", "is_sweep", "STAGE_ORDER"]

STAGE_ORDER = ("collect", "identify", "build-scenarios", "refine", "evaluate")
#: the headline numbers of each stage's manifest (or metrics.json for evaluate)
KEYS = {
    "collect": ("n_train", "n_test", "horizon"),
    "identify": ("pred_mse_train", "pred_mse_test"),
    "build-scenarios": ("theta_emp_distance", "theta_emp_at_rounding_level"),
    "refine": ("surrogate_initial", "surrogate_final", "theta_relative_change", "deployment_cost_final"),
    "onpolicy-collect": ("n_flights",),
    "evaluate": ("deployment_cost", "rmse", "cl_cost", "pred_mse", "solver_failures", "diverged_runs"),
}
#: how many folders a stage's manifest sits below its run directory
DEPTH = {"refine": 2, "evaluate": 2, "onpolicy-collect": 4}


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _entry(path: Path) -> tuple[Path, dict]:
    """(run directory, the description of one stage output) from its manifest."""
    try:
        m = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: unreadable manifest ({exc})") from None
    stage = m.get("stage", "?")
    outputs = m.get("outputs", {})
    if not all((path.parent / name).is_file() for name in outputs):
        status = "missing"
    elif all(sha256_file(path.parent / name) == digest for name, digest in outputs.items()):
        status = "ok"
    else:
        status = "changed"
    why = _why_stale(m)
    if status == "ok" and why:
        status = "stale"
    source = m.get("diagnostics", {})
    if stage == "evaluate" and (path.parent / "metrics.json").is_file():
        source = json.loads((path.parent / "metrics.json").read_text())
    numbers = {k: source.get(k, m.get(k)) for k in KEYS.get(stage, ())}
    entry = {
        "stage": stage,
        "method": m.get("method"),
        "batch": m.get("update"),
        "status": status,
        "why": why,
        "wall_time_s": m.get("wall_time_s"),
        "numbers": {k: v for k, v in numbers.items() if v is not None},
        "seed": m.get("seed"),
        "config_hash": m.get("config_hash", ""),
        "package_version": m.get("package_version"),
        "overrides": m.get("overrides", []),
    }
    return path.parents[DEPTH.get(stage, 1)], entry


def _why_stale(manifest: dict) -> list[str]:
    """What changed since a manifest was written that its stage reads, as far as the manifest alone tells: the
    plugin's source (its files, hashed again), the package's code."""
    why = []
    source = manifest.get("source")
    if source is not None and source_files_hash(Path(source["root"]), tuple(source["files"])) != source["hash"]:
        why.append("system.target's source changed")
    if manifest.get("code_hash") != code_hash():
        why.append("the package's code changed")
    return why


def describe(root: Path) -> list[dict]:
    """Every run under ``root`` (``root`` itself, an experiment folder, a sweep): one record per run directory.

    Each record holds ``run_dir``, ``seed``, ``config_hash``, ``package_version``, ``overrides`` and
    ``stages``: one entry per stage output in pipeline order (refine and evaluate per method; the
    on-policy flights of a method as numbered batches), with its status (``ok``; ``changed`` when an output
    no longer matches its manifest; ``missing`` when one is gone; ``stale`` when what it ran has changed since:
    ``why`` says what), wall time and headline numbers. Reads only.
    """
    root = Path(root)
    if not root.is_dir():
        raise ArtifactError(f"{root}: not a run directory")
    manifests = sorted(root.rglob(MANIFEST))
    if not manifests:
        raise ArtifactError(f"{root}: no stage has written here yet (no manifest.json)")
    runs: dict[Path, list[dict]] = {}
    for path in manifests:
        run_dir, entry = _entry(path)
        runs.setdefault(run_dir, []).append(entry)

    def order(entry):
        stage = "refine" if entry["stage"] == "onpolicy-collect" else entry["stage"]  # batches follow their method
        return (
            STAGE_ORDER.index(stage) if stage in STAGE_ORDER else len(STAGE_ORDER),
            entry["method"] or "",
            entry["batch"] or 0,
        )

    records = []
    for run_dir in sorted(runs, key=lambda p: (str(p.parent), _seed_key(p))):
        entries = sorted(runs[run_dir], key=order)
        first = entries[0]
        records.append(
            {
                "run_dir": str(run_dir),
                "seed": first["seed"],
                "config_hash": first["config_hash"],
                "package_version": first["package_version"],
                "overrides": first["overrides"],
                "stages": [
                    {k: e[k] for k in ("stage", "method", "batch", "status", "why", "wall_time_s", "numbers")}
                    for e in entries
                ],
            }
        )
    return records


def _seed_key(path: Path) -> tuple[int, str]:
    """seed-2 before seed-10."""
    name = path.name
    return (int(name[5:]), name) if name.startswith("seed-") and name[5:].isdigit() else (-1, name)


def task_lines(records: list[dict], root: Path) -> list[str]:
    """The records of a sweep's folder as text: one line per task (its folder under ``root``, its seed, how many
    stage outputs it holds and how many are not ok, its wall time)."""
    lines = []
    for record in records:
        stages = record["stages"]
        bad = [e for e in stages if e["status"] != "ok"]
        state = (
            "ok"
            if not bad
            else ", ".join(
                f"{sum(e['status'] == s for e in bad)} {s.upper()}" for s in sorted({e["status"] for e in bad})
            )
        )
        wall = sum(e["wall_time_s"] or 0 for e in stages)
        where = (
            Path(record["run_dir"]).relative_to(root)
            if Path(record["run_dir"]).is_relative_to(root)
            else record["run_dir"]
        )
        lines.append(f"{str(where):<60} seed {record['seed']}: {len(stages)} outputs, {state}, {wall:.1f} s")
    return lines


def is_sweep(root: Path) -> bool:
    """Whether ``root`` is a sweep's folder (``<experiment>/sweep``, with its summary.csv)."""
    return (Path(root) / "summary.csv").is_file()


def describe_lines(records: list[dict]) -> list[str]:
    """The records of :func:`describe` as text: a heading per run, then one line per stage output."""
    lines = []
    for record in records:
        sets = "".join(f" --set {item}" for item in record["overrides"])
        lines.append(
            f"{record['run_dir']}: seed {record['seed']}, config {record['config_hash'][:12]}{sets}, "
            f"package {record['package_version']}"
        )
        batches: dict[str, int] = {}
        for entry in record["stages"]:
            if entry["batch"] is not None:
                batches[entry["method"]] = batches.get(entry["method"], 0) + 1
        for entry in record["stages"]:
            name = entry["stage"] + (f" {entry['method']}" if entry["method"] else "")
            if entry["batch"] is not None:
                name = f"  on-policy flights {entry['batch']}/{batches[entry['method']]}"
            shown = ", ".join(f"{k}={_fmt(v)}" for k, v in entry["numbers"].items())
            status = {"ok": "ok", "changed": "CHANGED", "missing": "MISSING", "stale": "STALE"}[entry["status"]]
            rerun = {
                "ok": "",
                "stale": f"  ({'; '.join(entry['why'])}: rerun this stage)",
            }.get(entry["status"], "  (an output no longer matches its manifest: rerun this stage)")
            lines.append(f"  {name:<34} {status:<7} {entry['wall_time_s'] or 0:>8.2f} s  {shown}{rerun}")
    return lines
