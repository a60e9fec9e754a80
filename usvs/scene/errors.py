"""`SceneError`, and the translation of pydantic's validation errors into its one line.

Every problem with a scene file is reported as ``<file>: <dotted field>: <reason>``, e.g.
``scenes/foo.yaml: servo.gain: must be > 0 (got -1.0)``: the field is found from the pydantic error
location, the reason from the error kind and the field's annotation ("must be a number", "must be a
list of 3 numbers", "unknown key 'gian' (did you mean 'gain'?)", …). Cross-field validators raise
`FieldIssue` to name the field they blame.
"""

from __future__ import annotations

import difflib
import os
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ValidationError

from usvs.errors import UsvsError


class SceneError(UsvsError, ValueError):
    """A scene file is unusable. ``str(error)`` is exactly one line: ``<file>: <field>: <reason>``.

    Attributes:
        path: the scene file as the caller gave it.
        field: dotted field name (``servo.gain``, ``organ.semi_axes_m[1]``), or None for problems
            with the file itself (missing, empty, not YAML, not a mapping).
        reason: the reason alone.
    """

    def __init__(self, path: str | os.PathLike, reason: str, field: str | None = None) -> None:
        self.path = str(path)
        self.field = field
        self.reason = reason
        where = f"{self.path}: {field}: " if field else f"{self.path}: "
        super().__init__(where + reason)

    def __reduce__(self) -> tuple:  # picklable (dask) despite the custom signature
        return (type(self), (self.path, self.reason, self.field))


class FieldIssue(ValueError):
    """Raised by cross-field validators: names the offending field relative to the validated model."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(message)


def format_number(x: float) -> str:
    """A number as messages and the reference table show it (6 significant digits)."""
    return f"{x:.6g}"


def describe_value(value: Any) -> str:
    """A short rendering of a bad input value for the "(got …)" part of a message."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list | tuple):
        return f"a list of {len(value)} item{'s' if len(value) != 1 else ''}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def unwrap(annotation: Any) -> tuple[Any, bool]:
    """(inner annotation without Annotated/Optional, whether None is allowed)."""
    nullable = False
    while True:
        origin = typing.get_origin(annotation)
        if origin is Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            nullable = nullable or len(args) < len(typing.get_args(annotation))
            annotation = args[0] if len(args) == 1 else annotation
            if len(args) != 1:
                return annotation, nullable
        else:
            return annotation, nullable


def is_model(annotation: Any) -> bool:
    """Whether an (unwrapped) annotation is a pydantic model, i.e. a mapping section of the file."""
    return isinstance(annotation, type) and issubclass(annotation, BaseModel)


def _annotation_at(root: type[BaseModel], loc: tuple) -> tuple[Any, bool] | None:
    """The (unwrapped annotation, nullable) of the field at a pydantic error location, if known."""
    annotation: Any = root
    nullable = False
    for part in loc:
        if is_model(annotation) and isinstance(part, str) and part in annotation.model_fields:
            annotation, nullable = unwrap(annotation.model_fields[part].annotation)
        elif typing.get_origin(annotation) is tuple and isinstance(part, int):
            args = typing.get_args(annotation)
            if part >= len(args):
                return None
            annotation, nullable = unwrap(args[part])
        else:
            return None
    return annotation, nullable


def _dotted(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _kind(annotation: Any) -> str:
    """Human name of a value type, for 'must be …' messages."""
    if typing.get_origin(annotation) is tuple:
        args = typing.get_args(annotation)
        return f"a list of {len(args)} {_kind(unwrap(args[0])[0]).removeprefix('a ').removeprefix('an ')}s"
    if is_model(annotation):
        return "a mapping"
    if typing.get_origin(annotation) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(annotation))
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string", Path: "a file path"}.get(
        annotation, "a valid value"
    )


_TYPE_ERRORS = {
    "float_type", "float_parsing", "int_type", "int_parsing", "int_from_float", "bool_type", "bool_parsing",
    "string_type", "path_type", "model_type", "model_attributes_type", "dict_type", "tuple_type", "list_type",
    "literal_error", "is_instance_of",
}  # fmt: skip
_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"), "less_than": ("<", "lt"),
           "less_than_equal": ("<=", "le")}  # fmt: skip


def _unknown_key(root: type[BaseModel], loc: tuple) -> str:
    key = loc[-1]
    parent = _annotation_at(root, loc[:-1])
    allowed = list(parent[0].model_fields) if parent is not None and is_model(parent[0]) else []
    close = difflib.get_close_matches(str(key), allowed, n=1)
    hint = f"did you mean {close[0]!r}?" if close else "allowed: " + ", ".join(allowed)
    return f"unknown key {str(key)!r} ({hint})"


def _wrong_length(root: type[BaseModel], kind: str, loc: tuple, value: Any) -> tuple[str, str]:
    tuple_loc = loc[:-1] if kind == "missing" else loc  # a missing item of a fixed-length list
    tuple_ann = _annotation_at(root, tuple_loc)
    want = _kind(tuple_ann[0]) if tuple_ann is not None else "a list of the right length"
    return _dotted(tuple_loc), f"must be {want} (got {describe_value(value)})"


def describe_error(root: type[BaseModel], err: Mapping[str, Any]) -> tuple[str, str]:
    """(dotted field, reason) of one pydantic error dict raised while validating the model `root`."""
    kind, loc, value, ctx = err["type"], tuple(err["loc"]), err.get("input"), err.get("ctx") or {}
    if kind == "extra_forbidden":
        return _dotted(loc), _unknown_key(root, loc)
    if kind == "invalid_key":
        return _dotted(loc[:-1]) or "(top level)", f"keys must be strings (got {describe_value(loc[-1])})"
    if kind in ("too_short", "too_long") or (kind == "missing" and loc and isinstance(loc[-1], int)):
        return _wrong_length(root, kind, loc, value)
    if kind == "missing":
        return _dotted(loc), "required key missing"
    if kind == "value_error":
        exc = ctx.get("error")
        if isinstance(exc, FieldIssue):
            return (exc.field if not loc else _dotted(loc) + "." + exc.field), str(exc)
        return _dotted(loc) or "(top level)", str(exc) if exc is not None else err["msg"]
    if kind == "finite_number":
        return _dotted(loc), f"must be a finite number (got {describe_value(value)})"
    if kind in _BOUNDS:
        symbol, key = _BOUNDS[kind]
        return _dotted(loc), f"must be {symbol} {format_number(float(ctx[key]))} (got {describe_value(value)})"
    if kind in _TYPE_ERRORS:
        found = _annotation_at(root, loc)
        annotation, nullable = found if found is not None else (None, False)
        want = _kind(annotation) if annotation is not None else err["msg"].removeprefix("Input should be ")
        if kind == "literal_error" and annotation is None:
            want = "one of " + str(ctx.get("expected", "the allowed values"))
        return _dotted(loc), f"must be {want}{' or null' if nullable else ''} (got {describe_value(value)})"
    message = err["msg"]
    return _dotted(loc) or "(top level)", message[:1].lower() + message[1:]


def scene_error(shown: str, root: type[BaseModel], exc: ValidationError) -> SceneError:
    """The one-line `SceneError` of a failed validation: its first error, and how many others there are."""
    # a misspelt key also makes the real one "missing": report the unknown key first
    errors = sorted(exc.errors(include_url=False), key=lambda e: e["type"] != "extra_forbidden")
    field, reason = describe_error(root, errors[0])
    if len(errors) > 1:
        reason += f" [+{len(errors) - 1} more]"
    return SceneError(shown, reason, field)
