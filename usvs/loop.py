"""Stable import path of the public API (docs/design.md): the implementation lives in `usvs.sim.loop`."""

from usvs.sim.loop import (  # noqa: F401
    RunResult,
    run_loop,
    summary,
)

__all__ = ["RunResult", "run_loop", "summary"]
