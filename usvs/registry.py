"""Named extension points: feature sets, interaction models, control laws, imaging modes, organ kinds.

A `Registry` maps a name (the value a scene file gives, e.g. ``servo.interaction: paper``) to an entry
(a class or a factory). The package registers its built-in entries when their module is imported;
code outside the package registers its own with the same decorator:

.. code-block:: python

    from usvs.vision.feature_set import FEATURE_SETS, FeatureSet

    @FEATURE_SETS.register("centroid_area")
    class CentroidArea(FeatureSet):
        ...

The scene validator accepts every registered name; the committed JSON schema lists the built-in
ones only (`Registry.builtin_names`). Tests register plugins inside `Registry.scoped`, which
restores the registry on exit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Generic, TypeVar

from usvs.errors import RegistryError

T = TypeVar("T")


class Registry(Generic[T]):
    """Name → entry, in registration order.

    Args:
        kind: what the entries are, for messages ("feature set", "interaction model", …).
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, T] = {}
        self._builtin: tuple[str, ...] | None = None

    def register(self, name: str, entry: T | None = None) -> Callable[[T], T] | T:
        """Register `entry` under `name`; without `entry`, a decorator that registers what it decorates.

        Raises:
            RegistryError: the name is already taken (use `scoped` to replace an entry in a test).
        """
        if not name or not name.replace("_", "").replace("-", "").isalnum():
            raise RegistryError(f"{self.kind} name must be letters, digits, '_' or '-', got {name!r}")

        def add(item: T) -> T:
            if name in self._entries:
                raise RegistryError(f"{self.kind} {name!r} is already registered")
            self._entries[name] = item
            return item

        return add if entry is None else add(entry)

    def seal_builtins(self) -> None:
        """Mark the entries registered so far as the package's own (listed in the JSON schema)."""
        self._builtin = tuple(self._entries)

    def get(self, name: str) -> T:
        """The entry registered as `name`; raises `RegistryError` naming the registered ones."""
        try:
            return self._entries[name]
        except KeyError:
            raise RegistryError(f"unknown {self.kind} {name!r}; expected one of {', '.join(self.names())}") from None

    def names(self) -> tuple[str, ...]:
        """Every registered name, in registration order."""
        return tuple(self._entries)

    def builtin_names(self) -> tuple[str, ...]:
        """The package's own names (all names until `seal_builtins` is called)."""
        return self._builtin if self._builtin is not None else self.names()

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    @contextmanager
    def scoped(self) -> Iterator[Registry[T]]:
        """A block in which registrations (and removals) are undone on exit."""
        saved = dict(self._entries)
        try:
            yield self
        finally:
            self._entries = saved
