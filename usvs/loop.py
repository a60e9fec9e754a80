"""Stable import path of the public API (docs/design.md): the loop lives in `usvs.sim.loop`, the summary
in `usvs.output.summary`."""

from usvs.output.summary import summary  # noqa: F401
from usvs.sim.loop import RunResult, run_loop  # noqa: F401

__all__ = ["RunResult", "run_loop", "summary"]
