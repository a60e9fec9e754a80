"""Reading scene files: `load_scene` is the only entry point that reads them.

Every problem (missing or empty file, bad YAML, unknown key, wrong type, NaN/inf, non-positive size,
inconsistent rates, missing mesh file, …) raises `SceneError`, whose text is one line naming the file
and the dotted field: ``scenes/foo.yaml: servo.gain: must be > 0 (got -1.0)``.

YAML is read with a strict safe loader: duplicate keys are errors, and ``1e-6`` is a number (plain
YAML 1.1 reads it as a string). A scene is a file path, or the name of a shipped scene
(``egg_bmode``, ``tiny/bmode_short``; `usvs.resources.shipped_scene`).
"""

from __future__ import annotations

import copy
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from usvs.resources import DEFAULT_SCENE_PATH, shipped_scene
from usvs.scene.errors import SceneError, describe_value, scene_error
from usvs.scene.schema import Scene


class _SceneLoader(yaml.SafeLoader):
    """Safe YAML loader that also reads 1e-6 as a float (YAML 1.1 wants 1.0e-6) and refuses duplicate keys."""


_SceneLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_SceneLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+|[-+]?\.[0-9][0-9_]*[eE][-+]?[0-9]+)$"),
    list("-+0123456789."),
)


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
    """A value written as in a scene file (e.g. for `--set FIELD=VALUE`): YAML with the scene loader's rules."""
    return yaml.load(text, Loader=_SceneLoader)  # noqa: S506 (a SafeLoader subclass)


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
    context = {"base_dir": file.resolve().parent, "stem": file.stem}
    try:
        return Scene.model_validate(data, context=context)
    except ValidationError as exc:
        raise scene_error(shown, Scene, exc) from None


def _read_text(file: Path, shown: str) -> str:
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(shown, "scene file not found") from None
    except IsADirectoryError:
        raise SceneError(shown, "is a directory, not a scene file") from None
    except UnicodeDecodeError:
        raise SceneError(shown, "cannot read: not UTF-8 text") from None
    except OSError as exc:
        raise SceneError(shown, f"cannot read: {exc.strerror or exc}") from None
    if not text.strip():
        raise SceneError(shown, "empty scene file")
    return text


def _read_yaml(file: Path, shown: str) -> dict:
    text = _read_text(file, shown)
    try:
        data = yaml.load(text, Loader=_SceneLoader)  # noqa: S506 (a SafeLoader subclass)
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
