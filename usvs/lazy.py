"""Module attributes imported on first use (PEP 562), so that importing a package stays cheap."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable


def lazy_attributes(module: str, table: dict[str, str], public: Iterable[str]) -> tuple[Callable, Callable]:
    """The ``__getattr__`` and ``__dir__`` of `module`: a name in `table` (name → the module defining it) is
    imported when first asked for and then kept in the module's namespace; ``dir()`` lists `public` and
    what is already there. Any other missing name is an AttributeError."""
    namespace = sys.modules[module].__dict__
    listed = tuple(public)

    def __getattr__(name: str):
        source = table.get(name)
        if source is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(source), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(listed))

    return __getattr__, __dir__
