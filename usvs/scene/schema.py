"""The scene model: one frozen pydantic model per section of a scene file, and `Scene`, the whole file.

A scene gives the organ (kind, size, pose in the world, optional periodic motion), the probe's
field of view and calibration error, the start and goal poses of the probe, the control law, its
features and its model errors (the paper's estimated semi-axes and organ pose, eq 27), the loop
rates, the convergence test, the imaging mode (geometric section or simulated B-mode), the robot
and what to record. Everything is SI (m, rad, s, Hz) except angles in poses, given in degrees for
readability (`rotation_deg`, a θu rotation vector like the paper's ᵇpₒ). `docs/scenes.md` is the
reference.

Frames (docs/design.md): world {w} = robot base {b}, flange {e}, probe {s}, organ {o}. Probe poses
are oMs (the probe in the organ frame), written in the θu, look-at or principal-axes form
(`usvs.scene.probe_poses`); the organ pose is wMo. A mesh organ's units, origin, repair and decimation are
organ fields too (`usvs.imaging.mesh_repair`).

Names of extension points are checked against their registries (`usvs.registry`): ``organ.type``
(`usvs.imaging.organs.ORGAN_KINDS`), ``servo.features`` (`usvs.vision.feature_set.FEATURE_SETS`),
``servo.interaction`` (`usvs.vision.interaction_model.INTERACTION_MODELS`), ``servo.law``
(`usvs.vision.servo.CONTROL_LAWS`), ``imaging.mode`` (`usvs.imaging.sensors.IMAGING_MODES`).
``imaging.bmode`` is generated from `usvs.imaging.bmode.BmodeParams`.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from usvs import limits
from usvs.geometry import pose_from_rotvec
from usvs.imaging.bmode_params import BmodeParams
from usvs.imaging.medium import scanner_defaults
from usvs.resources import DEFAULT_ARM_PATH
from usvs.scene.errors import FieldIssue, format_number
from usvs.scene.probe_poses import ProbePose, resolve_principal_poses
from usvs.scene.values import (
    Count,
    Finite,
    Joints6,
    NonNegative,
    Position,
    Positive,
    RegistryName,
    Rotation,
    SceneModel,
    Size,
    SizeVec3,
    StrictBool,
    model_from_dataclass,
    resolve_path,
)

if TYPE_CHECKING:
    from usvs.sim.world import ArmConfig

DEFAULT_ROBOT_MODEL = DEFAULT_ARM_PATH
MESH_SUFFIXES = (".stl", ".obj", ".ply")
MAX_PHYSICS_DT_S = 0.005
MAX_FILTER_TIME_CONSTANT_S = 10.0  # servo.feature_filter.time_constant_s
MAX_STRUCTURES = 32  # imaging.structures: each is a mesh cut every frame
MAX_OUTLINE_POINTS = 256  # imaging.outline_m: an operator's clicks
MIN_PHYSICS_DT_S = 1e-6
SCENE_VERSION = 1
"""The scene format version this code reads and writes (`usvs.scene.versions` migrates older ones)."""
_RATE_TOLERANCE = 1e-9

_ORGAN_KINDS = RegistryName("usvs.imaging.organs", "ORGAN_KINDS")
OrganType = Annotated[str, _ORGAN_KINDS]
_FEATURE_SETS = RegistryName("usvs.vision.feature_set", "FEATURE_SETS")
FeatureSetName = Annotated[str, _FEATURE_SETS]
InteractionModelName = Annotated[str, RegistryName("usvs.vision.interaction_model", "INTERACTION_MODELS")]
ControlLawName = Annotated[str, RegistryName("usvs.vision.servo", "CONTROL_LAWS")]
ImagingModeName = Annotated[str, RegistryName("usvs.imaging.sensors", "IMAGING_MODES")]
EstimateAt = Literal["current", "desired", "mean"]
InverseKind = Literal["pinv", "damped"]
Name = Annotated[str, Field(strict=True, min_length=1)]
MotionFrequency = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=10.0)]
MeshScale = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=1e-6, le=1e3)]
MeshUnits = Literal["m", "cm", "mm"]
#: Metres per unit of ``organ.units``.
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}
FaceBudget = Annotated[int, Field(strict=True, ge=4)]
NoiseLength = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=1.0)]
NoiseAngle = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=180.0)]
Rate = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=1e-3, le=1e6)]
PhysicsStep = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=MIN_PHYSICS_DT_S)]
JointNames6 = tuple[Name, Name, Name, Name, Name, Name]

#: The optional organ fields an organ kind requires or accepts (`OrganKind.requires`, `.accepts`), in the
#: order they are checked: field → (what to give where it is required, why it is refused elsewhere).
_KIND_FIELDS = {
    "semi_axes_m": ("three positive lengths in m", "must be null for type {kind!r} (its size comes from its mesh)"),
    "file": ("an STL, OBJ or PLY file", "only for type {takers} (got a file for type {kind!r})"),
    "resolution_m": ("a positive length in m", "must be null for type {kind!r} (its mesh file defines the mesh)"),
    "scale": ("a positive factor", "only for type {takers} (must be 1.0 for type {kind!r})"),
    "units": ("m, cm or mm", "only for type {takers} (type {kind!r} is in metres)"),
    "origin": ("file, centroid or bbox_centre", "only for type {takers} (type {kind!r} is centred by construction)"),
    "repair": ("none, fill or voxel", "only for type {takers} (type {kind!r} is closed by construction)"),
    "repair_pitch_m": ("a voxel size in m", "only for type {takers} with organ.repair: voxel"),
    "decimate_to": ("a face budget", "only for type {takers} (type {kind!r} is generated at organ.resolution_m)"),
}

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


def _is_integer_ratio(a: float, b: float) -> bool:
    ratio = a / b
    return math.isfinite(ratio) and abs(ratio - round(ratio)) <= _RATE_TOLERANCE * max(1.0, ratio)


# ---------------------------------------------------------------------------------------------
# Sections of the scene file.


class Pose(SceneModel):
    """A rigid pose aMb: position in metres and θu rotation vector in degrees (the paper's ᵇpₒ)."""

    position_m: Position = Field(description="Translation (x, y, z) of frame b in frame a, each within ±5 m.")
    rotation_deg: Rotation = Field(
        (0.0, 0.0, 0.0),
        description="θu rotation vector (θux, θuy, θuz): axis u times angle θ, in degrees, each within ±360.",
    )

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous pose aMb."""
        return pose_from_rotvec(np.asarray(self.position_m, float), np.deg2rad(np.asarray(self.rotation_deg, float)))


ZERO_POSE = Pose(position_m=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0))


class Motion(SceneModel):
    """Periodic organ motion: wto(t) = wto + amplitude_m · sin(2π·frequency_hz·t + phase_rad), in {w}."""

    amplitude_m: Position = Field(description="Amplitude of the translation along the world x, y, z axes.")
    frequency_hz: MotionFrequency = Field(
        0.25, description="Frequency of the motion (0.25 Hz: 15 breaths a minute), at most 10 Hz."
    )
    phase_rad: Finite = Field(0.0, description="Phase at t = 0.")

    def offset(self, t: float) -> np.ndarray:
        """(3,) translation of the organ at time t (s), in metres in {w}."""
        return np.asarray(self.amplitude_m, float) * math.sin(2.0 * math.pi * self.frequency_hz * t + self.phase_rad)


class Organ(SceneModel):
    """The imaged object: its shape, size and pose wMo in the world (= robot base)."""

    type: OrganType = Field(
        description="Shape, an organ kind (usvs.imaging.organs.ORGAN_KINDS): ellipsoid (exact quadric, meshed), egg "
        "(ellipsoid with one end swollen), heart (a generated heart-like mesh), kidney, liver (CT-like meshes "
        "with the staircase of a segmentation; kidney_tiny, liver_tiny: coarse versions), mesh (your own "
        "STL/OBJ/PLY file)."
    )
    semi_axes_m: SizeVec3 | None = Field(
        None,
        description="Semi-axes (a1, a2, a3) along the organ x, y, z axes (egg: half extents), 10 µm to 10 m. "
        "Required for ellipsoid and egg; must be null for heart and mesh, whose size comes from their mesh.",
    )
    file: Path | None = Field(
        None,
        description="Mesh file (STL/OBJ/PLY) for type mesh, relative to the scene file; must exist. "
        "Null for the other types.",
    )
    scale: MeshScale = Field(
        1.0, description="Factor on the mesh vertices to metres (0.001 for a mesh in mm), 1e-6 to 1000; type mesh "
        "only. organ.units says the same for m, cm, mm: give one of them (both only if they agree)."
    )
    units: MeshUnits | None = Field(
        None, description="Unit of the mesh file's coordinates: m, cm or mm (scale 1, 0.01, 0.001); type mesh only; "
        "null = organ.scale.")
    origin: Literal["file", "centroid", "bbox_centre"] = Field(
        "file", description="Origin of the organ frame {o}: the file's own origin, the mesh's centre of volume "
        "(centroid) or the centre of its bounding box (bbox_centre); organ.pose then places that point, and probe "
        "poses are measured from it. Mesh types (mesh, heart, kidney, liver).")
    repair: Literal["none", "fill", "voxel"] = Field(
        "none", description="What to do with a mesh that is not closed: none (refuse it, saying which repair would "
        "work), fill (close holes bounded by simple loops), voxel (voxelise at organ.repair_pitch_m, fill the inside "
        "and marching-cube it: closes non-manifold and self-overlapping meshes too; the volume grows by about "
        "area × pitch / 2). Type mesh only.")
    repair_pitch_m: Size | None = Field(
        None, description="Voxel size of organ.repair: voxel (required then, refused otherwise); the grid is "
        "checked against limits.voxels before it is allocated.")
    decimate_to: FaceBudget | None = Field(
        None, description="Decimate the mesh to at most this many faces (quadric decimation, after the repair; "
        "needs the fast-simplification package); null = keep every face. Mesh types.")
    resolution_m: Size | None = Field(
        None,
        description="Target edge length of the generated surface mesh (ellipsoid, egg); null = the mesh "
        "builder's default. Coarse meshes make tests fast. Must be null for heart and mesh (fixed files).",
    )
    pose: Pose = Field(description="wMo: the organ frame in the world (= robot base) frame.")
    motion: Motion | None = Field(None, description="Optional periodic translation of the organ; null = static.")

    _resolve_file = field_validator("file", mode="after")(resolve_path)

    @model_validator(mode="after")
    def _check_shape(self) -> Organ:
        """The optional fields are those the kind takes (`usvs.imaging.organs.OrganKind`), in `_KIND_FIELDS` order."""
        kinds = _ORGAN_KINDS.registry
        kind = kinds.get(self.type)
        for name, (hint, refusal) in _KIND_FIELDS.items():
            given = getattr(self, name) != type(self).model_fields[name].default
            if name in kind.requires and not given:
                raise FieldIssue(name, f"required for type {self.type!r} ({hint})")
            if given and name not in kind.takes:
                takers = " or ".join(repr(n) for n in kinds.names() if name in kinds.get(n).takes)
                raise FieldIssue(name, refusal.format(kind=self.type, takers=takers or "none"))
            if name == "file" and given:
                self._check_file()
        self._check_mesh_options()
        return self

    def _check_mesh_options(self) -> None:
        """units and scale agree; repair_pitch_m exactly with repair: voxel."""
        if self.units is not None and self.scale != 1.0 and not math.isclose(self.scale, UNITS_M[self.units],
                                                                             rel_tol=1e-9):
            raise FieldIssue("scale", f"contradicts organ.units {self.units} (scale {UNITS_M[self.units]:g}): give "
                             f"units or scale, not both (got scale {format_number(self.scale)})")
        if self.repair == "voxel" and self.repair_pitch_m is None:
            raise FieldIssue("repair_pitch_m", "required with organ.repair: voxel (a voxel size in m, e.g. 0.001)")
        if self.repair != "voxel" and self.repair_pitch_m is not None:
            raise FieldIssue("repair_pitch_m", f"only with organ.repair: voxel (got repair {self.repair!r})")

    @property
    def metres_per_unit(self) -> float:
        """Factor from the mesh file's coordinates to metres: organ.units if given, else organ.scale."""
        return UNITS_M[self.units] if self.units is not None else float(self.scale)

    def _check_file(self) -> None:
        if self.file.suffix.lower() not in MESH_SUFFIXES:
            raise FieldIssue("file", f"must be an .stl, .obj or .ply file (got {self.file.name!r})")
        if not self.file.is_file():
            raise FieldIssue("file", f"mesh file not found: {self.file}")

    def pose_at(self, t: float) -> np.ndarray:
        """(4, 4) wMo at time t (s): the pose plus the periodic motion, if any."""
        wMo = self.pose.matrix()
        if self.motion is not None:
            wMo[:3, 3] += self.motion.offset(t)
        return wMo


class Probe(SceneModel):
    """The 2D probe: geometric field of view and the calibration error of eMs."""

    image_width_m: Size = Field(0.12, description="Field of view width: x ∈ [−w/2, w/2] in {s} (the B-mode "
                                "image's too, unless imaging.bmode.width_px is set).")
    image_depth_m: Size = Field(0.12, description="Field of view depth: y ∈ [0, depth] in {s} (the B-mode "
                                "image's too, unless imaging.bmode.depth_px is set; its preset follows it).")
    calibration_error: Pose = Field(
        ZERO_POSE,
        description="Error on the probe calibration eMs the robot believes in: eMs_est = eMs · calibration_error, "
        "used by the pose estimator (eq 27), the probe motion the estimated L̂ measures, and the frame the robot "
        "moves and measures: the IK, its speed limits and the monitor act on the believed probe frame (so the true "
        "probe moves with the adjoint of calibration_error). The initial and desired poses are the true probe's.",
    )


class Initial(SceneModel):
    """Start of the run: exactly one of a probe pose (solved by IK) or joint angles."""

    pose: ProbePose | None = Field(
        None, description="oMs at start: the probe in the organ frame, reached by IK (θu, look_at or principal).")
    joints_rad: Joints6 | None = Field(None, description="Or the 6 joint angles of the arm at start.")

    @model_validator(mode="after")
    def _exactly_one(self) -> Initial:
        if self.pose is None and self.joints_rad is None:
            raise FieldIssue("pose", "give exactly one of initial.pose or initial.joints_rad (got neither)")
        if self.pose is not None and self.joints_rad is not None:
            raise FieldIssue("joints_rad", "give exactly one of initial.pose or initial.joints_rad (got both)")
        return self


class Desired(SceneModel):
    """The goal: the probe pose where the desired image s* is "learned" (the paper's teaching step)."""

    pose: ProbePose = Field(
        description="oMs where s* is taken: the probe in the organ frame (θu, look_at or principal).")


class AdaptiveGain(SceneModel):
    """λ(x) = (λ0 − λ∞)·exp(−λ'0·x/(λ0 − λ∞)) + λ∞ of the scaled error norm x (ViSP; usvs.vision.servo)."""

    at_zero: Positive = Field(description="λ0 = λ(0), the gain near convergence (1/s).")
    at_infinity: Positive = Field(description="λ∞, the gain far from convergence (1/s).")
    slope_at_zero: NonNegative = Field(description="λ'0 = −dλ/dx at x = 0 (1/s per unit of scaled error norm).")


class PoseNoise(SceneModel):
    """Standard deviations of the Gaussian noise added to the pose estimate sMo at every frame."""

    position_m: NoiseLength = Field(0.0, description="Std of the noise on each translation component, at most 1 m.")
    rotation_deg: NoiseAngle = Field(0.0, description="Std of the noise on each θu component, at most 180.")


class EstimateModel(SceneModel):
    """The paper's modelling errors: the estimates the paper's L̂ is computed with (eqs 20–27)."""

    semi_axes_m: SizeVec3 | None = Field(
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
            raise FieldIssue("organ_pose_error", "give organ_pose or organ_pose_error, not both")
        return self


class FeatureFilter(SceneModel):
    """A causal first-order low-pass on the measured features (usvs.vision.feature_filter), for noisy images."""

    time_constant_s: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=MAX_FILTER_TIME_CONSTANT_S)] = (
        Field(0.0, description="τ (s) of ŝ ← ŝ + (1 − exp(−Δt/τ))·(s − ŝ) at each image; 0 = off (the features as "
              f"measured), at most {MAX_FILTER_TIME_CONSTANT_S:g} s. The law, the feature drift and the convergence "
              "test read ŝ; keep τ well below the loop's 1/λ (no overshoot for τ ≤ 1/(4λ)).")
    )


