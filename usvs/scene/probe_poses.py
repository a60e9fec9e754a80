"""Probe poses of a scene file (``desired.pose``, ``initial.pose``): oMs, the probe {s} in the organ frame {o}.

Three forms, exactly one per pose (docs/design.md frames: {s} has x lateral, y the depth, z normal to the image):

- θu: ``{position_m, rotation_deg}``, the translation and the θu rotation vector in degrees (the paper's ᵇpₒ);
- look-at: ``{look_at: {face_position_m, view_direction, image_x_direction}}``, all in {o}: y_s is the view
  direction, x_s the image x direction made orthogonal to it (`usvs.imaging.poses.look_at`);
- principal: ``{principal: {view, image_x, depth_m, offset_m, rotation_deg}}``, relative to the organ's centre of
  volume and principal axes (`usvs.imaging.poses.principal_frame`: major, middle, minor, largest spread first, each
  of the first two towards the organ's longer tail): look along ``view`` with image x along ``image_x``, the face
  ``depth_m`` before the centre, then turn about the centre by ``rotation_deg`` (θu in the probe frame: the centre
  stays imaged at (0, depth_m)) and move by ``offset_m`` in the turned probe frame
  (`usvs.imaging.poses.pose_in_principal_frame`). It needs the organ mesh: the scene resolves it when it is
  validated (`resolve_principal_poses`, which builds the mesh once per organ section and file version).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import Field, PrivateAttr, model_validator

from usvs.geometry import pose_from_rotvec
from usvs.scene.errors import FieldIssue
from usvs.scene.values import Position, Rotation, SceneModel, Size, Vec3

if TYPE_CHECKING:
    from usvs.scene.schema import Organ, Scene

AxisName = Literal["+major", "-major", "major", "+middle", "-middle", "middle", "+minor", "-minor", "minor"]
#: The forms of a probe pose, by the field that starts each (θu: position_m and rotation_deg).
FORMS = ("position_m", "look_at", "principal")


class LookAt(SceneModel):
    """oMs by where the probe face is, where it looks and where the image x axis points, all in {o}."""

    face_position_m: Position = Field(description="The centre of the probe face (origin of {s}) in {o}.")
    view_direction: Vec3 = Field(description="The depth axis y_s of the image (into the tissue), in {o}; any length.")
    image_x_direction: Vec3 = Field(
        description="The lateral axis x_s of the image, in {o}; made orthogonal to view_direction, so it need "
        "only not be parallel to it.")

    @model_validator(mode="after")
    def _defined(self) -> LookAt:
        from usvs.imaging.poses import PoseError, look_at

        try:
            look_at(self.face_position_m, self.view_direction, self.image_x_direction)
        except PoseError as err:
            field = "view_direction" if "view_direction must" in str(err) else "image_x_direction"
            raise FieldIssue(field, str(err)) from None
        return self

    def matrix(self) -> np.ndarray:
        """(4, 4) oMs."""
        from usvs.imaging.poses import look_at

        return look_at(self.face_position_m, self.view_direction, self.image_x_direction)


class PrincipalPose(SceneModel):
    """oMs relative to the organ's centre of volume and principal axes (module docstring)."""

    view: AxisName = Field("+middle", description="Principal axis the probe looks along (±major, ±middle, ±minor).")
    image_x: AxisName = Field("+major", description="Principal axis along the image x axis; not the view's.")
    depth_m: Size = Field(description="Depth of the organ's centre of volume in the image (the face is that far "
                          "before it along the view axis).")
    rotation_deg: Rotation = Field(
        (0.0, 0.0, 0.0), description="Then a θu rotation (degrees, in the probe frame) about the organ's centre: "
        "[20, 0, 0] tilts the image plane about its x axis, [0, 30, 0] turns it about the view axis; the centre "
        "stays imaged at (0, depth_m).")
    offset_m: Position = Field(
        (0.0, 0.0, 0.0), description="Then a translation in the turned probe frame: x lateral, y depth, z the image "
        "plane off the centre.")

    @model_validator(mode="after")
    def _distinct_axes(self) -> PrincipalPose:
        if self.view.lstrip("+-") == self.image_x.lstrip("+-"):
            raise FieldIssue("image_x", f"must be another principal axis than view ({self.view!r})")
        return self

    def matrix(self, centre: np.ndarray, axes: np.ndarray) -> np.ndarray:
        """(4, 4) oMs for the principal frame centre (3,) m, axes (3, 3) (`usvs.imaging.poses.principal_frame`)."""
        from usvs.imaging.poses import pose_in_principal_frame

        return pose_in_principal_frame(centre, axes, self.view, self.image_x, self.depth_m, self.offset_m,
                                       self.rotation_deg)


