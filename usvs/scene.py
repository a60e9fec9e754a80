"""Scene files: one YAML file describes one whole experiment, validated into a frozen `Scene`.

A scene gives the organ (shape, size, pose in the world, optional periodic motion), the probe's
field of view and calibration error, the start and goal poses of the probe, the control law and
its model errors (the paper's estimated semi-axes and organ pose, eq 27), the loop rates, the
convergence test, the imaging mode (geometric section or simulated B-mode), the robot and what to
record. Everything is SI (m, rad, s, Hz) except angles in poses, given in degrees for readability
(`rotation_deg`, a θu rotation vector like the paper's ᵇpₒ). `docs/scenes.md` is the reference.

Frames (DESIGN.md): world {w} = robot base {b}, flange {e}, probe {s}, organ {o}. Probe poses are
oMs (the probe in the organ frame); the organ pose is wMo.

`load_scene(path)` is the only entry point that reads files. Every problem (missing or empty file,
bad YAML, unknown key, wrong type, NaN/inf, non-positive size, inconsistent rates, missing mesh
file, …) raises `SceneError`, whose text is one line naming the file and the dotted field:
``scenes/foo.yaml: servo.gain: must be > 0 (got -1.0)``.

Regenerate the JSON schema and the field table of docs/scenes.md with
``python -m usvs.scene --write-docs`` (or print the schema: ``python -m usvs.scene --schema``).
"""

from __future__ import annotations

import argparse
import copy
import difflib
import json
import math
import os
import re
import sys
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from usvs.geometry import pose_from_rotvec
from usvs.resources import DEFAULT_ARM_PATH, DEFAULT_SCENE_PATH

REPO_ROOT = Path(__file__).resolve().parent.parent  # a checkout: docs/ lives here
DEFAULT_SCENE = DEFAULT_SCENE_PATH
DEFAULT_ROBOT_MODEL = DEFAULT_ARM_PATH
MESH_SUFFIXES = (".stl", ".obj", ".ply")
MAX_PHYSICS_DT_S = 0.005
_RATE_TOLERANCE = 1e-9

__all__ = [
    "parse_yaml_value",
    "AdaptiveGain",
    "BMode",
    "Convergence",
    "Desired",
    "EstimateModel",
    "Imaging",
    "Initial",
    "Motion",
    "Organ",
    "Pose",
    "PoseNoise",
    "Probe",
    "Rates",
    "Record",
    "Robot",
    "Scene",
    "SceneError",
    "Servo",
    "default_scene_path",
    "load_scene",
    "scene_json_schema",
    "scene_reference_table",
]


class SceneError(ValueError):
    """A scene file is unusable. ``str(error)`` is exactly one line: ``<file>: <field>: <reason>``.

    Attributes:
        path: the scene file as the caller gave it.
        field: dotted field name (``servo.gain``, ``organ.semi_axes_m[1]``), or None for problems
            with the file itself (missing, empty, not YAML, not a mapping).
        reason: the reason alone.
    """

    def __init__(self, path: str | os.PathLike, reason: str, field: str | None = None) -> None:
        self.path = str(path)
        self.field = field
        self.reason = reason
        where = f"{self.path}: {field}: " if field else f"{self.path}: "
        super().__init__(where + reason)

    def __reduce__(self):  # picklable (dask) despite the custom signature
        return (type(self), (self.path, self.reason, self.field))


class _FieldIssue(ValueError):
    """Raised by cross-field validators: names the offending field relative to the validated model."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(message)


# ---------------------------------------------------------------------------------------------
# Value types: strict finite numbers (no strings, no booleans, no NaN/inf), positive where physical.

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
Count = Annotated[int, Field(strict=True, ge=1)]
ImagePixels = Annotated[int, Field(strict=True, ge=8)]
StrictBool = Annotated[bool, Field(strict=True)]
Vec3 = tuple[Finite, Finite, Finite]
PositiveVec3 = tuple[Positive, Positive, Positive]
Joints6 = tuple[Finite, Finite, Finite, Finite, Finite, Finite]

OrganType = Literal["ellipsoid", "egg", "heart", "mesh"]
InteractionModel = Literal["paper", "boundary", "estimated"]
EstimateAt = Literal["current", "desired", "mean"]
InverseKind = Literal["pinv", "damped"]
ImagingMode = Literal["geometric", "bmode"]

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


def _num(x: float) -> str:
    return f"{x:.6g}"


def _is_integer_ratio(a: float, b: float) -> bool:
    ratio = a / b
    return abs(ratio - round(ratio)) <= _RATE_TOLERANCE * max(1.0, ratio)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _resolve_path(value: Path | None, info: ValidationInfo) -> Path | None:
    """Make a path absolute: relative to the scene file's folder (validation context), else the cwd."""
    if value is None:
        return None
    value = value.expanduser()
    if not value.is_absolute():
        base = (info.context or {}).get("base_dir") or Path.cwd()
        value = Path(base) / value
    return Path(os.path.normpath(value))


# ---------------------------------------------------------------------------------------------
# Sections of the scene file.


