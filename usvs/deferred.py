"""Values computed when first read: a `Deferred` computation and the dataclass field (`DeferredField`) that takes one.

The frame path builds, every image, values that most runs never read: the section's surface normals and signed area
(`usvs.imaging.section.Section`; the paper's L̂ needs neither, only an oracle model or the recorded L̂ error reads
the normals), and the observation's normals (`usvs.imaging.sensors.Observation`). Given as a `Deferred`, such a
field is computed on its first read, by the same expression on the same arrays, so the same floats, then kept; a
field given a plain value is that value. Readers see plain attributes either way (equality, repr and
`dataclasses.replace` read them too).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class Deferred:
    """``fn(*args)``, computed when a `DeferredField` holding it is first read. fn a module-level function and args
    picklable values, so that the dataclass holding it pickles before the read too; the args must not change
    before the read (the callers pass arrays they own)."""

    __slots__ = ("fn", "args")

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self.fn, self.args = fn, args

    def __reduce__(self) -> tuple:
        return Deferred, (self.fn, *self.args)


class DeferredField:
    """A field of a (frozen) dataclass, written as ``name: type = DeferredField()``, that accepts a `Deferred` as its
    value: it is computed on the first read and kept. The field has no default (the dataclass asks the descriptor
    for one, it has none); its value lives in the instance's ``__dict__`` under ``_deferred_<name>``."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name, self.slot = name, f"_deferred_{name}"

    def __get__(self, instance: object, owner: type | None = None) -> Any:
        if instance is None:
            raise AttributeError(self.name)  # (no default value: the dataclass field is required)
        try:
            value = instance.__dict__[self.slot]
        except KeyError:
            raise AttributeError(f"{type(instance).__name__} has no value of {self.name}") from None
        if type(value) is Deferred:
            value = instance.__dict__[self.slot] = value.fn(*value.args)
        return value

    def __set__(self, instance: object, value: Any) -> None:
        instance.__dict__[self.slot] = value


def is_pending(instance: object, name: str) -> bool:
    """Whether the `DeferredField` `name` of instance still holds its `Deferred` (not computed yet)."""
    return type(instance.__dict__.get(f"_deferred_{name}")) is Deferred