class Servo(SceneModel):
    """The control law v = −λ·L̂⁺·(s − s*) (eq 28) and its interaction-matrix model."""

    gain: Positive = Field(1.5, description="λ (1/s), used when adaptive_gain is null.")
    adaptive_gain: AdaptiveGain | None = Field(None, description="λ(‖e‖) instead of a constant gain.")
    features: FeatureSetName = Field(
        "paper",
        description="Feature set s (usvs.vision.feature_set): paper (the paper's five, eqs 1, 8, 24, 25) or paper_chi "
        "(the five and the principal-axes skew χ of the section, usvs.vision.features6: with six features the probe "
        "pose is locally unique on a non-symmetric organ; no paper model, so servo.interaction boundary or "
        "estimated).",
    )
    law: ControlLawName = Field(
        "pseudo_inverse", description="Control law (usvs.vision.servo): pseudo_inverse, v = −λ·L̂⁺·(s − s*) (eq 28); "
        "smooth_saturation, the same with the saturated twist changing by at most 2.5 speed limits per second (no "
        "chattering far from the goal)."
    )
    interaction: InteractionModelName = Field(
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
    feature_filter: FeatureFilter = Field(
        FeatureFilter(), description="Low-pass filter on the measured features (off by default)."
    )
    motion_compensation: StrictBool = Field(
        False,
        description="Add the estimated feature drift of a moving organ to the law: v = −L̂⁺(λe + ∂e/∂t^), with "
        "∂e/∂t^ the low-pass filtered part of ṡ not explained by the probe's own measured motion.",
    )


class Rates(SceneModel):
    """Loop rates: image (servo) ≤ control (IK) ≤ physics, with integer ratios."""

    image_hz: Rate = Field(25.0, description="Image and servo rate (25 Hz in the paper), 0.001 Hz to 1 MHz.")
    control_hz: Rate = Field(250.0, description="IK rate; the twist is held between images.")
    physics_dt_s: PhysicsStep = Field(
        0.002, description=f"MuJoCo time step, {MIN_PHYSICS_DT_S:g} to {MAX_PHYSICS_DT_S} s."
    )

    @model_validator(mode="after")
    def _consistent(self) -> Rates:
        if self.physics_dt_s > MAX_PHYSICS_DT_S:
            raise FieldIssue("physics_dt_s", f"must be <= {MAX_PHYSICS_DT_S} (got {self.physics_dt_s!r})")
        if self.control_hz < self.image_hz:
            raise FieldIssue(
                "control_hz", f"must be >= rates.image_hz = {format_number(self.image_hz)} (got {self.control_hz!r})"
            )
        physics_hz = 1.0 / self.physics_dt_s
        if self.control_hz > physics_hz * (1 + _RATE_TOLERANCE):
            raise FieldIssue(
                "physics_dt_s",
                f"must be <= 1/rates.control_hz = {format_number(1.0 / self.control_hz)} (got {self.physics_dt_s!r})",
            )
        if not _is_integer_ratio(physics_hz, self.control_hz):
            raise FieldIssue(
                "physics_dt_s",
                f"1/physics_dt_s = {format_number(physics_hz)} Hz must be an integer multiple of rates.control_hz = "
                f"{format_number(self.control_hz)} Hz",
            )
        if not _is_integer_ratio(self.control_hz, self.image_hz):
            raise FieldIssue(
                "control_hz",
                f"must be an integer multiple of rates.image_hz = {format_number(self.image_hz)} "
                f"(ratio {format_number(self.control_hz / self.image_hz)})",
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


class Convergence(SceneModel):
    """When the servo counts as converged."""

    tolerance: Positive = Field(
        0.01, description="Scaled error norm ‖(s − s*)/SCALE‖ (docs/design.md: 1 mm, 1 mm, 1°, 1 mm, 10 mm²)."
    )
    frames: Count = Field(5, description="Consecutive image frames below the tolerance.")


class _BModeMethods(SceneModel):
    """The preset and the methods of the ``imaging.bmode`` section, whose other fields are generated from
    `BmodeParams`."""

    preset: Literal["soft_tissue", "water_phantom"] = Field(
        "soft_tissue", description="The scanner preset the fields not set here take (usvs.imaging.medium): "
        "soft_tissue (the organ in speckled tissue) or water_phantom (the paper's phantom and heart in water); "
        "frequency, focus, lens and pixels follow probe.image_depth_m, the image spans the probe's field of view.")

    def params(self) -> BmodeParams:
        """The `usvs.imaging.bmode.BmodeParams` of this section's fields as written (no preset; see
        `Scene.bmode_params` for the image a scene makes)."""
        return BmodeParams(**self.model_dump(exclude={"preset"}))

    def resolved(self, width_m: float, depth_m: float) -> BmodeParams:
        """The parameters of the image for a probe field of view width_m × depth_m (metres): the preset's
        scanner defaults (`usvs.imaging.medium.scanner_defaults`) overridden by the fields this section sets;
        the image spans the field of view at the pixel size unless width_px / depth_px are set."""
        given = {name: getattr(self, name) for name in self.model_fields_set if name != "preset"}
        values = {**self.model_dump(exclude={"preset"}), **scanner_defaults(self.preset, width_m, depth_m)}
        pixel = given.get("pixel_size_m", values["pixel_size_m"])
        values.update(width_px=max(8, int(round(width_m / pixel))), depth_px=max(8, int(round(depth_m / pixel))))
        return BmodeParams(**{**values, **given})


BMode = model_from_dataclass(
    BmodeParams,
    "BMode",
    _BModeMethods,
    """The simulated B-mode image: the fields of `usvs.imaging.bmode.BmodeParams` (names, defaults, bounds).

    Fields not set take the values of the preset for the probe's field of view (`Scene.bmode_params`): the
    image spans probe.image_width_m × image_depth_m at the preset's pixel size (width_px / depth_px, when set,
    fix the image size instead), like a scanner's exam preset for that depth.
    """,
)


class Structure(SceneModel):
    """Another structure of the B-mode world, fixed in the organ frame {o} (`usvs.imaging.medium.Inclusion`)."""

    shape: Literal["sphere", "tube"] = Field(description="sphere, or tube (a cylinder along its z axis).")
    radius_m: Size = Field(description="Radius.")
    length_m: Size = Field(0.1, description="Length of a tube (ends closed).")
    pose: Pose = Field(ZERO_POSE, description="Pose of its centre in {o} (a tube along its z axis).")
    material: Literal["vessel", "calcification"] = Field(
        "vessel", description="vessel (blood: anechoic, 0.15 dB/cm/MHz, 1.61 MRayl) or calcification (bright, "
        "5 dB/cm/MHz, 6 MRayl: a strong wall echo and a shadow).")


class Imaging(SceneModel):
    """How the section contour is obtained."""

    mode: ImagingModeName = Field(
        "geometric", description="geometric (exact mesh section) or bmode (simulated image + contour extraction)."
    )
    contour_noise_m: NoiseLength = Field(0.0, description="Std of Gaussian noise on each contour point, at most 1 m.")
    bmode: BMode = Field(BMode(), description="B-mode image parameters (used in bmode mode).")
    loops: Literal["auto", "largest", "tracked"] = Field(
        "auto", description="When the plane cuts several loops: largest (the loop of largest area), tracked (the "
        "loop of the desired image, followed by overlap from frame to frame; a split, merge or switch gives a "
        "zero twist for that frame), auto (tracked for organ kinds whose sections have several loops: kidney, "
        "liver). Geometric mode only.")
    structures: tuple[Structure, ...] = Field(
        (), max_length=MAX_STRUCTURES, description="Other structures in the B-mode image (vessels, "
        "calcifications), fixed in {o}: seen, never segmented (at most 32). B-mode mode only.")
    outline_m: tuple[tuple[Finite, Finite], ...] = Field(
        (), max_length=MAX_OUTLINE_POINTS, description="An operator's rough outline of the organ in the desired "
        "image, as the paper's snake is initialised by hand: 3 to 256 points (x, y) in metres in the probe frame "
        "{s} (x lateral from the image centre, y depth), inside the image. The segmentation starts a first "
        "frame from it (moved as a whole onto the organ, then refined: usvs.imaging.align), then follows the "
        "organ; for an organ in tissue, where a region grown from the image alone may leak into texture as "
        "bright. Empty: from the image alone. B-mode mode only.")

    @model_validator(mode="after")
    def _tracking_is_geometric(self) -> Imaging:
        if self.loops == "tracked" and self.mode != "geometric":
            raise FieldIssue("loops", "tracked needs imaging.mode geometric (a B-mode contour is followed by the "
                             "segmentation itself)")
        if self.structures and self.mode != "bmode":
            raise FieldIssue("structures", "needs imaging.mode bmode (a geometric section has no other structures)")
        if self.outline_m and self.mode != "bmode":
            raise FieldIssue("outline_m", "needs imaging.mode bmode (a geometric section is not segmented)")
        if 0 < len(self.outline_m) < 3:
            raise FieldIssue("outline_m", f"needs at least 3 points (got {len(self.outline_m)})")
        return self


class Singularity(SceneModel):
    """Slow-down near a singularity of the arm (`usvs.sim.motion_limits.SingularityGuard`, like MoveIt Servo):
    thresholds on the condition number κ of the probe Jacobian."""

    slow_down: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=1)] = Field(
        20.0, description="κ above which a twist towards the singularity is slowed down (linearly in κ).")
    hard_stop: Positive = Field(40.0, description="κ at which a twist towards the singularity is stopped.")

    @model_validator(mode="after")
    def _ordered(self) -> Singularity:
        if not self.hard_stop > self.slow_down:
            raise FieldIssue("hard_stop", f"must be > slow_down ({format_number(self.slow_down)}), "
                             f"got {format_number(self.hard_stop)}")
        return self


