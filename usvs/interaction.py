"""Stable import path of the public API (docs/design.md): the implementation lives in `usvs.vision.interaction`."""

from usvs.vision.interaction import (  # noqa: F401
    boundary_interaction,
    paper_interaction,
)

__all__ = ["boundary_interaction", "paper_interaction"]
