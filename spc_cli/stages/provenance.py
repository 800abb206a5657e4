"""What a stage's outputs depend on: the config fields it reads, a plugin's source, and the package's code.

Each stage declares the config fields it reads (``READS`` in its module: a top-level section such as ``data``, or
a dotted field such as ``evaluate.closed_loop``); ``tests/stages/test_provenance.py`` runs every stage with every
other field made unreadable. A stage's manifest records the values of those fields (``reads``), their hash
(``config_hash``, with the plugin's source where the system is a plugin), the plugin's source hash on its own
(``source_hash``), and the package's code hash. So ``--set refine.tau=3`` leaves collect, identify and
build-scenarios up to date, and a stale input names the earliest stage that is really stale and why.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "STAGES",
    "MANIFEST_STAGES",
    "stage_reads",
    "read_values",
    "ADDED_SINCE_RECORDED",
    "reads_hash",
    "changed_fields",
    "compact",
    "run_label",
    "experiment_folder",
]

#: the stages of a run, in order (each reads the outputs of those before it)
STAGES = ("collect", "identify", "build-scenarios", "refine", "evaluate")
#: the stage whose reads a manifest's stage name shares: a refine method's on-policy flights are refine's
MANIFEST_STAGES = {**{stage: stage for stage in STAGES}, "onpolicy-collect": "refine"}


def stage_reads(stage: str) -> tuple[str, ...]:
    """The config fields a stage (or a manifest's stage name, :data:`MANIFEST_STAGES`) reads, as it declares them."""
    from . import build_scenarios, collect, evaluate, identify, refine

    modules = {
        "collect": collect,
        "identify": identify,
        "build-scenarios": build_scenarios,
        "refine": refine,
        "evaluate": evaluate,
    }
    return modules[MANIFEST_STAGES[stage]].READS


#: settings added after runs had recorded what they read, each with the value that reproduces those runs: at that
#: value a setting is left out of the record, so a run made before it existed stays up to date (any other value is
#: recorded, and makes such a run stale)
ADDED_SINCE_RECORDED: dict[str, Any] = {"refine.deployment_trace_every": 1}


def read_values(config, fields: tuple[str, ...]) -> dict[str, Any]:
    """{field: its value as JSON} for the dotted ``fields`` of a validated config, less the settings of
    :data:`ADDED_SINCE_RECORDED` that hold their old runs' value."""
    dumped = config.model_dump(mode="json")
    for added, old_value in ADDED_SINCE_RECORDED.items():
        *parents, leaf = added.split(".")
        section = dumped
        for part in parents:
            section = section.get(part, {})
        if section.get(leaf, old_value) == old_value:
            section.pop(leaf, None)
    values = {}
    for path in fields:
        node = dumped
        for part in path.split("."):
            node = node[part]
        values[path] = node
    return values


def reads_hash(values: dict[str, Any], source_hash: str) -> str:
    """SHA-256 of the canonical JSON of the fields a stage read, and of the plugin source it ran ('' for none)."""
    h = hashlib.sha256(json.dumps(values, sort_keys=True, separators=(",", ":")).encode())
    h.update(source_hash.encode())
    return h.hexdigest()


def _leaves(value: Any, prefix: str) -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_leaves(item, f"{prefix}.{key}"))
        return out
    return {prefix: value}


def changed_fields(recorded: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """The fields whose values differ between a manifest's ``reads`` and the config's, as ``field: old -> new``
    (a field one side lacks reads ``(none)``), in the config's order."""
    old, new = {}, {}
    for path, value in recorded.items():
        old.update(_leaves(value, path))
    for path, value in current.items():
        new.update(_leaves(value, path))
    out = []
    for path in [*new, *(p for p in old if p not in new)]:
        if old.get(path, "(none)") != new.get(path, "(none)"):
            out.append(f"{path}: {_shown(old.get(path, '(none)'))} -> {_shown(new.get(path, '(none)'))}")
    return out


def _shown(value: Any) -> str:
    text = value if isinstance(value, str) and value == "(none)" else json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def compact(value: Any) -> str:
    """A value as it is written in ``--set`` (and in a run folder's name): ``5``, ``abc``, ``[10,1]``."""
    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))


def run_label(overrides: Sequence[str]) -> str:
    """The name of the folder a run with these ``--set`` items has of its own, ``refine.tau=3,cost.Q=[10,1]`` (the
    items that change a field some stage reads, as written); '' where none does (``report.*``)."""
    from ..config import parse_override

    read = {field.split(".")[0] for stage in STAGES for field in stage_reads(stage)}
    items = []
    for item in overrides:
        key, _values = parse_override(item)  # a malformed item is refused here, naming it
        if key.split(".")[0] in read:
            items.append(f"{key}={''.join(item.partition('=')[2].split())}")  # as written, without spaces
    return ",".join(items)


def experiment_folder(data_root: str | Path, experiment: str, overrides: Sequence[str] = ()) -> Path:
    """Where the runs of an experiment live: ``<data-root>/<experiment>``, and ``<data-root>/<experiment>/<label>``
    for a run with ``--set`` items that change what a stage reads (:func:`run_label`): such a run never replaces
    the runs of the config as written. Its seeds are ``seed-<s>`` in it, its report ``report/``."""
    label = run_label(overrides)
    base = Path(data_root) / experiment
    return base / label if label else base
