"""``docs/config.md``, the config reference, rendered from the schema: every key, its type, default and meaning.

    python -m spc_cli.config_reference > docs/config.md

The meaning of a key is its field's docstring in the schema (the sentence under the field in
:mod:`spc_cli.config`, in each system kind's module and in each method's module), a section's is its model's
docstring; ``tests/cli/test_config.py`` fails when the committed file and the schema disagree, and rendering
refuses a field without a docstring. No file is read or written here.
"""

from __future__ import annotations

import inspect
import json
import re
import sys
import types
import typing
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined, to_jsonable_python

__all__ = ["render", "tables", "type_text", "field_type_text", "default_text", "UndocumentedError"]

#: the command that regenerates the reference (named in its header and in the test that compares it)
COMMAND = "python -m spc_cli.config_reference > docs/config.md"


class UndocumentedError(Exception):
    """A config field without a docstring: the reference would have a key without a meaning."""


def _constraint_text(metadata: list) -> str:
    """``≥ 2``, ``> 0, < 1``: the numeric bounds among a field's annotated constraints."""
    signs = {"ge": "≥", "gt": ">", "le": "≤", "lt": "<", "min_length": "length ≥", "max_length": "length ≤"}
    parts = []
    for item in metadata:
        for attribute, sign in signs.items():
            value = getattr(item, attribute, None)
            if value is not None:
                parts.append(f"{sign} {value:g}" if isinstance(value, float) else f"{sign} {value}")
    return ", ".join(parts)


def type_text(annotation: Any) -> str:
    """A field's type in words: ``int (≥ 2)``, ``tpc | nominal``, ``float or list of float``, ``section``."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        inner, *metadata = typing.get_args(annotation)
        bounds = _constraint_text([m for item in metadata for m in getattr(item, "metadata", [item])])
        return type_text(inner) + (f" ({bounds})" if bounds else "")
    if origin is typing.Literal:
        return " | ".join(f"`{value}`" for value in typing.get_args(annotation))
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        text = " or ".join(type_text(a) for a in options)
        return text + (" or null" if len(options) < len(typing.get_args(annotation)) else "")
    if origin in (list, tuple):
        return "list of " + " ".join(type_text(a) for a in typing.get_args(annotation) if a is not Ellipsis)
    if origin is dict:
        key, value = typing.get_args(annotation)
        return f"mapping {type_text(key)} → {type_text(value)}"
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "section"
    if annotation is Any:
        return "any"
    return getattr(annotation, "__name__", str(annotation))


def default_text(field: FieldInfo) -> str:
    """A field's default as YAML would write it, ``required`` where there is none, ``(its keys)`` for a section."""
    if field.default is PydanticUndefined and field.default_factory is None:
        return "required"
    value = field.get_default(call_default_factory=True)
    if isinstance(value, BaseModel):
        return "(its keys' defaults)"
    if value is None:
        return "null"
    return "`" + json.dumps(to_jsonable_python(value), ensure_ascii=False) + "`"


def _markdown(text: str) -> str:
    """One line, reST markup as Markdown (:func:`x` and ``x`` as `x`)."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", " ".join(text.split()))
    return text.replace("``", "`")


def _cell(text: str) -> str:
    """One table cell: :func:`_markdown`, with ``|`` escaped."""
    return _markdown(text).replace("|", "\\|")


def _section_models(field: FieldInfo) -> list[type[BaseModel]]:
    """The section models a field holds (one, a list of one, or a kind's union of several); [] for a plain value."""
    options = typing.get_args(field.annotation) or (field.annotation,)
    return [a for a in options if isinstance(a, type) and issubclass(a, BaseModel)]


def field_type_text(field: FieldInfo) -> str:
    """A field's type with its own bounds (pydantic keeps a field's top-level constraints beside its annotation);
    a union of sections (``system``) is the section its ``kind`` chooses."""
    if len(_section_models(field)) > 1:
        return "section, chosen by its `kind`"
    bounds = _constraint_text(field.metadata)
    return type_text(field.annotation) + (f" ({bounds})" if bounds else "")


def _sections(model: type[BaseModel], path: str) -> list[tuple[str, type[BaseModel]]]:
    """``(dotted path, model)`` of ``model`` and of every section below it, depth first in field order."""
    out = [(path, model)]
    for name, field in model.model_fields.items():
        for section in _section_models(field):
            out += _sections(section, f"{path}.{name}" if path else name)
    return out


def _model_doc(model: type[BaseModel]) -> str:
    """The first paragraph of a section model's own docstring ('' where it has none: never a base class's)."""
    own = model.__dict__.get("__doc__")
    return " ".join(inspect.cleandoc(own).split("\n\n")[0].split()) if own else ""


def _meaning(field: FieldInfo) -> str:
    """A field's docstring; for a section without one (a method's ``refine`` section), its model's docstring."""
    if field.description:
        return field.description
    models = _section_models(field)
    return _model_doc(models[0]) if len(models) == 1 else ""


def _table(path: str, model: type[BaseModel], missing: list[str]) -> list[str]:
    doc = _model_doc(model)
    lines = [f"### `{path}`" if path else "### top level", ""]
    if doc:
        lines += [_markdown(doc), ""]
    lines += ["| key | type | default | meaning |", "|---|---|---|---|"]
    for name, field in model.model_fields.items():
        key = field.alias or name
        meaning = _meaning(field)
        if not meaning:
            missing.append(f"{path}.{key}" if path else key)
        lines.append(f"| `{key}` | {_cell(field_type_text(field))} | {_cell(default_text(field))} | {_cell(meaning)} |")
    return [*lines, ""]


def tables(sections: list[tuple[str, type[BaseModel]]]) -> list[str]:
    """One Markdown table per ``(dotted path, section model)``: key, type, default, meaning. Raises
    UndocumentedError naming every field of them that has no docstring."""
    missing: list[str] = []
    lines = [line for path, model in sections for line in _table(path, model, missing)]
    if missing:
        raise UndocumentedError(f"config fields without a docstring (write one under each field): {', '.join(missing)}")
    return lines


def render() -> str:
    """The Markdown of ``docs/config.md``: the top level, each section, the ``system`` section of each registered
    kind and the ``refine`` sections each method defines. Raises UndocumentedError naming every field that has
    no docstring."""
    from .config import ExperimentConfig
    from .systems import SYSTEM_KINDS

    shared = [(p, m) for p, m in _sections(ExperimentConfig, "") if not p.startswith("system")]
    by_kind = [(name, _sections(kind.config_model, "system")) for name, kind in SYSTEM_KINDS.items()]
    tables([*shared, *(section for _, sections in by_kind for section in sections)])  # every missing one at once
    lines = [
        "# Config reference",
        "",
        f"Generated from the schema by `{COMMAND}`; `tests/cli/test_config.py` fails when the two disagree. Every "
        "key of an experiment YAML, with its type, its default and what it sets; a key not listed here is an "
        "error. `spc config show --config C` prints a config with every default filled in, and `--set "
        "field.path=value` overrides one key on any command.",
        "",
        "## The experiment",
        "",
        *tables(shared),
        "## `system`, by kind",
        "",
        "The section's `kind` chooses which of these it is.",
        "",
    ]
    for name, sections in by_kind:
        lines += [f"## kind `{name}`", "", *tables(sections)]
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    try:
        sys.stdout.write(render())
    except UndocumentedError as exc:
        print(f"spc_cli.config_reference: {exc}", file=sys.stderr)
        sys.exit(2)
