"""The one base of every error usvs raises on purpose (bad scene, organ, world, IK, registry look-up).

Catch `UsvsError` to handle anything the package reports; anything else is a bug. The families
derive from it: `usvs.scene.SceneError` (a scene file), `usvs.imaging.organs.OrganError` (an organ
mesh), `usvs.sim.world.WorldError` (an arm model), `usvs.sim.robot.IKError` / `IKFailure` (inverse
kinematics), `RegistryError` (an unknown or duplicate extension name), `NumericalFault` (a degenerate or
non-finite value on its way to the servo or the arm).
"""

from __future__ import annotations


class UsvsError(Exception):
    """Base class of the errors usvs raises on purpose; the message is one line that says what to change."""


class NumericalFault(UsvsError, ValueError):
    """A value computed from the run's input makes the next stage meaningless (a degenerate or non-finite
    contour, a non-finite interaction matrix, error or joint target): a stop the run names (status ``error``),
    not a bug. Shape and argument errors stay plain `ValueError`s (bugs: exit 1)."""


class RegistryError(UsvsError, LookupError):
    """An extension name that is unknown, or registered twice."""
