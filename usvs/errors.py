"""The one base of every error usvs raises on purpose (bad scene, organ, world, IK, registry look-up).

Catch `UsvsError` to handle anything the package reports; anything else is a bug. The families
derive from it: `usvs.scene.SceneError` (a scene file), `usvs.imaging.organs.OrganError` (an organ
mesh), `usvs.sim.world.WorldError` (an arm model), `usvs.sim.robot.IKError` / `IKFailure` (inverse
kinematics), `RegistryError` (an unknown or duplicate extension name).
"""

from __future__ import annotations


class UsvsError(Exception):
    """Base class of the errors usvs raises on purpose; the message is one line that says what to change."""


class RegistryError(UsvsError, LookupError):
    """An extension name that is unknown, or registered twice."""