class Robot(SceneModel):
    """The arm and its differential IK."""

    model: Path | None = Field(
        None, description="MJCF file, relative to the scene file; null = models/arm.xml of the repository."
    )
    joint_velocity_limit_rad_s: Positive = Field(1.5, description="Joint speed limit in the IK.")
    posture_cost: NonNegative = Field(0.001, description="Weight of the posture task (keeps the arm near home).")
    joints: JointNames6 = Field(
        ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6"),
        description="The 6 hinge joints of the arm, base to flange, each driven by a position actuator.",
    )
    flange_site: Name = Field("flange", description="Site of the flange frame {e} in the MJCF.")
    probe_site: Name = Field("probe", description="Site of the probe frame {s} (added by probe_offset if given).")
    home_keyframe: Name | None = Field(
        "home", description="Keyframe the arm starts at and the IK's posture task pulls to; null = the model's qpos0."
    )
    probe_offset: Pose | None = Field(
        None,
        description="eMs: attach the probe site at this pose of the flange site (the MJCF must then have no site "
        "named probe_site); null = the MJCF has the probe site.",
    )
    joint_acceleration_limit_rad_s2: Positive | None = Field(
        None, description="Bound on the change of the IK's joint speeds; null = joint_velocity_limit_rad_s / 0.25 s.")
    singularity: Singularity = Field(Singularity(), description="Slow-down and stop near arm singularities.")

    _resolve_model = field_validator("model", mode="after")(resolve_path)

    @model_validator(mode="after")
    def _model_exists(self) -> Robot:
        if self.model is not None and not self.model.is_file():
            raise FieldIssue("model", f"MJCF file not found (or not a regular file): {self.model}")
        if self.model is not None and self.model.stat().st_size > limits.MJCF_FILE_BYTES:
            raise FieldIssue("model", f"MJCF file larger than {limits.MJCF_FILE_BYTES} bytes "
                             f"(usvs.limits.MJCF_FILE_BYTES): {self.model}")
        if len(set(self.joints)) != len(self.joints):
            raise FieldIssue("joints", f"must be distinct joint names (got {', '.join(self.joints)})")
        return self

    def arm_config(self) -> ArmConfig:
        """The `usvs.sim.world.ArmConfig` of this section (probe_offset as a (4, 4) eMs)."""
        from usvs.sim.world import ArmConfig

        offset = None if self.probe_offset is None else self.probe_offset.matrix()
        return ArmConfig(model_path=self.mjcf_path, joint_names=self.joints, flange_site=self.flange_site,
                         probe_site=self.probe_site, home_keyframe=self.home_keyframe, probe_offset=offset)

    @property
    def mjcf_path(self) -> Path:
        """The MJCF file to load: `model`, or the repository's models/arm.xml."""
        return self.model if self.model is not None else DEFAULT_ROBOT_MODEL