class Pose(_Model):
    """A rigid pose aMb: position in metres and θu rotation vector in degrees (the paper's ᵇpₒ)."""

    position_m: Vec3 = Field(description="Translation (x, y, z) of frame b in frame a.")
    rotation_deg: Vec3 = Field(
        (0.0, 0.0, 0.0), description="θu rotation vector (θux, θuy, θuz): axis u times angle θ, in degrees."
    )

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous pose aMb."""
        return pose_from_rotvec(np.asarray(self.position_m, float), np.deg2rad(np.asarray(self.rotation_deg, float)))


_ZERO_POSE = Pose(position_m=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0))


class Motion(_Model):
    """Periodic organ motion: wto(t) = wto + amplitude_m · sin(2π·frequency_hz·t + phase_rad), in {w}."""

    amplitude_m: Vec3 = Field(description="Amplitude of the translation along the world x, y, z axes.")
    frequency_hz: Positive = Field(0.25, description="Frequency of the motion (0.25 Hz: 15 breaths a minute).")
    phase_rad: Finite = Field(0.0, description="Phase at t = 0.")

    def offset(self, t: float) -> np.ndarray:
        """(3,) translation of the organ at time t (s), in metres in {w}."""
        return np.asarray(self.amplitude_m, float) * math.sin(2.0 * math.pi * self.frequency_hz * t + self.phase_rad)


class Organ(_Model):
    """The imaged object: its shape, size and pose wMo in the world (= robot base)."""

    type: OrganType = Field(
        description="Shape: ellipsoid (exact quadric, meshed), egg (ellipsoid with one end swollen), "
        "heart (a generated heart-like mesh), mesh (your own STL/OBJ/PLY file)."
    )
    semi_axes_m: PositiveVec3 | None = Field(
        None,
        description="Semi-axes (a1, a2, a3) along the organ x, y, z axes (egg: half extents). Required for "
        "ellipsoid and egg; must be null for heart and mesh, whose size comes from their mesh.",
    )
    file: Path | None = Field(
        None,
        description="Mesh file (STL/OBJ/PLY) for type mesh, relative to the scene file; must exist. "
        "Null for the other types.",
    )
    scale: Positive = Field(1.0, description="Factor on the mesh vertices (0.001 for a mesh in mm); type mesh only.")
    resolution_m: Positive | None = Field(
        None,
        description="Target edge length of the generated surface mesh (ellipsoid, egg); null = the mesh "
        "builder's default. Coarse meshes make tests fast. Must be null for heart and mesh (fixed files).",
    )
    pose: Pose = Field(description="wMo: the organ frame in the world (= robot base) frame.")
    motion: Motion | None = Field(None, description="Optional periodic translation of the organ; null = static.")

    _resolve_file = field_validator("file", mode="after")(_resolve_path)

    @model_validator(mode="after")
    def _check_shape(self) -> Organ:
        kind = self.type
        if kind in ("ellipsoid", "egg"):
            if self.semi_axes_m is None:
                raise _FieldIssue("semi_axes_m", f"required for type {kind!r} (three positive lengths in m)")
        elif self.semi_axes_m is not None:
            raise _FieldIssue("semi_axes_m", f"must be null for type {kind!r} (its size comes from its mesh)")
        if kind == "mesh":
            if self.file is None:
                raise _FieldIssue("file", "required for type 'mesh' (an STL, OBJ or PLY file)")
            if self.file.suffix.lower() not in MESH_SUFFIXES:
                raise _FieldIssue("file", f"must be an .stl, .obj or .ply file (got {self.file.name!r})")
            if not self.file.is_file():
                raise _FieldIssue("file", f"mesh file not found: {self.file}")
        elif self.file is not None:
            raise _FieldIssue("file", f"only for type 'mesh' (got a file for type {kind!r})")
        if kind in ("heart", "mesh") and self.resolution_m is not None:
            raise _FieldIssue("resolution_m", f"must be null for type {kind!r} (its mesh file defines the mesh)")
        if kind != "mesh" and self.scale != 1.0:
            raise _FieldIssue("scale", f"only for type 'mesh' (must be 1.0 for type {kind!r})")
        return self

    def pose_at(self, t: float) -> np.ndarray:
        """(4, 4) wMo at time t (s): the pose plus the periodic motion, if any."""
        wMo = self.pose.matrix()
        if self.motion is not None:
            wMo[:3, 3] += self.motion.offset(t)
        return wMo


class Probe(_Model):
    """The 2D probe: geometric field of view and the calibration error of eMs."""

    image_width_m: Positive = Field(0.12, description="Field of view width: x ∈ [−w/2, w/2] in {s} (geometric mode).")
    image_depth_m: Positive = Field(0.12, description="Field of view depth: y ∈ [0, depth] in {s} (geometric mode).")
    calibration_error: Pose = Field(
        _ZERO_POSE,
        description="Error on the probe calibration eMs used by the pose estimator (eq 27): "
        "eMs_est = eMs · calibration_error.",
    )


class Initial(_Model):
    """Start of the run: exactly one of a probe pose (solved by IK) or joint angles."""

    pose: Pose | None = Field(None, description="oMs at start: the probe in the organ frame, reached by IK.")
    joints_rad: Joints6 | None = Field(None, description="Or the 6 joint angles of the arm at start.")

    @model_validator(mode="after")
    def _exactly_one(self) -> Initial:
        if self.pose is None and self.joints_rad is None:
            raise _FieldIssue("pose", "give exactly one of initial.pose or initial.joints_rad (got neither)")
        if self.pose is not None and self.joints_rad is not None:
            raise _FieldIssue("joints_rad", "give exactly one of initial.pose or initial.joints_rad (got both)")
        return self


class Desired(_Model):
    """The goal: the probe pose where the desired image s* is "learned" (the paper's teaching step)."""

    pose: Pose = Field(description="oMs where s* is taken: the probe in the organ frame.")


class AdaptiveGain(_Model):
    """λ(x) = (λ0 − λ∞)·exp(−λ'0·x/(λ0 − λ∞)) + λ∞ of the scaled error norm x (ViSP; usvs.vision.servo)."""

    at_zero: Positive = Field(description="λ0 = λ(0), the gain near convergence (1/s).")
    at_infinity: Positive = Field(description="λ∞, the gain far from convergence (1/s).")
    slope_at_zero: NonNegative = Field(description="λ'0 = −dλ/dx at x = 0 (1/s per unit of scaled error norm).")


class PoseNoise(_Model):
    """Standard deviations of the Gaussian noise added to the pose estimate sMo at every frame."""

    position_m: NonNegative = Field(0.0, description="Std of the noise on each translation component.")
    rotation_deg: NonNegative = Field(0.0, description="Std of the noise on each θu component.")


class EstimateModel(_Model):
    """The paper's modelling errors: the estimates the paper's L̂ is computed with (eqs 20–27)."""

    semi_axes_m: PositiveVec3 | None = Field(
        None,
        description="Estimated ellipsoid semi-axes (a1, a2, a3). Null = the true ones (ellipsoid only); "
        "required for egg, heart and mesh when servo.interaction is paper.",
    )
    organ_pose: Pose | None = Field(None, description="Absolute estimate of bMo; null = the true pose.")
    organ_pose_error: Pose | None = Field(
        None, description="Or a relative error: bMo_est = bMo_true · organ_pose_error. Not with organ_pose."
    )
    pose_noise: PoseNoise = Field(PoseNoise(), description="Per-frame Gaussian noise on the pose estimate.")

    @model_validator(mode="after")
    def _one_pose_estimate(self) -> EstimateModel:
        if self.organ_pose is not None and self.organ_pose_error is not None:
            raise _FieldIssue("organ_pose_error", "give organ_pose or organ_pose_error, not both")
        return self


class Servo(_Model):
    """The control law v = −λ·L̂⁺·(s − s*) (eq 28) and its interaction-matrix model."""

    gain: Positive = Field(1.5, description="λ (1/s), used when adaptive_gain is null.")
    adaptive_gain: AdaptiveGain | None = Field(None, description="λ(‖e‖) instead of a constant gain.")
    interaction: InteractionModel = Field(
        "paper",
        description="L̂ model: paper (eqs 7, 20–23, ellipsoid model), boundary (contour integral with the true "
        "surface normals: the exact L) or estimated (contour integral with normals estimated online from the "
        "images and the probe's motion: no shape model, no organ pose).",
    )
    estimate_at: EstimateAt = Field("current", description="Where L̂ is evaluated: current, desired or mean.")
    inverse: InverseKind = Field("damped", description="L̂⁺: pinv (eq 29) or damped least squares.")
    damping: NonNegative = Field(
        1.0e-9,
        description="Damped least squares μ relative to σ_max² of the row-scaled L̂/SCALE: σ/(σ² + damping·σ_max²); "
        "acts only where the condition number exceeds about 1/sqrt(damping).",
    )
    max_linear_speed_m_s: Positive = Field(0.05, description="Saturation of ‖(vx, vy, vz)‖ (clinical 5 cm/s).")
    max_angular_speed_rad_s: Positive = Field(0.5, description="Saturation of ‖(ωx, ωy, ωz)‖.")
    model: EstimateModel = Field(EstimateModel(), description="Estimates used by the paper's L̂.")
    sixth_feature: StrictBool = Field(
        False,
        description="Add the principal-axes skew χ of the section (usvs.vision.features6) to the five features: with "
        "six features the probe pose is locally unique on a non-symmetric organ. Needs servo.interaction "
        "boundary or estimated.",
    )
    motion_compensation: StrictBool = Field(
        False,
        description="Add the estimated feature drift of a moving organ to the law: v = −L̂⁺(λe + ∂e/∂t^), with "
        "∂e/∂t^ the low-pass filtered part of ṡ not explained by the probe's own measured motion.",
    )


class Rates(_Model):
    """Loop rates: image (servo) ≤ control (IK) ≤ physics, with integer ratios."""

    image_hz: Positive = Field(25.0, description="Image and servo rate (25 Hz in the paper).")
    control_hz: Positive = Field(250.0, description="IK rate; the twist is held between images.")
    physics_dt_s: Positive = Field(0.002, description=f"MuJoCo time step, ≤ {MAX_PHYSICS_DT_S} s.")

    @model_validator(mode="after")
    def _consistent(self) -> Rates:
        if self.physics_dt_s > MAX_PHYSICS_DT_S:
            raise _FieldIssue("physics_dt_s", f"must be <= {MAX_PHYSICS_DT_S} (got {self.physics_dt_s!r})")
        if self.control_hz < self.image_hz:
            raise _FieldIssue(
                "control_hz", f"must be >= rates.image_hz = {_num(self.image_hz)} (got {self.control_hz!r})"
            )
        physics_hz = 1.0 / self.physics_dt_s
        if self.control_hz > physics_hz * (1 + _RATE_TOLERANCE):
            raise _FieldIssue(
                "physics_dt_s",
                f"must be <= 1/rates.control_hz = {_num(1.0 / self.control_hz)} (got {self.physics_dt_s!r})",
            )
        if not _is_integer_ratio(physics_hz, self.control_hz):
            raise _FieldIssue(
                "physics_dt_s",
                f"1/physics_dt_s = {_num(physics_hz)} Hz must be an integer multiple of rates.control_hz = "
                f"{_num(self.control_hz)} Hz",
            )
        if not _is_integer_ratio(self.control_hz, self.image_hz):
            raise _FieldIssue(
                "control_hz",
                f"must be an integer multiple of rates.image_hz = {_num(self.image_hz)} "
                f"(ratio {_num(self.control_hz / self.image_hz)})",
            )
        return self

    @property
    def physics_steps_per_control(self) -> int:
        """Number of MuJoCo steps per IK step."""
        return round(1.0 / (self.physics_dt_s * self.control_hz))

    @property
    def controls_per_image(self) -> int:
        """Number of IK steps per image frame."""
        return round(self.control_hz / self.image_hz)


class Convergence(_Model):
    """When the servo counts as converged."""

    tolerance: Positive = Field(
        0.01, description="Scaled error norm ‖(s − s*)/SCALE‖ (DESIGN.md: 1 mm, 1 mm, 1°, 1 mm, 10 mm²)."
    )
    frames: Count = Field(5, description="Consecutive image frames below the tolerance.")


class BMode(_Model):
    """The simulated B-mode image (the fields of `usvs.imaging.bmode.BmodeParams`, same names and defaults).

    The image defines its own field of view, width_px·pixel_size_m by depth_px·pixel_size_m, which
    replaces probe.image_width_m/image_depth_m in bmode mode (`Scene.field_of_view_m`).
    """

    width_px: ImagePixels = Field(180, description="Image width W (lateral, x) in pixels, ≥ 8.")
    depth_px: ImagePixels = Field(210, description="Image depth H (axial, y) in pixels, ≥ 8.")
    pixel_size_m: Positive = Field(0.0002, description="Square pixel side (0.2 mm in the paper).")
    frequency_mhz: Positive = Field(7.5, description="Centre frequency (carrier phase and attenuation).")
    sound_speed_m_s: Positive = Field(1540.0, description="Speed of sound.")
    psf_lateral_m: Positive = Field(0.0003, description="σ of the Gaussian pulse–echo PSF, lateral (x).")
    psf_axial_m: Positive = Field(0.00015, description="σ of the PSF, axial (y).")
    psf_elevation_m: Positive = Field(0.0005, description="σ of the PSF, elevation (z): the slice thickness.")
    attenuation_db_cm_mhz: NonNegative = Field(0.5, description="Tissue attenuation, one way.")
    tgc: StrictBool = Field(True, description="Time-gain compensation of the mean tissue loss.")
    gain_db: Finite = Field(0.0, description="Overall receive gain.")
    dynamic_range_db: Positive = Field(50.0, description="Displayed dynamic range of the log compression.")
    boundary_echo: NonNegative = Field(
        3.0, description="Specular echo amplitude of the organ wall at normal incidence, relative to the speckle rms."
    )
    specular_exponent: NonNegative = Field(2.0, description="The wall echo goes as |n_y|^specular_exponent.")
    noise_std: NonNegative = Field(0.02, description="Electronic noise rms relative to the speckle rms (before TGC).")
    shadowing: StrictBool = Field(False, description="Attenuate everything behind the wall echoes.")
    shadow_strength: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, lt=1)] = Field(
        0.5, description="Fraction of the intensity lost at one normal-incidence wall crossing, in [0, 1)."
    )

    @property
    def width_m(self) -> float:
        """Image width in metres."""
        return self.width_px * self.pixel_size_m

    @property
    def depth_m(self) -> float:
        """Image depth in metres."""
        return self.depth_px * self.pixel_size_m


