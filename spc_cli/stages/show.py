"""`spc show <run-dir>`: what a run directory holds, stage by stage, with its key numbers."""

from __future__ import annotations

import json
from pathlib import Path

from ..artifacts import MANIFEST, sha256_file
from ..errors import ArtifactError

STAGE_ORDER = ("collect", "identify", "build-scenarios", "refine", "evaluate")
#: the headline numbers of each stage's manifest (or metrics.json for evaluate)
KEYS = {
    "collect": ("n_train", "n_test", "horizon"),
    "identify": ("pred_mse_train", "pred_mse_test"),
    "build-scenarios": ("theta_emp_distance", "theta_emp_at_rounding_level"),
    "refine": ("surrogate_initial", "surrogate_final", "theta_relative_change", "deployment_cost_final"),
    "evaluate": ("deployment_cost", "rmse", "cl_cost", "pred_mse", "solver_failures"),
}


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def describe(run_dir: Path) -> list[str]:
    """Lines describing every stage output under ``run_dir`` (no I/O beyond reading)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ArtifactError(f"{run_dir}: not a run directory")
    manifests = sorted(run_dir.rglob(MANIFEST))
    if not manifests:
        raise ArtifactError(f"{run_dir}: no stage has written here yet (no manifest.json)")
    entries = []
    for path in manifests:
        m = json.loads(path.read_text())
        outputs_ok = all(
            (path.parent / name).is_file() and sha256_file(path.parent / name) == digest
            for name, digest in m.get("outputs", {}).items()
        )
        source = m.get("diagnostics", {})
        if m["stage"] == "evaluate" and (path.parent / "metrics.json").is_file():
            source = json.loads((path.parent / "metrics.json").read_text())
        numbers = {k: source.get(k, m.get(k)) for k in KEYS.get(m["stage"], ())}
        entries.append((STAGE_ORDER.index(m["stage"]) if m["stage"] in STAGE_ORDER else 99, m, outputs_ok, numbers))
    entries.sort(key=lambda e: (e[0], e[1].get("method", "")))
    first = entries[0][1]
    lines = [
        f"{run_dir}: seed {first.get('seed')}, config {first.get('config_hash', '')[:12]}, "
        f"package {first.get('package_version')}"
    ]
    for _, m, ok, numbers in entries:
        name = m["stage"] + (f" {m['method']}" if "method" in m else "")
        shown = ", ".join(f"{k}={_fmt(v)}" for k, v in numbers.items() if v is not None)
        status = "ok" if ok else "CHANGED since its manifest (rerun this stage)"
        lines.append(f"  {name:<28} {status:<6} {m.get('wall_time_s', 0):>8.2f} s  {shown}")
    return lines