class Record(SceneModel):
    """Outputs of a run."""

    enabled: StrictBool = Field(True, description="Write the Rerun recording (recording.rrd).")
    figure: StrictBool = Field(True, description="Write the paper's four-panel figure (figure.png).")


class Limits(SceneModel):
    """Budgets of the sizes that drive a run's memory and time (`usvs.limits`), checked before allocating.

    A scene over a budget is refused with a line saying what it would need; this section raises a budget
    explicitly. The scene file's own size and nesting caps cannot be raised from inside the file.
    """

    mesh_faces: Count = Field(limits.MESH_FACES, description="Faces of the organ mesh, generated or loaded.")
    voxels: Count = Field(limits.VOXELS, description="Cells of the voxel grid of organ.repair: voxel.")
    image_pixels: Count = Field(limits.IMAGE_PIXELS, description="Pixels of one B-mode image.")
    speckle_elements: Count = Field(limits.SPECKLE_ELEMENTS, description="Scatterers of the B-mode speckle field.")
    frames: Count = Field(limits.FRAMES, description="Image frames of a run (duration × image rate).")
    physics_steps: Count = Field(limits.PHYSICS_STEPS, description="MuJoCo steps of a run (duration / step).")
    physics_steps_per_image: Count = Field(limits.PHYSICS_STEPS_PER_IMAGE, description="MuJoCo steps per image.")
    recording_bytes: Count = Field(limits.RECORDING_BYTES, description="Estimated size of the Rerun recording.")
    memory_bytes: Count = Field(
        limits.MEMORY_BYTES, description="Estimated memory of the mesh, the speckle field and the frames kept."
    )