class Imaging(_Model):
    """How the section contour is obtained."""

    mode: ImagingMode = Field(
        "geometric", description="geometric (exact mesh section) or bmode (simulated image + contour extraction)."
    )
    contour_noise_m: NonNegative = Field(0.0, description="Std of Gaussian noise on each contour point.")
    bmode: BMode = Field(BMode(), description="B-mode image parameters (used in bmode mode).")


class Robot(_Model):
    """The arm and its differential IK."""

    model: Path | None = Field(
        None, description="MJCF file, relative to the scene file; null = models/arm.xml of the repository."
    )
    joint_velocity_limit_rad_s: Positive = Field(1.5, description="Joint speed limit in the IK.")
    posture_cost: NonNegative = Field(0.001, description="Weight of the posture task (keeps the arm near home).")

    _resolve_model = field_validator("model", mode="after")(_resolve_path)

    @model_validator(mode="after")
    def _model_exists(self) -> Robot:
        if self.model is not None and not self.model.is_file():
            raise _FieldIssue("model", f"MJCF file not found: {self.model}")
        return self

    @property
    def mjcf_path(self) -> Path:
        """The MJCF file to load: `model`, or the repository's models/arm.xml."""
        return self.model if self.model is not None else DEFAULT_ROBOT_MODEL


