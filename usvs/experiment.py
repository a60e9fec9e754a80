"""Stable import path of the public API (docs/design.md): the implementation lives in `usvs.sim.experiment`."""

from usvs.sim.experiment import (  # noqa: F401
    Experiment,
    build_experiment,
)

__all__ = ["Experiment", "build_experiment"]
