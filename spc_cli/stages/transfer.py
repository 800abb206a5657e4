"""A sweep task's artifacts between a worker's private scratch folder and the client's data root, for a cluster with
no shared disk: packed as {path under the root: bytes}, sent back with the task's row (or through a store given as
an fsspec URL), and written by the client, every output checked against its manifest and every manifest's paths
rewritten from the worker's root to the client's, so the files equal those of a run on the client's disk."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..artifacts import MANIFEST, atomic_write_bytes, write_json
from ..errors import ArtifactError, ConfigError

__all__ = ["pack", "unpack", "open_store", "put_files", "get_files"]


def pack(root: Path, folder: Path) -> dict[str, bytes]:
    """Every file under ``folder``, keyed by its path under ``root`` (``smoke/sweep/<label>/seed-0/collect/...``)."""
    if not folder.is_dir():
        return {}
    return {
        path.relative_to(root).as_posix(): path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()
    }


def _rebased(path: str, old_root: str, new_root: str) -> str:
    """``path`` under ``old_root`` as the same path under ``new_root`` (a path elsewhere is kept)."""
    return new_root + path[len(old_root) :] if path.startswith(old_root + os.sep) else path


def unpack(files: dict[str, bytes], packed_root: str, root: Path) -> None:
    """Write packed ``files`` under ``root``: each manifest's input paths (and ``reused_from``) rewritten from
    ``packed_root`` to ``root``, each other file checked against the hash its folder's manifest records.

    Raises ArtifactError naming a file that is not what its manifest says (then nothing is written)."""
    manifests = {name: json.loads(data) for name, data in files.items() if name.rsplit("/", 1)[-1] == MANIFEST}
    for name, data in files.items():
        folder, _, base = name.rpartition("/")
        manifest = manifests.get(f"{folder}/{MANIFEST}")
        if base != MANIFEST and manifest is not None and base in manifest.get("outputs", {}):
            from hashlib import sha256

            if sha256(data).hexdigest() != manifest["outputs"][base]:
                raise ArtifactError(f"{root / name}: sent back by a worker, but not the file its manifest records")
    new_root = str(root)
    for name, data in files.items():
        if name not in manifests:
            atomic_write_bytes(root / name, data)
    for name, manifest in manifests.items():  # the manifests last, as a stage writes them
        manifest["inputs"] = {_rebased(k, packed_root, new_root): v for k, v in manifest.get("inputs", {}).items()}
        if "reused_from" in manifest:
            manifest["reused_from"] = _rebased(manifest["reused_from"], packed_root, new_root)
        write_json(root / name, manifest)


def open_store(url: str):
    """(file system, path) of a store given as an fsspec URL (``file:///tmp/store``, ``s3://bucket/sweep``, ...).

    Raises ConfigError naming ``--store`` for a scheme fsspec does not know."""
    import fsspec

    protocol, _ = fsspec.core.split_protocol(url)
    try:
        fsspec.get_filesystem_class(protocol or "file")
    except (ValueError, ImportError) as exc:
        raise ConfigError(
            f"--store {url}: {exc}; expected an fsspec URL such as file:///tmp/store or s3://bucket/path"
        ) from None
    return fsspec.core.url_to_fs(url)


def put_files(url: str, key: str, files: dict[str, bytes]) -> list[str]:
    """Put ``files`` into the store under ``key``; their names."""
    fs, base = open_store(url)
    for name, data in files.items():
        target = f"{base}/{key}/{name}"
        fs.makedirs(target.rsplit("/", 1)[0], exist_ok=True)
        fs.pipe(target, data)
    return list(files)


def get_files(url: str, key: str, names: list[str]) -> dict[str, bytes]:
    """The files a worker put into the store under ``key``."""
    fs, base = open_store(url)
    return {name: fs.cat(f"{base}/{key}/{name}") for name in names}