class Record(_Model):
    """Outputs of a run."""

    enabled: StrictBool = Field(True, description="Write the Rerun recording (recording.rrd).")
    figure: StrictBool = Field(True, description="Write the paper's four-panel figure (figure.png).")


class Scene(_Model):
    """One whole experiment (a validated scene file). Immutable; paths are absolute."""

    name: str = Field(
        "scene",
        description="Run name, used for the output folder runs/<name>/; default: the scene file's stem. "
        "Letters, digits, '_', '.', '-'.",
        json_schema_extra=lambda schema: (schema.pop("default", None), schema.update(pattern=_NAME_RE.pattern)),
    )
    description: str = Field("", description="Free text.")
    seed: Annotated[int, Field(strict=True, ge=0)] = Field(0, description="Seed of every random draw of the run.")
    duration_s: Positive = Field(30.0, description="Simulated duration (the run may stop earlier when converged).")
    organ: Organ = Field(description="The imaged object.")
    probe: Probe = Field(Probe(), description="The 2D ultrasound probe.")
    initial: Initial = Field(description="Where the probe starts.")
    desired: Desired = Field(description="Where the desired image is taken.")
    servo: Servo = Field(Servo(), description="The control law.")
    rates: Rates = Field(Rates(), description="Loop rates.")
    convergence: Convergence = Field(Convergence(), description="Convergence test.")
    imaging: Imaging = Field(Imaging(), description="How the contour is obtained.")
    robot: Robot = Field(Robot(), description="The arm.")
    record: Record = Field(Record(), description="Outputs.")

    @model_validator(mode="before")
    @classmethod
    def _default_name(cls, data: Any, info: ValidationInfo) -> Any:
        if isinstance(data, dict) and "name" not in data:
            stem = (info.context or {}).get("stem")
            if stem:
                data = {"name": re.sub(r"[^A-Za-z0-9_.\-]", "_", stem).lstrip("_.-") or "scene", **data}
        return data

    @field_validator("name", mode="after")
    @classmethod
    def _check_name(cls, value: str) -> str:
        if not _NAME_RE.match(value):
            raise ValueError(f"may contain only letters, digits, '_', '.' and '-' (got {value!r})")
        return value

    @model_validator(mode="after")
    def _cross_checks(self) -> Scene:
        paper = self.servo.interaction == "paper"
        if paper and self.organ.type != "ellipsoid" and self.servo.model.semi_axes_m is None:
            raise _FieldIssue(
                "servo.model.semi_axes_m",
                f"required when servo.interaction is 'paper' and organ.type is {self.organ.type!r} "
                "(the paper's L̂ needs an ellipsoid approximation)",
            )
        if self.servo.sixth_feature and self.servo.interaction == "paper":
            raise _FieldIssue(
                "servo.sixth_feature",
                "needs servo.interaction 'boundary' or 'estimated' (the paper's model has no row for it)",
            )
        if self.servo.interaction == "estimated" and self.servo.estimate_at != "current":
            raise _FieldIssue(
                "servo.estimate_at",
                "must be 'current' with servo.interaction 'estimated' (the normals of the desired section are "
                "only learnt once the probe is there)",
            )
        if self.duration_s * self.rates.image_hz < 1.0:
            raise _FieldIssue(
                "duration_s", f"must cover at least one image frame (>= {_num(1.0 / self.rates.image_hz)} s)"
            )
        return self

    @property
    def field_of_view_m(self) -> tuple[float, float]:
        """(width, depth) of the image in metres: the probe's in geometric mode, the B-mode image's in bmode."""
        if self.imaging.mode == "bmode":
            return (self.imaging.bmode.width_m, self.imaging.bmode.depth_m)
        return (self.probe.image_width_m, self.probe.image_depth_m)

    @property
    def estimated_semi_axes_m(self) -> tuple[float, float, float] | None:
        """Semi-axes the paper's L̂ uses: servo.model.semi_axes_m, else the true ones of an ellipsoid, else None."""
        if self.servo.model.semi_axes_m is not None:
            return self.servo.model.semi_axes_m
        return self.organ.semi_axes_m if self.organ.type == "ellipsoid" else None

    def estimated_organ_pose(self) -> np.ndarray:
        """(4, 4) bMo_est, the constant organ pose estimate of eq 27 (without the per-frame noise)."""
        model = self.servo.model
        if model.organ_pose is not None:
            return model.organ_pose.matrix()
        bMo = self.organ.pose.matrix()
        return bMo @ model.organ_pose_error.matrix() if model.organ_pose_error is not None else bMo


