"""Reading scene files: `load_scene` is the only entry point that reads them.

Every problem (missing or empty file, bad YAML, unknown key, wrong type, NaN/inf, non-positive size,
inconsistent rates, missing mesh file, …) raises `SceneError`, whose text is one line naming the file
and the dotted field: ``scenes/foo.yaml: servo.gain: must be > 0 (got -1.0)``.

The file is checked before it is read: a regular file (a FIFO would block, /dev/zero never ends) of at
most `usvs.limits.SCENE_FILE_BYTES`. YAML is read with a strict safe loader: duplicate keys are errors,
mappings and lists nest at most `usvs.limits.SCENE_NESTING` deep, and plain scalars follow the YAML 1.2
core schema (``1e-6`` is a number, booleans are only true/false). A plain scalar that YAML 1.1 reads
otherwise (``1:30`` as 90, ``yes``/``on`` as true, ``017`` as 15, ``0x1f``, ``1_000``, dates) is refused
with its field: write what you mean, or quote it. A scene is a file path, or the name of a shipped scene
(``egg_bmode``, ``tiny/bmode_short``; `usvs.resources.shipped_scene`).
"""

from __future__ import annotations

import copy
import os
import re
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from usvs.limits import SCENE_FILE_BYTES, SCENE_NESTING
from usvs.resources import DEFAULT_SCENE_PATH, shipped_scene
from usvs.scene.errors import SceneError, describe_value, scene_error
from usvs.scene.schema import Scene
from usvs.scene.versions import migrate

_AMBIGUOUS_TAG = "tag:usvs,2025:yaml11"


class Ambiguous(str):
    """A plain scalar that YAML 1.1 and YAML 1.2 read differently (``1:30``, ``yes``, ``017``): refused."""


