"""Atomic artifact writes, manifests and checked reads (docs/design.md §3).

A stage writes every output to a temporary file in the same folder and
renames it into place, then writes ``manifest.json`` last. A reader accepts an
artifact only if its folder's manifest exists, was produced under the same
config hash, and records the SHA-256 the file has on disk; otherwise it
raises StaleArtifactError naming the command to rerun.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import __version__
from .errors import ArtifactError, DataError, StaleArtifactError

__all__ = [
    "sha256_file",
    "code_hash",
    "atomic_write_bytes",
    "write_json",
    "write_npz",
    "write_parquet",
    "write_manifest",
    "read_manifest",
    "read_manifests",
    "require_artifact",
    "place_in_run",
    "first_made",
    "read_npz",
    "read_parquet",
]

MANIFEST = "manifest.json"


_CODE_HASH: str | None = None


#: modules that only present results (the report always reruns) or parse arguments: every module of the report
#: package but the two that compute its numbers (:data:`_REPORT_NUMBERS`), the report stage and the CLI
_PRESENTATION = {"report_facts.py", "stages/report.py", "cli.py", "api.py"}
_REPORT_NUMBERS = {"report/aggregation.py", "report/counting.py"}


def _presents(relative: str) -> bool:
    """Whether a source file (its path under the package) only presents results: it is not in the code hash."""
    in_report = relative.startswith("report/") and relative not in _REPORT_NUMBERS
    return in_report or relative in _PRESENTATION


def code_hash() -> str:
    """SHA-256 over the package's computing source files: a stage whose code changed is not up to date."""
    global _CODE_HASH
    if _CODE_HASH is None:
        h = hashlib.sha256()
        root = Path(__file__).parent
        for path in sorted(root.rglob("*.py")):
            if _presents(path.relative_to(root).as_posix()):
                continue
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
        _CODE_HASH = h.hexdigest()
    return _CODE_HASH


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic(path: Path, writer) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        writer(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    def w(tmp):
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())

    _atomic(path, w)


def _jsonable(obj: Any, keep_infinite: bool = False) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v, keep_infinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, keep_infinite) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist(), keep_infinite)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) or (keep_infinite and np.isinf(v)) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def write_json(path: Path, payload: dict, keep_infinite: bool = False) -> None:
    """Write JSON atomically (NaN becomes null; ±inf too, unless ``keep_infinite``: then JSON ``Infinity``, which
    ``json.loads`` reads back as inf, for a diverged controller's metrics)."""
    text = json.dumps(_jsonable(payload, keep_infinite), indent=2, sort_keys=True, allow_nan=keep_infinite) + "\n"
    atomic_write_bytes(path, text.encode())