# ---------------------------------------------------------------------------------------------
# Loading.


class _SceneLoader(yaml.SafeLoader):
    """Safe YAML loader that also reads 1e-6 as a float (YAML 1.1 wants 1.0e-6) and refuses duplicate keys."""


_SceneLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_SceneLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+|[-+]?\.[0-9][0-9_]*[eE][-+]?[0-9]+)$"),
    list("-+0123456789."),
)


def _construct_mapping_unique(loader: _SceneLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=True)
        try:
            duplicate = key in seen
            seen.add(key)
        except TypeError:  # unhashable key: let the base constructor report it
            continue
        if duplicate:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
    loader.flatten_mapping(node)
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_SceneLoader.add_constructor("tag:yaml.org,2002:map", _construct_mapping_unique)


def parse_yaml_value(text: str) -> Any:
    """A value written as in a scene file (e.g. for `--set FIELD=VALUE`): YAML with the scene loader's rules."""
    return yaml.load(text, Loader=_SceneLoader)  # noqa: S506 (a SafeLoader subclass)


def default_scene_path() -> Path:
    """The scene `python -m usvs.run` uses without argument: scenes/ellipsoid_exact.yaml of the repository."""
    return DEFAULT_SCENE


def load_scene(path: str | os.PathLike, overrides: Mapping[str, Any] | None = None) -> Scene:
    """Read and validate a scene file.

    Args:
        path: the YAML file. Relative paths inside it are relative to its folder.
        overrides: optional values replacing those of the file before validation, by dotted key,
            e.g. ``{"duration_s": 5.0, "record.enabled": False}`` (for command-line options).

    Returns:
        The frozen `Scene`; ``name`` defaults to the file stem; paths are absolute.

    Raises:
        SceneError: one line ``<path>: <field>: <reason>`` for any problem with the file or its content.
    """
    shown = str(path)
    file = Path(path).expanduser()
    data = _read_yaml(file, shown)
    if overrides:
        data = _apply_overrides(data, overrides, shown)
    context = {"base_dir": file.resolve().parent, "stem": file.stem}
    try:
        return Scene.model_validate(data, context=context)
    except ValidationError as exc:
        # a misspelt key also makes the real one "missing": report the unknown key first
        errors = sorted(exc.errors(include_url=False), key=lambda e: e["type"] != "extra_forbidden")
        field, reason = _describe_error(errors[0])
        if len(errors) > 1:
            reason += f" [+{len(errors) - 1} more]"
        raise SceneError(shown, reason, field) from None