class _SceneLoader(yaml.SafeLoader):
    """Safe YAML loader: YAML 1.2 core scalars, YAML 1.1-only forms marked `Ambiguous`, duplicate keys
    refused, nesting bounded by `SCENE_NESTING`."""

    _depth = 0

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node | None:
        self._depth += 1
        try:
            if self._depth > SCENE_NESTING:
                raise yaml.composer.ComposerError(
                    None, None, f"nesting deeper than {SCENE_NESTING} levels (usvs.limits.SCENE_NESTING)",
                    self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_SceneLoader.yaml_implicit_resolvers = {}
_RESOLVERS = (  # tried in this order for a plain scalar; the first match gives its tag, else it is a string
    (_AMBIGUOUS_TAG,  # YAML 1.1 only: booleans, octal/hex/binary, '_' in numbers, sexagesimal, dates, '='
     r"(?:yes|Yes|YES|no|No|NO|y|Y|n|N|on|On|ON|off|Off|OFF)"
     r"|[-+]?0[0-9_]+|[-+]?0[xob][0-9a-fA-F_]+|[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+(?:\.[0-9_]*)?"
     r"|(?=[^_]*_)[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)?|(?=[^_]*_)[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?"
     r"|[0-9]{4}-[0-9]{1,2}-[0-9]{1,2}(?:[Tt ].*)?|=",
     list("-+0123456789.yYnNoO=")),
    ("tag:yaml.org,2002:null", r"~|null|Null|NULL|", ["~", "n", "N", ""]),
    ("tag:yaml.org,2002:bool", r"true|True|TRUE|false|False|FALSE", list("tTfF")),
    ("tag:yaml.org,2002:int", r"[-+]?(?:0|[1-9][0-9]*)", list("-+0123456789")),
    ("tag:yaml.org,2002:float",
     r"[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN)",
     list("-+0123456789.")),
    ("tag:yaml.org,2002:merge", r"<<", ["<"]),
)
for _tag, _pattern, _first in _RESOLVERS:
    _SceneLoader.add_implicit_resolver(_tag, re.compile(f"^(?:{_pattern})$"), _first)
_SceneLoader.add_constructor(_AMBIGUOUS_TAG, lambda loader, node: Ambiguous(loader.construct_scalar(node)))


def _construct_mapping_unique(loader: _SceneLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=True)
        try:
            duplicate = key in seen
            seen.add(key)
        except TypeError:  # unhashable key: let the base constructor report it
            continue
        if duplicate:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
    loader.flatten_mapping(node)
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_SceneLoader.add_constructor("tag:yaml.org,2002:map", _construct_mapping_unique)


def parse_yaml_value(text: str) -> Any:
    """A value written as in a scene file (e.g. for `--set FIELD=VALUE`): YAML with the scene loader's rules
    (a YAML 1.1-only form comes back `Ambiguous` and is refused, with its field, by `load_scene`)."""
    return yaml.load(text, Loader=_SceneLoader)  # noqa: S506 (a SafeLoader subclass)


def _yaml11_meaning(text: str) -> str:
    """What plain YAML 1.1 (PyYAML's safe loader) makes of a scalar, for the refusal's message."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return "something else"
    if hasattr(value, "isoformat"):
        return f"the date {value.isoformat()}"
    return "true" if value is True else "false" if value is False else repr(value)


def _find_ambiguous(node: Any, path: str, seen: set[int]) -> tuple[str, Ambiguous] | None:
    """The first `Ambiguous` key or value under `node` (dotted path, value); shared (aliased) nodes once."""
    if isinstance(node, Ambiguous):
        return path, node
    if isinstance(node, dict | list) and id(node) not in seen:
        seen.add(id(node))
        items = node.items() if isinstance(node, dict) else enumerate(node)
        for key, value in items:
            if isinstance(key, Ambiguous):
                return (f"{path}.{key}" if path else str(key)), key
            where = f"{path}[{key}]" if isinstance(node, list) else (f"{path}.{key}" if path else str(key))
            found = _find_ambiguous(value, where, seen)
            if found is not None:
                return found
    return None


def _refuse_ambiguous(data: dict, shown: str) -> None:
    found = _find_ambiguous(data, "", set())
    if found is not None:
        field, text = found
        raise SceneError(shown, f"{str(text)!r} is ambiguous: YAML 1.1 reads it as {_yaml11_meaning(text)}; "
                         "write the value you mean (numbers in decimal, true or false), or quote it as text", field)


def default_scene_path() -> Path:
    """The scene `python -m usvs.run` uses without argument: the shipped scenes/ellipsoid_exact.yaml."""
    return DEFAULT_SCENE_PATH


def scene_file(path: str | os.PathLike) -> Path:
    """The file of a scene argument: `path` itself if it is a file, else the shipped scene of that name, else
    `path` (whose reading then reports "scene file not found")."""
    file = Path(path).expanduser()
    if not file.is_file():
        shipped = shipped_scene(str(path))
        if shipped is not None:
            return shipped
    return file


def load_scene(path: str | os.PathLike, overrides: Mapping[str, Any] | None = None) -> Scene:
    """Read and validate a scene file.

    Args:
        path: the YAML file, or the name of a shipped scene (``egg_bmode``, ``tiny/bmode_short``) when no
            such file exists. Relative paths inside the file are relative to its folder.
        overrides: optional values replacing those of the file before validation, by dotted key,
            e.g. ``{"duration_s": 5.0, "record.enabled": False}`` (for command-line options).

    Returns:
        The frozen `Scene`; ``name`` defaults to the file stem; paths are absolute.

    Raises:
        SceneError: one line ``<path>: <field>: <reason>`` for any problem with the file or its content
            (``<path>`` as given).
    """
    shown = str(path)
    file = scene_file(path)
    data = _read_yaml(file, shown)
    if overrides:
        data = _apply_overrides(data, overrides, shown)
    _refuse_ambiguous(data, shown)
    data = migrate(data, shown)
    context = {"base_dir": file.resolve().parent, "stem": file.stem}
    try:
        return Scene.model_validate(data, context=context)
    except ValidationError as exc:
        raise scene_error(shown, Scene, exc) from None


_FILE_KINDS = {stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
               stat.S_IFSOCK: "a socket"}


def _read_bytes(file: Path, shown: str) -> bytes:
    """The file's bytes, after checking (on the open file, without blocking) that it is a regular file of at
    most `SCENE_FILE_BYTES`."""
    try:
        fd = os.open(file, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise SceneError(shown, "scene file not found") from None
    except OSError as exc:
        raise SceneError(shown, f"cannot read: {exc.strerror or exc}") from None
    with os.fdopen(fd, "rb") as stream:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise SceneError(shown, "is a directory, not a scene file")
        if not stat.S_ISREG(mode):
            kind = _FILE_KINDS.get(stat.S_IFMT(mode), "a special file")
            raise SceneError(shown, f"not a regular file ({kind}): give a scene file")
        content = stream.read(SCENE_FILE_BYTES + 1)
    if len(content) > SCENE_FILE_BYTES:
        raise SceneError(shown, f"scene file larger than {SCENE_FILE_BYTES} bytes (usvs.limits.SCENE_FILE_BYTES, "
                         "which a scene file cannot raise): a scene is a few kB; keep large data in separate files")
    return content


def _read_text(file: Path, shown: str) -> str:
    try:
        text = _read_bytes(file, shown).decode("utf-8")
    except UnicodeDecodeError:
        raise SceneError(shown, "cannot read: not UTF-8 text") from None
    except OSError as exc:
        raise SceneError(shown, f"cannot read: {exc.strerror or exc}") from None
    if not text.strip():
        raise SceneError(shown, "empty scene file")
    return text


#: Parsed documents by their text (most recent last), at most `_PARSED_CACHE_SIZE`: a sweep loads the same
#: scene file for each of its trials with other overrides, and PyYAML's pure-Python parser is most of the time
#: `load_scene` takes. Keyed by the whole text (read each time, a few kB), so an edited file is parsed again.
_PARSED: dict[str, Any] = {}
_PARSED_CACHE_SIZE = 16


def _parse_yaml_cached(text: str) -> Any:
    """``yaml.load(text)`` with the scene loader, through `_PARSED`; a fresh deep copy each call (callers change
    the document). Errors are not cached: a bad file is parsed, and refused, each time."""
    data = _PARSED.pop(text, None)
    if data is None:
        data = yaml.load(text, Loader=_SceneLoader)  # noqa: S506 (a SafeLoader subclass)
        while len(_PARSED) >= _PARSED_CACHE_SIZE:
            del _PARSED[next(iter(_PARSED))]
    _PARSED[text] = data
    return copy.deepcopy(data)


def _read_yaml(file: Path, shown: str) -> dict:
    text = _read_text(file, shown)
    try:
        data = _parse_yaml_cached(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = " ".join(str(exc.problem or exc.context or "syntax error").split())
        raise SceneError(shown, f"not valid YAML{where}: {problem}") from None
    except yaml.YAMLError as exc:
        raise SceneError(shown, f"not valid YAML: {' '.join(str(exc).split())}") from None
    if data is None:
        raise SceneError(shown, "empty scene file (no keys)")
    if not isinstance(data, dict):
        raise SceneError(shown, f"must be a mapping of keys at the top level (got {describe_value(data)})")
    return data


def _apply_overrides(data: dict, overrides: Mapping[str, Any], shown: str) -> dict:
    data = copy.deepcopy(data)
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        node = data
        for i, part in enumerate(parents):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise SceneError(shown, f"cannot override {dotted!r}: not a mapping", ".".join(parents[: i + 1]))
            node = child
        node[leaf] = value
    return data