def _check_outline(points: np.ndarray, params: BmodeParams) -> None:
    """imaging.outline_m (n, 2) m in {s}: inside the B-mode image, enclosing an area."""
    half, depth = 0.5 * params.width_m, params.depth_m
    outside = (np.abs(points[:, 0]) > half) | (points[:, 1] < 0.0) | (points[:, 1] > depth)
    if outside.any():
        k = int(np.argmax(outside))
        raise FieldIssue("imaging.outline_m", f"point {k} ({format_number(points[k, 0])}, "
                         f"{format_number(points[k, 1])}) m is outside the image (|x| <= {format_number(half)}, "
                         f"0 <= y <= {format_number(depth)})")
    x, y = points.T
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    if area < params.pixel_size_m**2:
        raise FieldIssue("imaging.outline_m", "encloses no area (the points are on a line)")


class Scene(SceneModel):
    """One whole experiment (a validated scene file). Immutable; paths are absolute."""

    name: str = Field(
        "scene",
        description="Run name, used for the output folder runs/<name>/; default: the scene file's stem. "
        "Letters, digits, '_', '.', '-'.",
        json_schema_extra=lambda schema: (schema.pop("default", None), schema.update(pattern=NAME_RE.pattern)),
    )
    version: Annotated[int, Field(strict=True, ge=1, le=SCENE_VERSION)] = Field(
        SCENE_VERSION, description="Scene format version (absent: 1); a newer one needs a newer usvs."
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
    limits: Limits = Field(Limits(), description="Resource budgets (raise one to allow a larger run).")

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
        if not NAME_RE.match(value):
            raise ValueError(f"may contain only letters, digits, '_', '.' and '-' (got {value!r})")
        return value

    @model_validator(mode="after")
    def _cross_checks(self) -> Scene:
        paper = self.servo.interaction == "paper"
        if paper and self.organ.type != "ellipsoid" and self.servo.model.semi_axes_m is None:
            raise FieldIssue(
                "servo.model.semi_axes_m",
                f"required when servo.interaction is 'paper' and organ.type is {self.organ.type!r} "
                "(the paper's L̂ needs an ellipsoid approximation)",
            )
        feature_sets = _FEATURE_SETS.registry
        if paper and not feature_sets.get(self.servo.features).has_paper_model:
            with_model = ", ".join(repr(n) for n in feature_sets.names() if feature_sets.get(n).has_paper_model)
            raise FieldIssue(
                "servo.features",
                f"{self.servo.features!r} has no paper model: needs servo.interaction 'boundary' or 'estimated', "
                f"or servo.features with one ({with_model}) (the paper's model has no rows for its features)",
            )
        if self.servo.interaction == "estimated" and self.servo.estimate_at != "current":
            raise FieldIssue(
                "servo.estimate_at",
                "must be 'current' with servo.interaction 'estimated' (the normals of the desired section are "
                "only learnt once the probe is there)",
            )
        if self.duration_s * self.rates.image_hz < 1.0:
            raise FieldIssue(
                "duration_s", f"must cover at least one image frame (>= {format_number(1.0 / self.rates.image_hz)} s)"
            )
        if self.imaging.outline_m:
            _check_outline(np.asarray(self.imaging.outline_m, float), self.bmode_params())
        from usvs.scene.budgets import check_budgets  # imports the organ kinds

        check_budgets(self)
        resolve_principal_poses(self)
        return self

    @property
    def field_of_view_m(self) -> tuple[float, float]:
        """(width, depth) of the image in metres: the probe's in geometric mode, the B-mode image's in bmode."""
        if self.imaging.mode == "bmode":
            params = self.bmode_params()
            return (params.width_m, params.depth_m)
        return (self.probe.image_width_m, self.probe.image_depth_m)

    def bmode_params(self) -> BmodeParams:
        """The B-mode image parameters: ``imaging.bmode`` resolved for the probe's field of view (its preset's
        depth-dependent scanner defaults, overridden by the fields the scene sets)."""
        return self.imaging.bmode.resolved(self.probe.image_width_m, self.probe.image_depth_m)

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
