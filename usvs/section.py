"""Stable import path of the public API (docs/design.md): the implementation lives in `usvs.imaging.section`."""

from usvs.imaging.section import (  # noqa: F401
    Section,
    section,
)

__all__ = ["Section", "section"]
