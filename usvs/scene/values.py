"""Value types of scene fields: strict finite numbers, names checked against a registry, and sections
generated from a dataclass.

Numbers are strict (no strings, no booleans, no NaN/inf), positive where physical and within physically
meaningful ranges (`usvs.limits`): a size between 10 µm and 10 m (`Size`), a position within 5 m
(`Position`), a rotation component within ±360° (`Angle`). A field named
from a `usvs.registry.Registry` (``servo.features``, ``organ.type``, …) accepts every registered name,
including plugins registered at run time, and its JSON schema lists the built-in names
(`Registry.builtin_names`). A section such as ``imaging.bmode`` is generated from the dataclass that
defines it (`model_from_dataclass`), so its names, defaults, bounds and descriptions are written once.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, GetCoreSchemaHandler, GetJsonSchemaHandler, ValidationInfo
from pydantic import create_model as _create_model
from pydantic_core import CoreSchema, core_schema

from usvs import limits
from usvs.registry import Registry
from usvs.scene.errors import describe_value

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
Count = Annotated[int, Field(strict=True, ge=1)]
StrictBool = Annotated[bool, Field(strict=True)]
StrictStr = Annotated[str, Field(strict=True)]
Size = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=limits.MIN_SIZE_M, le=limits.MAX_SIZE_M)]
Coordinate = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-limits.MAX_POSITION_M,
                                    le=limits.MAX_POSITION_M)]
Angle = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-limits.MAX_ANGLE_DEG, le=limits.MAX_ANGLE_DEG)]
Vec3 = tuple[Finite, Finite, Finite]
Position = tuple[Coordinate, Coordinate, Coordinate]
Rotation = tuple[Angle, Angle, Angle]
SizeVec3 = tuple[Size, Size, Size]
Joints6 = tuple[Finite, Finite, Finite, Finite, Finite, Finite]


class SceneModel(BaseModel):
    """Base of every scene section: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class RegistryName:
    """Annotation marker: a string that must be a name registered in ``module.attribute`` (a `Registry`).

    Use as ``Annotated[str, RegistryName("usvs.vision.feature_set", "FEATURE_SETS")]``. The registry
    is imported when first needed (validation, schema), so importing `usvs.scene` stays light and the
    registries' modules may refer to `usvs.scene` for type hints. Validation accepts every registered
    name; a bad value gives ``must be one of 'a', 'b' (got 'c')``; the JSON schema is an ``enum`` of
    the built-in names.
    """

    module: str
    attribute: str

    @property
    def registry(self) -> Registry:
        """The registry (imports its module)."""
        return getattr(importlib.import_module(self.module), self.attribute)

    def validate(self, value: Any) -> str:
        """`value` if it is a registered name, else ValueError listing the registered names."""
        registry = self.registry
        if isinstance(value, str) and value in registry:
            return value
        names = ", ".join(repr(name) for name in registry.names())
        raise ValueError(f"must be one of {names} (got {describe_value(value)})")

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> CoreSchema:
        return core_schema.no_info_plain_validator_function(self.validate)

    def __get_pydantic_json_schema__(self, schema: CoreSchema, handler: GetJsonSchemaHandler) -> dict:
        return {"enum": list(self.registry.builtin_names()), "type": "string"}


def registry_name(annotation: Any, metadata: list | None = None) -> RegistryName | None:
    """The `RegistryName` marker of a field (in its FieldInfo metadata or its Annotated type), if any."""
    items = list(metadata or [])
    if typing.get_origin(annotation) is Annotated:
        items += typing.get_args(annotation)[1:]
    return next((item for item in items if isinstance(item, RegistryName)), None)


def resolve_path(value: Path | None, info: ValidationInfo) -> Path | None:
    """Make a path absolute: relative to the scene file's folder (validation context), else the cwd."""
    if value is None:
        return None
    value = value.expanduser()
    if not value.is_absolute():
        base = (info.context or {}).get("base_dir") or Path.cwd()
        value = Path(base) / value
    return Path(os.path.normpath(value))


_BOUND_KEYS = ("gt", "ge", "lt", "le")


def _strict_type(python_type: type, bounds: dict[str, float]) -> Any:
    """The strict scene value type of a dataclass field of type int, float or bool, with its bounds."""
    if python_type is bool:
        return StrictBool
    if python_type is int:
        return Annotated[int, Field(strict=True, **bounds)]
    if python_type is float:
        return Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds)]
    raise TypeError(f"no scene value type for {python_type!r}")


def model_from_dataclass(cls: type, name: str, base: type[SceneModel], doc: str) -> type[SceneModel]:
    """A scene section with the fields of the dataclass `cls`: same names and defaults, each field's
    ``metadata["description"]`` as its description and ``metadata`` gt/ge/lt/le as its bounds.

    Args:
        cls: a dataclass whose fields are int, float or bool, each with a default.
        name: the model's name (the JSON schema's ``$defs`` key); base: its base class (methods);
        doc: its docstring (the schema's description).
    """
    hints = typing.get_type_hints(cls)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        bounds = {key: f.metadata[key] for key in _BOUND_KEYS if key in f.metadata}
        fields[f.name] = (_strict_type(hints[f.name], bounds), Field(f.default, description=f.metadata["description"]))
    return _create_model(name, __base__=base, __doc__=doc, __module__=base.__module__, **fields)