def write_npz(path: Path, **arrays: np.ndarray) -> None:
    def w(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    _atomic(path, w)


def write_parquet(path: Path, frame: pd.DataFrame) -> None:
    _atomic(path, lambda tmp: frame.to_parquet(tmp, index=False))


def write_manifest(
    directory: Path,
    stage: str,
    config_hash: str,
    seed: int,
    inputs: Iterable[Path],
    outputs: Iterable[Path],
    wall_time_s: float,
    extra: dict | None = None,
) -> dict:
    """Write ``manifest.json`` beside a stage's outputs (last, atomically); ``wall_time_s``: the work's own time."""
    manifest = {
        "stage": stage,
        "config_hash": config_hash,
        "seed": seed,
        "package_version": __version__,
        "code_hash": code_hash(),
        "inputs": {str(p): sha256_file(p) for p in inputs},
        "outputs": {Path(p).name: sha256_file(p) for p in outputs},
        "wall_time_s": round(float(wall_time_s), 4),
        **(extra or {}),
    }
    write_json(directory / MANIFEST, manifest)
    return manifest


def read_manifest(directory: Path) -> dict:
    path = directory / MANIFEST
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ArtifactError(f"{path}: missing manifest") from None
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{path}: unreadable manifest ({exc})") from None


def read_manifests(directories: Iterable[Path]) -> list[dict | None]:
    """The manifest of each folder, None where it is missing or unreadable (a reader that checks reports why)."""
    out: list[dict | None] = []
    for directory in directories:
        try:
            out.append(read_manifest(directory))
        except ArtifactError:
            out.append(None)
    return out


def require_artifact(path: Path, config_hash: str, rerun: str) -> dict:
    """Check an upstream artifact and return its manifest.

    Raises ArtifactError if it is missing, StaleArtifactError if its manifest is unreadable, comes from other
    settings (``config_hash``: the hash its stage records, :mod:`spc_cli.stages.provenance`), or does not record
    the file's current hash. ``rerun`` is the command that would regenerate it.
    """
    if not path.is_file():
        raise ArtifactError(f"{path}: missing; run `{rerun}` first")
    try:
        manifest = read_manifest(path.parent)
    except ArtifactError as exc:
        raise StaleArtifactError(f"{exc}; rerun `{rerun}`") from None
    if manifest.get("config_hash") != config_hash:
        raise StaleArtifactError(f"{path}: was made with other settings; rerun `{rerun}`")
    recorded = manifest.get("outputs", {}).get(path.name)
    if recorded != sha256_file(path):
        raise StaleArtifactError(f"{path}: changed since its manifest was written; rerun `{rerun}`")
    return manifest


def place_in_run(path: Path, run_dir: Path) -> Path:
    """``path``'s place in its run folder ``run_dir`` (ValueError where it is not in it)."""
    return Path(os.path.abspath(path)).relative_to(os.path.abspath(run_dir))


def _made_as_recorded(outputs: list[Path], record: dict, inputs: Callable[[], dict[Path, str]], run_dir: Path) -> bool:
    """Whether a stage's ``outputs`` (files of one folder of the run folder ``run_dir``) are what their manifest says
    was made from ``record`` and ``inputs``: every output exists with the content the manifest records, the
    manifest records each of ``record``'s keys with its value (the stage's config hash, the seed, the code's
    hash), and the inputs it names are, by their place in ``run_dir``, those of ``inputs()`` (``{place in the run:
    the content's SHA-256}``, asked for only when the rest matches)."""
    if not all(p.is_file() for p in outputs):
        return False
    try:
        manifest = read_manifest(outputs[0].parent)
    except ArtifactError:
        return False
    if any(manifest.get(key) != value for key, value in record.items()):
        return False
    try:
        recorded = {place_in_run(Path(key), run_dir): digest for key, digest in manifest.get("inputs", {}).items()}
    except ValueError:  # an input outside its run folder: not comparable
        return False
    if recorded != inputs():
        return False
    return all(manifest.get("outputs", {}).get(p.name) == sha256_file(p) for p in outputs)


def _adopt_outputs(made: Path, made_in: Path, directory: Path, run_dir: Path, overrides: list[str]) -> None:
    """Copy the stage folder ``made`` of the run folder ``made_in`` to ``directory`` of ``run_dir`` (atomically: a
    staging copy renamed into place). Each copied manifest names the inputs at their place in ``run_dir``, records
    ``overrides`` (this run's ``--set`` items) and where it was made (``reused_from``)."""
    staging = directory.with_name(f".{directory.name}.reused")
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(made, staging)
    for path in sorted(staging.rglob(MANIFEST)):
        manifest = json.loads(path.read_text())
        manifest["inputs"] = {
            str(run_dir / place_in_run(Path(key), made_in)): digest for key, digest in manifest["inputs"].items()
        }
        manifest["overrides"] = list(overrides)
        manifest["reused_from"] = str(made / path.parent.relative_to(staging))
        write_json(path, manifest)
    shutil.rmtree(directory, ignore_errors=True)
    os.replace(staging, directory)


def first_made(
    runs: Iterable[Path], run_dir: Path, outputs: list[Path], record: dict, inputs: list[Path], overrides: list[str]
) -> Path | None:
    """The first run folder of ``runs`` whose copy of ``outputs`` (files of one stage folder of the run folder
    ``run_dir``) was made from ``record`` and from inputs with the content of ``inputs`` (:func:`_made_as_recorded`,
    each file compared at its place in its run); None when none was. ``runs`` is read only as far as the first
    that made them, and ``inputs`` are hashed at most once. A copy made in another run than ``run_dir`` is adopted
    into ``run_dir`` first (:func:`_adopt_outputs`, with this run's ``overrides``)."""
    try:
        places = [place_in_run(p, run_dir) for p in outputs]
        ours = {place_in_run(p, run_dir): p for p in inputs}
    except ValueError:  # an output or input outside the run's folder: not comparable
        return None
    digests: dict[Path, str] = {}

    def hashed() -> dict[Path, str]:
        if len(digests) < len(ours):
            digests.update({place: sha256_file(p) for place, p in ours.items()})
        return digests

    for run in runs:
        if _made_as_recorded([run / place for place in places], record, hashed, run):
            if run != run_dir:
                folder = places[0].parent
                _adopt_outputs(run / folder, run, run_dir / folder, run_dir, overrides)
            return run
    return None


#: arrays and columns that hold text; everything else an artifact holds must be numeric
TEXT_FIELDS = ("names", "split")


def read_npz(path: Path, expected: dict[str, tuple | None]) -> dict[str, np.ndarray]:
    """Load an npz and check keys, ranks/shapes (None entries in a shape are free), dtypes and finiteness."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ArtifactError(f"{path}: unreadable npz ({exc})") from None
    for key, shape in expected.items():
        if key not in arrays:
            raise ArtifactError(f"{path}: missing array '{key}'")
        arr = arrays[key]
        if shape is not None:
            if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)):
                raise ArtifactError(f"{path}: array '{key}' has shape {arr.shape}, expected {shape}")
        want_text = key in TEXT_FIELDS
        if want_text != (arr.dtype.kind in "US"):
            raise ArtifactError(
                f"{path}: array '{key}' has dtype {arr.dtype}, expected {'text' if want_text else 'numbers'}"
            )
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise DataError(f"{path}: array '{key}' contains NaN or Inf")
    return arrays


def read_parquet(path: Path, columns: Iterable[str]) -> pd.DataFrame:
    try:
        frame = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types
        raise ArtifactError(f"{path}: unreadable parquet ({exc})") from None
    columns = list(columns)
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ArtifactError(f"{path}: missing columns {missing}")
    wrong = [c for c in columns if c not in TEXT_FIELDS and not pd.api.types.is_numeric_dtype(frame[c])]
    if wrong:
        raise ArtifactError(f"{path}: columns {wrong} are not numeric ({frame[wrong[0]].dtype})")
    return frame
