"""The documentation generated from the models: JSON Schemas and the file-format tables.

``scripts/generate_schemas`` writes both (``docs/schemas/*.schema.json`` and the part of
``docs/architecture.md`` between :data:`BEGIN` and :data:`END`); ``tests/test_artifacts_docs.py``
fails when either differs from what the models give.
"""

from __future__ import annotations

import json
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin

import numpy as np
from pydantic import BaseModel

from leafprobe.artifacts._analysis import AnalysisFile
from leafprobe.artifacts._base import Artifact, Record, parse_schema
from leafprobe.artifacts._cameras import CamerasFile, TrueCamerasFile
from leafprobe.artifacts._leaves import LeavesFile, TrueLeavesFile
from leafprobe.artifacts._measurements import JournalEvent, PhotoMetadata, TraceMetadata
from leafprobe.artifacts._plan import PlanFile
from leafprobe.artifacts._scan import ScanRecord
from leafprobe.artifacts._voxels import Voxels

__all__ = ["ARTIFACTS", "DOCUMENTED", "BEGIN", "END", "schema_files", "format_tables", "replace_tables"]

#: Every model of a whole file, in pipeline order.
ARTIFACTS: tuple[type[Artifact], ...] = (ScanRecord, TrueLeavesFile, TrueCamerasFile, CamerasFile, Voxels,
                                         LeavesFile, PlanFile, PhotoMetadata, TraceMetadata, AnalysisFile)
#: Every model with a JSON Schema file and a table: the files and the journal's events.
DOCUMENTED: tuple[type[BaseModel], ...] = (*ARTIFACTS, JournalEvent)

#: Markers of the generated part of ``docs/architecture.md``.
BEGIN = "<!-- BEGIN generated file-format tables (scripts/generate_schemas) -->"
END = "<!-- END generated file-format tables -->"


def _kind(model: type[BaseModel]) -> str:
    if issubclass(model, Artifact):
        return parse_schema(model.SCHEMA)[0].removeprefix("leafprobe.")
    return "journal_event"


def schema_files() -> dict[str, str]:
    """File name (in ``docs/schemas/``) to the text of each model's JSON Schema."""
    out = {}
    for model in DOCUMENTED:
        schema = model.model_json_schema(by_alias=True)
        schema["$comment"] = f"Generated from leafprobe.artifacts.{model.__name__} by scripts/generate_schemas; do not edit."
        out[f"{_kind(model)}.schema.json"] = json.dumps(schema, indent=2, ensure_ascii=False, sort_keys=True) + "\n"
    return out


def _is_vec3(ann: Any) -> bool:
    if get_origin(ann) is not list:
        return False
    (arg,) = get_args(ann)
    return get_origin(arg) is typing.Annotated and get_args(arg)[0] is float


def _type(ann: Any) -> str:
    """A short reading of a field's type: ``[x, y, z]``, ``list of Leaf``, ``float | null``."""
    origin, args = get_origin(ann), get_args(ann)
    if _is_vec3(ann):
        return "[x, y, z]"
    if origin is typing.Annotated:
        return _type(args[0])
    if origin in (Union, types.UnionType):
        return " | ".join(_type(a) for a in args)
    if origin is Literal:
        return " | ".join(f'"{a}"' for a in args)
    if origin is list:
        return f"list of {_type(args[0])}"
    if origin is dict:
        return f"{{{_type(args[0])}: {_type(args[1])}}}"
    if ann is type(None):
        return "null"
    if ann is Any:
        return "any"
    if ann is np.ndarray:
        return "bool array"
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann.__name__
    return getattr(ann, "__name__", str(ann))


def _parts(model: type[BaseModel], seen: list[type[BaseModel]]) -> None:
    """``model`` and every record type inside it, depth first, each once."""
    if model in seen:
        return
    seen.append(model)
    for f in model.model_fields.values():
        stack = [f.annotation]
        while stack:
            ann = stack.pop()
            if isinstance(ann, type) and issubclass(ann, Record):
                _parts(ann, seen)
            stack.extend(get_args(ann))


def _table(model: type[BaseModel]) -> list[str]:
    lines = ["| field | type | required | meaning (unit, frame) |", "|---|---|---|---|"]
    for name, f in model.model_fields.items():
        key = f.alias or name
        required = "yes" if f.is_required() else "no"
        text = (f.description or "").replace("|", r"\|")
        kind = _type(f.annotation).replace("|", r"\|")
        lines.append(f"| `{key}` | {kind} | {required} | {text} |")
    return lines


def format_tables() -> str:
    """The file-format tables of every pipeline file (Markdown), from the models."""
    out = [BEGIN, "", "Generated from `leafprobe.artifacts` by `scripts/generate_schemas`; edit the models, "
           "not these tables. JSON Schemas: `docs/schemas/`.", ""]
    done: list[type[BaseModel]] = []
    for model in DOCUMENTED:
        where = f"`{model.FILESET}/{model.FILENAME}`" if getattr(model, "FILESET", "") else f"`{model.FILENAME}`"
        if issubclass(model, Artifact):
            head = f"#### {where} (`{model.SCHEMA}`, written by `leafprobe {model.PRODUCER}`)"
        else:
            head = f"#### `measurements/{model.FILENAME}`"
        out += [head, "", (model.__doc__ or "").strip().splitlines()[0], ""]
        parts: list[type[BaseModel]] = []
        _parts(model, parts)
        for part in parts:
            if part in done:
                continue
            done.append(part)
            if part is not model:
                out += [f"`{part.__name__}`: {(part.__doc__ or '').strip().splitlines()[0]}", ""]
            out += _table(part) + [""]
    out.append(END)
    return "\n".join(out)


def replace_tables(text: str) -> str:
    """``text`` (``docs/architecture.md``) with the generated part replaced by :func:`format_tables`.

    Parameters
    ----------
    text : str
        The page's text, with its two markers.

    Raises
    ------
    ValueError
        The markers are missing.
    """
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"docs/architecture.md lacks the markers {BEGIN!r} ... {END!r}")
    return text[:start] + format_tables() + text[end + len(END):]
