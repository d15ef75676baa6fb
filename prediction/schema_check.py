"""Validation of plain data (parsed JSON/TOML) against the JSON Schema files shipped in
``prediction/schemas``.

A small, strict reader of the JSON Schema (draft 2020-12) keywords those files use: ``type``,
``const``, ``enum``, ``required``, ``properties``, ``additionalProperties``, ``minProperties``,
``items``, ``minItems``, ``maxItems``, ``minLength``, ``minimum``, ``maximum``, ``oneOf`` and
local ``$ref`` (``#/$defs/...``). It is stricter than the standard in one place: a ``number``
must be finite (TOML has ``nan`` and ``inf``; a coordinate or width of NaN is never valid), and
``true``/``false`` are never numbers. A keyword the reader does not know raises
:class:`SchemaError` when the schema is loaded, so a schema can never be half-checked.

Errors name the place in the document (``strips[3].width``), what was expected and what was
found; :func:`validate` returns all of them, sorted, and :func:`check` raises the first ones.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from importlib import resources
from typing import Any

from prediction.errors import PedmpcError

KNOWN_KEYWORDS = frozenset(
    {
        "$schema",
        "$id",
        "$defs",
        "$ref",
        "title",
        "description",
        "type",
        "const",
        "enum",
        "required",
        "properties",
        "additionalProperties",
        "minProperties",
        "items",
        "minItems",
        "maxItems",
        "minLength",
        "minimum",
        "maximum",
        "oneOf",
    }
)
MAX_REPORTED = 5


class SchemaError(PedmpcError, ValueError):
    """A schema file uses a keyword this reader does not implement."""


def _check_keywords(schema: Any, where: str = "#") -> None:
    if isinstance(schema, dict):
        unknown = set(schema) - KNOWN_KEYWORDS
        if unknown and where.split("/")[-1] not in ("properties", "$defs"):
            raise SchemaError(f"schema {where}: unsupported keywords {sorted(unknown)}")
        for key, sub in schema.items():
            if key in ("const", "enum", "required", "description", "title"):
                continue
            _check_keywords(sub, f"{where}/{key}")
    elif isinstance(schema, list):
        for i, sub in enumerate(schema):
            _check_keywords(sub, f"{where}/{i}")


@lru_cache(maxsize=8)
def load_schema(filename: str) -> dict[str, Any]:
    """A shipped schema (``prediction/schemas/<filename>``), its keywords checked."""
    text = (resources.files("prediction") / "schemas" / filename).read_text()
    schema = json.loads(text)
    _check_keywords(schema)
    return schema


def _type_ok(value: Any, kind: str) -> bool:
    if kind == "object":
        return isinstance(value, dict)
    if kind == "array":
        return isinstance(value, list | tuple)
    if kind == "string":
        return isinstance(value, str)
    if kind == "boolean":
        return isinstance(value, bool)
    if kind == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "number":
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    raise SchemaError(f"unsupported type {kind!r}")


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _resolve(root: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        ref = schema["$ref"]
        if not ref.startswith("#/"):
            raise SchemaError(f"only local references are supported, got {ref!r}")
        node: Any = root
        for part in ref[2:].split("/"):
            node = node[part]
        schema = node
    return schema


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _scalar_errors(value: Any, schema: dict[str, Any], path: str) -> list[str]:
    where = path or "(top level)"
    if "const" in schema and value != schema["const"]:
        return [f"{where}: must be {schema['const']!r}, got {_show(value)}"]
    if "enum" in schema and value not in schema["enum"]:
        return [f"{where}: must be one of {schema['enum']}, got {_show(value)}"]
    kind = schema.get("type")
    if kind is not None and not _type_ok(value, kind):
        article = "an" if kind[0] in "aeiou" else "a"
        extra = " (finite)" if kind == "number" else ""
        hint = f" ({schema['description']})" if "description" in schema else ""
        return [f"{where}: must be {article} {kind}{extra}{hint}, got {_show(value)}"]
    out = []
    if isinstance(value, str) and len(value) < schema.get("minLength", 0):
        out.append(f"{where}: must not be empty")
    if kind in ("number", "integer"):
        if "minimum" in schema and value < schema["minimum"]:
            out.append(f"{where}: {value} is below the minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            out.append(f"{where}: {value} is above the maximum {schema['maximum']}")
    return out


def _object_errors(
    root: dict[str, Any], value: dict[str, Any], schema: dict[str, Any], path: str
) -> list[str]:
    where = path or "(top level)"
    props = schema.get("properties", {})
    out = [f"{where}: missing required key {k!r}" for k in schema.get("required", ()) if k not in value]
    if len(value) < schema.get("minProperties", 0):
        out.append(f"{where}: must not be empty")
    extra = schema.get("additionalProperties", True)
    for key, sub in value.items():
        if key in props:
            out += _errors(root, sub, props[key], _join(path, str(key)))
        elif extra is False:
            allowed = ", ".join(sorted(props))
            out.append(f"{where}: unknown key {str(key)!r} (allowed: {allowed})")
        elif isinstance(extra, dict):
            out += _errors(root, sub, extra, _join(path, str(key)))
    return out


def _array_errors(
    root: dict[str, Any], value: list[Any] | tuple[Any, ...], schema: dict[str, Any], path: str
) -> list[str]:
    out = []
    n = len(value)
    if n < schema.get("minItems", 0) or n > schema.get("maxItems", math.inf):
        lo, hi = schema.get("minItems", 0), schema.get("maxItems")
        count = f"at least {lo}" if hi is None else str(lo) if lo == hi else f"{lo} to {hi}"
        out.append(f"{path or '(top level)'}: must have {count} items, got {n}")
    if "items" in schema:
        for i, item in enumerate(value):
            out += _errors(root, item, schema["items"], _join(path, i))
    return out


def _one_of_errors(root: dict[str, Any], value: Any, schema: dict[str, Any], path: str) -> list[str]:
    branches = [_resolve(root, b) for b in schema["oneOf"]]
    typed = [b for b in branches if "type" not in b or _type_ok(value, b["type"])]
    if len(typed) == 1:
        return _errors(root, value, typed[0], path)
    passing = [b for b in typed if not _errors(root, value, b, path)]
    if len(passing) == 1:
        return []
    hint = schema.get("description", "see the schema")
    return [f"{path or '(top level)'}: got {_show(value)}; expected: {hint}"]


def _errors(root: dict[str, Any], value: Any, schema: dict[str, Any], path: str) -> list[str]:
    schema = _resolve(root, schema)
    if "oneOf" in schema:
        return _one_of_errors(root, value, schema, path)
    out = _scalar_errors(value, schema, path)
    if out:
        return out
    if isinstance(value, dict):
        return _object_errors(root, value, schema, path)
    if isinstance(value, list | tuple):
        return _array_errors(root, value, schema, path)
    return []


def validate(data: Any, schema: dict[str, Any]) -> list[str]:
    """Every violation of ``schema`` by ``data`` (empty when valid), sorted by place."""
    return sorted(_errors(schema, data, schema, ""))


def check(data: Any, schema: dict[str, Any], *, what: str, error: type[Exception]) -> None:
    """Raise ``error`` listing up to five violations of ``schema`` by ``data``.

    Parameters
    ----------
    data : Any
        Parsed JSON/TOML document.
    schema : dict
        The schema (from :func:`load_schema`).
    what : str
        The document's name for messages, e.g. ``"map file 'x.json'"``.
    error : type
        Exception class to raise.
    """
    problems = validate(data, schema)
    if problems:
        more = f" (and {len(problems) - MAX_REPORTED} more)" if len(problems) > MAX_REPORTED else ""
        raise error(f"{what}: " + "; ".join(problems[:MAX_REPORTED]) + more)