def _read_yaml(file: Path, shown: str) -> dict:
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(shown, "scene file not found") from None
    except IsADirectoryError:
        raise SceneError(shown, "is a directory, not a scene file") from None
    except UnicodeDecodeError:
        raise SceneError(shown, "cannot read: not UTF-8 text") from None
    except OSError as exc:
        raise SceneError(shown, f"cannot read: {exc.strerror or exc}") from None
    if not text.strip():
        raise SceneError(shown, "empty scene file")
    try:
        data = yaml.load(text, Loader=_SceneLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = " ".join(str(exc.problem or exc.context or "syntax error").split())
        raise SceneError(shown, f"not valid YAML{where}: {problem}") from None
    except yaml.YAMLError as exc:
        raise SceneError(shown, f"not valid YAML: {' '.join(str(exc).split())}") from None
    if data is None:
        raise SceneError(shown, "empty scene file (no keys)")
    if not isinstance(data, dict):
        raise SceneError(shown, f"must be a mapping of keys at the top level (got {_describe_value(data)})")
    return data


def _apply_overrides(data: dict, overrides: Mapping[str, Any], shown: str) -> dict:
    data = copy.deepcopy(data)
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        node = data
        for i, part in enumerate(parents):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise SceneError(shown, f"cannot override {dotted!r}: not a mapping", ".".join(parents[: i + 1]))
            node = child
        node[leaf] = value
    return data


# ---------------------------------------------------------------------------------------------
# Turning pydantic errors into one short line.


def _describe_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list | tuple):
        return f"a list of {len(value)} item{'s' if len(value) != 1 else ''}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _unwrap(annotation: Any) -> tuple[Any, bool]:
    """(inner annotation without Annotated/Optional, whether None is allowed)."""
    nullable = False
    while True:
        origin = typing.get_origin(annotation)
        if origin is Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            nullable = nullable or len(args) < len(typing.get_args(annotation))
            annotation = args[0] if len(args) == 1 else annotation
            if len(args) != 1:
                return annotation, nullable
        else:
            return annotation, nullable


def _is_model(annotation: Any) -> bool:
    return isinstance(annotation, type) and issubclass(annotation, BaseModel)


def _annotation_at(loc: tuple) -> tuple[Any, bool] | None:
    """The (unwrapped annotation, nullable) of the field at a pydantic error location, if known."""
    annotation: Any = Scene
    nullable = False
    for part in loc:
        if _is_model(annotation) and isinstance(part, str) and part in annotation.model_fields:
            annotation, nullable = _unwrap(annotation.model_fields[part].annotation)
        elif typing.get_origin(annotation) is tuple and isinstance(part, int):
            args = typing.get_args(annotation)
            if part >= len(args):
                return None
            annotation, nullable = _unwrap(args[part])
        else:
            return None
    return annotation, nullable


