"""Stable import path of the public API (docs/design.md): the implementation lives in `usvs.vision.moments`."""

from usvs.vision.moments import (  # noqa: F401
    polygon_moments,
)

__all__ = ["polygon_moments"]