class ProbePose(SceneModel):
    """oMs, the probe in the organ frame, in one of three forms: θu (position_m, rotation_deg), look_at or
    principal (module docstring)."""

    position_m: Position | None = Field(
        None, description="θu form: translation (x, y, z) of {s} in {o}, each within ±5 m.")
    rotation_deg: Rotation = Field(
        (0.0, 0.0, 0.0),
        description="θu form: rotation vector (θux, θuy, θuz), axis u times angle θ, in degrees, each within ±360.")
    look_at: LookAt | None = Field(None, description="Look-at form: face position, view and image x directions.")
    principal: PrincipalPose | None = Field(
        None, description="Principal form: relative to the organ's centre of volume and principal axes.")
    _resolved: tuple | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _one_form(self) -> ProbePose:
        forms = [name for name in FORMS if getattr(self, name) is not None]
        if any(self.rotation_deg) and self.position_m is None:  # a zero rotation is every dump's default
            if forms:
                raise FieldIssue("rotation_deg", f"belongs to the θu form (position_m, rotation_deg), not to "
                                 f"{forms[0]}")
            raise FieldIssue("position_m", "required with rotation_deg (the θu form)")
        if not forms:
            raise FieldIssue("position_m", "required: give position_m (and rotation_deg), look_at or principal")
        if len(forms) > 1:
            raise FieldIssue(forms[1], f"give one form of the pose, not both {forms[0]} and {forms[1]}")
        return self

    @property
    def form(self) -> str:
        """The pose's form: position_m (θu), look_at or principal."""
        return next(name for name in FORMS if getattr(self, name) is not None)

    def matrix(self) -> np.ndarray:
        """(4, 4) oMs. A principal pose is known once its scene resolved it (`resolve_principal_poses`).

        Raises:
            ValueError: a principal pose not resolved (validated outside a scene).
        """
        if self.look_at is not None:
            return self.look_at.matrix()
        if self.principal is not None:
            if self._resolved is None:
                raise ValueError("a principal probe pose needs its organ: validate it as part of a Scene")
            return np.array(self._resolved, dtype=float)
        return pose_from_rotvec(np.asarray(self.position_m, float), np.deg2rad(np.asarray(self.rotation_deg, float)))

    def resolve(self, centre: np.ndarray, axes: np.ndarray) -> None:
        """Fix the matrix of a principal pose from the organ's principal frame (centre (3,) m, axes (3, 3))."""
        if self.principal is not None:
            self._resolved = tuple(map(tuple, self.principal.matrix(centre, axes).tolist()))


@functools.lru_cache(maxsize=8)
def _principal_frame(organ: Organ, file_version: tuple, max_faces: int, max_voxels: int) -> tuple:
    """(centre, axes) of the organ's mesh (`usvs.imaging.poses.principal_frame`); cached per organ section and
    mesh-file version (size, modification time)."""
    from usvs.imaging.organs import build_organ_mesh
    from usvs.imaging.poses import principal_frame

    centre, axes = principal_frame(build_organ_mesh(organ, max_faces, max_voxels))
    return tuple(centre.tolist()), tuple(map(tuple, axes.tolist()))


def organ_principal_frame(organ: Organ, max_faces: int, max_voxels: int) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,) m, axes (3, 3)) of a scene's organ in {o}, building its mesh once per section and file version."""
    version = ()
    if organ.file is not None:
        stat = organ.file.stat()
        version = (stat.st_size, stat.st_mtime_ns)
    centre, axes = _principal_frame(organ, version, max_faces, max_voxels)
    return np.array(centre), np.array(axes)


def resolve_principal_poses(scene: Scene) -> None:
    """Resolve the principal probe poses of a scene (desired and initial) against its organ's mesh.

    Raises:
        FieldIssue: the organ mesh cannot be built (naming the organ field), or a pose cannot be made.
    """
    from usvs.imaging.organs import OrganError
    from usvs.imaging.poses import PoseError
    from usvs.limits import BudgetError

    poses = {"desired.pose": scene.desired.pose, "initial.pose": scene.initial.pose}
    for name, pose in poses.items():
        if pose is None or pose.principal is None:
            continue
        try:
            pose.resolve(*organ_principal_frame(scene.organ, scene.limits.mesh_faces, scene.limits.voxels))
        except BudgetError as err:
            raise FieldIssue(err.field or f"limits.{err.budget}", str(err)) from None
        except OrganError as err:
            raise FieldIssue(f"organ.{err.field or 'file'}", str(err)) from None
        except PoseError as err:
            raise FieldIssue(f"{name}.principal", str(err)) from None