def _dotted(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _kind(annotation: Any) -> str:
    """Human name of a value type, for 'must be …' messages."""
    if typing.get_origin(annotation) is tuple:
        args = typing.get_args(annotation)
        return f"a list of {len(args)} {_kind(_unwrap(args[0])[0]).removeprefix('a ').removeprefix('an ')}s"
    if _is_model(annotation):
        return "a mapping"
    if typing.get_origin(annotation) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(annotation))
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string", Path: "a file path"}.get(
        annotation, "a valid value"
    )


_TYPE_ERRORS = {
    "float_type", "float_parsing", "int_type", "int_parsing", "int_from_float", "bool_type", "bool_parsing",
    "string_type", "path_type", "model_type", "model_attributes_type", "dict_type", "tuple_type", "list_type",
    "literal_error", "is_instance_of",
}  # fmt: skip
_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"), "less_than": ("<", "lt"),
           "less_than_equal": ("<=", "le")}  # fmt: skip


def _describe_error(err: Mapping[str, Any]) -> tuple[str, str]:
    """(dotted field, reason) of one pydantic error dict."""
    kind, loc, value, ctx = err["type"], tuple(err["loc"]), err.get("input"), err.get("ctx") or {}
    found = _annotation_at(loc)
    annotation, nullable = found if found is not None else (None, False)

    if kind == "extra_forbidden":
        key = loc[-1]
        parent = _annotation_at(loc[:-1])
        allowed = list(parent[0].model_fields) if parent is not None and _is_model(parent[0]) else []
        close = difflib.get_close_matches(str(key), allowed, n=1)
        hint = f"did you mean {close[0]!r}?" if close else "allowed: " + ", ".join(allowed)
        return _dotted(loc), f"unknown key {str(key)!r} ({hint})"
    if kind == "invalid_key":
        return _dotted(loc[:-1]) or "(top level)", f"keys must be strings (got {_describe_value(loc[-1])})"
    if kind in ("too_short", "too_long") or (kind == "missing" and loc and isinstance(loc[-1], int)):
        tuple_loc = loc[:-1] if kind == "missing" else loc  # a missing item of a fixed-length list
        tuple_ann = _annotation_at(tuple_loc)
        want = _kind(tuple_ann[0]) if tuple_ann is not None else "a list of the right length"
        return _dotted(tuple_loc), f"must be {want} (got {_describe_value(value)})"
    if kind == "missing":
        return _dotted(loc), "required key missing"
    if kind == "value_error":
        exc = ctx.get("error")
        if isinstance(exc, _FieldIssue):
            field = exc.field if not loc else _dotted(loc) + "." + exc.field
            return field, str(exc)
        return _dotted(loc) or "(top level)", str(exc) if exc is not None else err["msg"]
    if kind == "finite_number":
        return _dotted(loc), f"must be a finite number (got {_describe_value(value)})"
    if kind in _BOUNDS:
        symbol, key = _BOUNDS[kind]
        return _dotted(loc), f"must be {symbol} {_num(float(ctx[key]))} (got {_describe_value(value)})"
    if kind in _TYPE_ERRORS:
        want = _kind(annotation) if annotation is not None else err["msg"].removeprefix("Input should be ")
        if kind == "literal_error" and annotation is None:
            want = "one of " + str(ctx.get("expected", "the allowed values"))
        return _dotted(loc), f"must be {want}{' or null' if nullable else ''} (got {_describe_value(value)})"
    message = err["msg"]
    return _dotted(loc) or "(top level)", message[:1].lower() + message[1:]


# ---------------------------------------------------------------------------------------------
# Schema and reference table (docs/scene.schema.json, docs/scenes.md).


def scene_json_schema() -> dict:
    """JSON schema of scene files (draft 2020-12), for editor completion and validation."""
    schema = Scene.model_json_schema(mode="validation")
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "usvs scene",
        **{k: v for k, v in schema.items() if k != "title"},
    }


_UNITS = {
    "_db_cm_mhz": "dB/(cm·MHz)",
    "_rad_s": "rad/s",
    "_m_s": "m/s",
    "_mhz": "MHz",
    "_rad": "rad",
    "_deg": "deg",
    "_hz": "Hz",
    "_db": "dB",
    "_px": "px",
    "_s": "s",
    "_m": "m",
}
_UNITS_BY_FIELD = {"gain": "1/s", "at_zero": "1/s", "at_infinity": "1/s"}


def _unit(name: str) -> str:
    if name in _UNITS_BY_FIELD:
        return _UNITS_BY_FIELD[name]
    for suffix, unit in _UNITS.items():
        if name.endswith(suffix):
            return unit
    return ""


def _constraints(annotation: Any) -> list:
    """Constraint objects (annotated_types.Gt, …) attached to an annotation or its Optional/tuple member."""
    if typing.get_origin(annotation) is Annotated:
        return list(typing.get_args(annotation)[1:])
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return [c for arg in typing.get_args(annotation) for c in _constraints(arg)]
    return []


def _constraint_text(items: list) -> str:
    parts = []
    stack = list(items)
    while stack:
        item = stack.pop(0)
        if isinstance(item, FieldInfo):
            stack.extend(item.metadata)
            continue
        for attr, symbol in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
            bound = getattr(item, attr, None)
            if bound is not None:
                parts.append(f"{symbol} {_num(bound)}")
    return " " + " ".join(parts) if parts else ""


def _type_text(annotation: Any, metadata: list | None = None) -> str:
    inner, nullable = _unwrap(annotation)
    constraint = _constraint_text((metadata or []) + _constraints(annotation))
    if typing.get_origin(inner) is tuple:
        args = typing.get_args(inner)
        text = f"[{_type_text(args[0])} ×{len(args)}]"
    elif typing.get_origin(inner) is Literal:
        text = " \\| ".join(f"`{a}`" for a in typing.get_args(inner))
    elif _is_model(inner):
        text = "Pose" if inner is Pose else "mapping"
    else:
        text = {float: "number", int: "integer", bool: "bool", str: "string", Path: "path"}.get(inner, str(inner))
    text += constraint
    return text + " or null" if nullable else text


def _default_text(info: FieldInfo, dotted: str) -> str:
    if dotted == "name":
        return "file stem"
    if info.default is PydanticUndefined:
        return "required"
    value = info.default
    if value is None:
        return "null"
    if isinstance(value, Pose):
        return "zero pose" if value == _ZERO_POSE else "pose"
    if isinstance(value, BaseModel):
        return "see below"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float | int):
        return _num(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_num(v) for v in value) + "]"
    return f'"{value}"'


def _field_rows(model: type[BaseModel], prefix: str = "") -> list[tuple[str, str, str, str, str]]:
    rows = []
    for name, info in model.model_fields.items():
        dotted = f"{prefix}{name}"
        inner, _ = _unwrap(info.annotation)
        description = (info.description or "").replace("|", "\\|")
        rows.append((dotted, _type_text(info.annotation, info.metadata), _unit(name), _default_text(info, dotted),
                     description))  # fmt: skip
        if _is_model(inner) and inner is not Pose:
            rows.extend(_field_rows(inner, dotted + "."))
    return rows


def scene_reference_table() -> str:
    """Markdown table of every scene field (dotted name, type, unit, default, meaning), from the model."""
    lines = ["| field | type | unit | default | meaning |", "|---|---|---|---|---|"]
    for dotted, kind, unit, default, description in _field_rows(Scene):
        lines.append(f"| `{dotted}` | {kind} | {unit or '—'} | {default} | {description} |")
    lines += ["", "A `Pose` is a mapping:", "", "| field | type | unit | default | meaning |", "|---|---|---|---|---|"]
    for dotted, kind, unit, default, description in _field_rows(Pose):
        lines.append(f"| `{dotted}` | {kind} | {unit or '—'} | {default} | {description} |")
    return "\n".join(lines) + "\n"


TABLE_BEGIN = "<!-- fields:begin (generated by `python -m usvs.scene --write-docs`; do not edit) -->"
TABLE_END = "<!-- fields:end -->"
SCHEMA_PATH = REPO_ROOT / "docs" / "scene.schema.json"
DOCS_PATH = REPO_ROOT / "docs" / "scenes.md"


def schema_text() -> str:
    """The exact text of docs/scene.schema.json."""
    return json.dumps(scene_json_schema(), indent=2, ensure_ascii=False) + "\n"


def docs_with_table(text: str) -> str:
    """docs/scenes.md text with its generated field table replaced by the current one."""
    begin, end = text.index(TABLE_BEGIN), text.index(TABLE_END)
    return text[: begin + len(TABLE_BEGIN)] + "\n\n" + scene_reference_table() + "\n" + text[end:]


def main(argv: list[str] | None = None) -> int:
    """``python -m usvs.scene [--schema | --write-docs] [SCENE.yaml ...]``: check scenes, export the schema."""
    parser = argparse.ArgumentParser(prog="python -m usvs.scene", description="Check scene files; export the schema.")
    parser.add_argument("scenes", nargs="*", help="scene files to validate")
    parser.add_argument("--schema", action="store_true", help="print the JSON schema of scene files")
    parser.add_argument("--write-docs", action="store_true", help="rewrite docs/scene.schema.json and the table")
    args = parser.parse_args(argv)
    if args.schema:
        sys.stdout.write(schema_text())
    if args.write_docs:
        SCHEMA_PATH.write_text(schema_text(), encoding="utf-8")
        DOCS_PATH.write_text(docs_with_table(DOCS_PATH.read_text(encoding="utf-8")), encoding="utf-8")
        print(f"wrote {SCHEMA_PATH} and the field table of {DOCS_PATH}")
    status = 0
    for path in args.scenes:
        try:
            scene = load_scene(path)
        except SceneError as exc:
            print(exc, file=sys.stderr)
            status = 2
        else:
            print(f"{path}: ok ({scene.name}, {scene.organ.type}, {scene.imaging.mode}, {scene.servo.interaction})")
    if not (args.schema or args.write_docs or args.scenes):
        parser.print_usage(sys.stderr)
        return 2
    return status


if __name__ == "__main__":
    raise SystemExit(main())
