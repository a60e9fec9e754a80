"""Rerun recording of a closed-loop run (docs/design.md: output `record`).

One `Recorder` writes ``recording.rrd`` headless (a file sink, no viewer, no network) with, on
the ``sim_time`` timeline (seconds):

- a 3D scene in the world frame {w}, metres: the robot's visual geoms (static triangle meshes,
  one entity per body, moved per frame by the body poses), the organ mesh at wMo, the probe
  frame {s} with its image plane (semi-transparent quad) and the current section contour, the
  desired probe pose with the desired contour, and the probe path;
- the image plane in millimetres (x lateral, y = depth pointing down): current and desired
  contours, centroids, and the B-mode image when the frame has one;
- time series: the error of each feature of the run's feature set (`error_entity`), the scaled error
  norm, the commanded and measured twists, the joint angles and the condition number of L̂.

Entity paths are the module constants below; `ENTITY_PATHS` lists them. A blueprint laying out
the views is stored with the recording (`make_blueprint`): a 3D close-up whose eye (`close_up`) looks from
the desired probe pose's side at the organ centre, framing the probe, its image plane and the organ; the
image plane; a smaller 3D view of the whole arm; and only the time-series panels the run has data for.
Its titles name the run's L̂ model, feature set and imaging mode (`usvs.output.report.RunLabel`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import trimesh

from usvs.geometry import matrix_from_quat_wxyz
from usvs.imaging.bmode_params import pixel_to_plane
from usvs.output.columns import (
    TIMELINE,
    ColumnBuffer,
    closed_contour_strips,
    mat3x3_arrow,
    nanos,
    nanos_array,
    send_batches,
    send_grey_images,
    send_scalars,
    time_column,
)
from usvs.output.interrupts import uninterrupted
from usvs.output.report import RunLabel
from usvs.sim.trace import FrameRecord
from usvs.sim.world import ORGAN_BODY
from usvs.vision.feature_set import FeatureSet, PaperFeatures

WORLD = "world"
ROBOT = "world/robot"
ORGAN = "world/organ"
ORGAN_MESH = "world/organ/mesh"
PROBE = "world/probe"
PROBE_PLANE = "world/probe/image_plane"
PROBE_PLANE_EDGE = "world/probe/image_plane_edge"
PROBE_CONTOUR = "world/probe/contour"
PROBE_STAR = "world/probe_star"
PROBE_STAR_PLANE_EDGE = "world/probe_star/image_plane_edge"
PROBE_STAR_CONTOUR = "world/probe_star/contour"
PROBE_PATH = "world/probe_path"

IMAGE = "image_plane"
IMAGE_BMODE = "image_plane/bmode"
IMAGE_BORDER = "image_plane/border"
IMAGE_CONTOUR = "image_plane/contour"
IMAGE_CONTOUR_STAR = "image_plane/contour_star"
IMAGE_CENTROID = "image_plane/centroid"
IMAGE_CENTROID_STAR = "image_plane/centroid_star"

ERROR_NORM = "errors/norm"
TWIST_CMD_LINEAR = "twist/commanded/linear_mm_s"
TWIST_CMD_ANGULAR = "twist/commanded/angular_deg_s"
TWIST_MEAS_LINEAR = "twist/measured/linear_mm_s"
TWIST_MEAS_ANGULAR = "twist/measured/angular_deg_s"
JOINTS = "joints/q_deg"
CONDITION = "servo/condition"
INTERACTION_ERROR = "servo/interaction_error"


def error_entity(name: str, unit: str) -> str:
    """Entity path of one feature's error series, in its display unit: ``errors/xg_mm``, ``errors/alpha_deg``,
    ``errors/a_mm2``, ``errors/chi`` (dimensionless)."""
    suffix = unit.replace("^2", "2")
    return f"errors/{name}_{suffix}" if suffix else f"errors/{name}"


def error_series(feature_set: FeatureSet) -> list[tuple[str, str, float, str]]:
    """(entity, feature name, SI → display factor, display unit) of each feature, in the set's order."""
    return [(error_entity(name, unit), name, factor, unit) for name, factor, unit in feature_set.display()]


ERROR_ENTITIES = tuple(entity for entity, *_ in error_series(PaperFeatures()))
"""The error series of the paper's five features (xg, yg, α, l1, a)."""

ENTITY_PATHS = (
    ROBOT, ORGAN, ORGAN_MESH, PROBE, PROBE_PLANE, PROBE_PLANE_EDGE, PROBE_CONTOUR, PROBE_STAR,
    PROBE_STAR_PLANE_EDGE, PROBE_STAR_CONTOUR, PROBE_PATH, IMAGE_BMODE, IMAGE_BORDER, IMAGE_CONTOUR,
    IMAGE_CONTOUR_STAR, IMAGE_CENTROID, IMAGE_CENTROID_STAR, *ERROR_ENTITIES, ERROR_NORM,
    TWIST_CMD_LINEAR, TWIST_CMD_ANGULAR, TWIST_MEAS_LINEAR, TWIST_MEAS_ANGULAR, JOINTS, CONDITION,
    INTERACTION_ERROR,
)
"""Every fixed entity path for the paper's feature set (robot geoms add ``world/robot/<body>/<geom>``
below `ROBOT`; another feature set has its own `error_entity` paths)."""

MM = 1e3  # metres → millimetres, for the image-plane view
L_HAT = "L^"
"""L̂ in the viewer's titles and legends (its font draws the combining circumflex of "L̂" over the L)."""

CURRENT_COLOR = (40, 200, 60)
DESIRED_COLOR = (230, 40, 40)
PATH_COLOR = (40, 120, 255)
PLANE_COLOR = (90, 170, 255, 70)
ORGAN_COLOR = (200, 120, 110, 170)
"""Translucent: the section contour on its surface shows through in 3D."""
CONTOUR_RADIUS_3D_M = 7e-4
CURRENT_RADIUS_MM = 0.35
DESIRED_RADIUS_MM = 0.9
"""The desired contour is drawn wider, below the current one: both show when they coincide (a converged run)."""
XYZ_COLORS = ((230, 60, 60), (60, 180, 60), (60, 100, 230))
XYZ_COLORS_LIGHT = ((250, 160, 160), (160, 225, 160), (160, 185, 250))
ERROR_COLORS = (XYZ_COLORS[0], XYZ_COLORS[1], (200, 120, 0), XYZ_COLORS[2], (150, 60, 200), (120, 60, 30),
                (90, 90, 90), (0, 150, 150))
"""Colours of the feature error series, in the feature set's order (cycled beyond eight)."""

FOV_Y_DEG = 55.0
"""Vertical field of view of a Rerun 3D view's eye (the viewer's default), degrees."""
CLOSE_UP_MARGIN = 1.1
"""Eye distance of the close-up over the least one at which organ, image plane and probe fit the view."""
EYE_ELEVATION = 0.6
"""Weight of the probe's back (−y_s, away from the depth) in the close-up's eye direction (plane normal: 1)."""
EYE_SIDEWAYS = 0.35
"""Weight of the probe's lateral axis x_s in the close-up's eye direction (a slanted view of the plane)."""

IMAGE_SEND_BYTES = 8 * 2**20
"""The kept B-mode images are sent once they hold this many bytes, even before `Recorder`'s `flush_every` frames."""

FLUSH_TIMEOUT_S = 10.0
"""Longest wait for the file sink to write what was logged (`Recorder.sync`); a sink stuck on a full disk never ends."""

VISIBLE_GEOM_GROUPS = (0, 1, 2)
"""MuJoCo geom groups drawn (the MuJoCo viewer's defaults; collision geoms usually live in 3)."""


class RecordError(RuntimeError):
    """The recording cannot be written (bad arguments, or logging after `Recorder.close`)."""


def bmode_pixel_to_plane(u, v, width: int, pixel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Image-plane coordinates (x, y) in metres of B-mode pixel centres (column u, row v).

    The B-mode convention of `usvs.imaging.bmode.pixel_to_plane` (the one definition): the image is
    centred laterally on the probe axis and starts at the transducer face, x = (u − (W − 1)/2)·pixel,
    y = (v + 0.5)·pixel. Works on scalars or arrays; accepts fractional pixels (−0.5 is the
    outer edge of the first pixel).
    """
    return pixel_to_plane(u, v, width, pixel_m)


def bmode_image_transform(width: int, pixel_m: float) -> tuple[np.ndarray, float]:
    """Placement of a B-mode image in the image-plane view (millimetres).

    Rerun draws pixel (u, v) over the unit square [u, u + 1] × [v, v + 1]; returns the
    (translation (3,), scale) with ``plane_mm = translation + scale · image_coords`` so that
    pixel centres land where `bmode_pixel_to_plane` puts them.
    """
    x0, y0 = bmode_pixel_to_plane(-0.5, -0.5, width, pixel_m)
    return np.array([float(x0) * MM, float(y0) * MM, 0.0]), pixel_m * MM


def geom_trimesh(model: mujoco.MjModel, geom_id: int) -> trimesh.Trimesh | None:
    """Triangle mesh of one MuJoCo geom in its body frame (metres), or None for unsupported types.

    Boxes, spheres, ellipsoids, capsules, cylinders, planes (a finite quad: a zero half-size is
    drawn as 1 m) and meshes are converted; height fields, SDFs and the rest return None.
    """
    gtype = int(model.geom_type[geom_id])
    size = np.asarray(model.geom_size[geom_id], float)
    G = mujoco.mjtGeom
    if gtype == G.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2.0 * size)
    elif gtype == G.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif gtype == G.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(size)
    elif gtype == G.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[16, 16])
    elif gtype == G.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=24)
    elif gtype == G.mjGEOM_PLANE:
        hx = size[0] if size[0] > 0 else 1.0
        hy = size[1] if size[1] > 0 else 1.0
        vertices = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        mesh = trimesh.Trimesh(vertices, [[0, 1, 2], [0, 2, 3]], process=False)
    elif gtype == G.mjGEOM_MESH:
        mid = int(model.geom_dataid[geom_id])
        v0, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        f0, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        mesh = trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv].astype(float),
                               model.mesh_face[f0 : f0 + nf].astype(np.int64), process=False)
    else:
        return None
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat_wxyz(model.geom_quat[geom_id])
    T[:3, 3] = model.geom_pos[geom_id]
    mesh.apply_transform(T)
    return mesh


def visual_geoms(model: mujoco.MjModel, groups: Sequence[int] = VISIBLE_GEOM_GROUPS) -> list[int]:
    """Ids of the geoms drawn: group in `groups` and not fully transparent."""
    return [g for g in range(model.ngeom)
            if int(model.geom_group[g]) in groups and _geom_rgba(model, g)[3] > 0]


def _geom_rgba(model: mujoco.MjModel, geom_id: int) -> np.ndarray:
    """(4,) colour in [0, 1]: the material's when the geom has one (as MuJoCo renders it)."""
    mat = int(model.geom_matid[geom_id])
    return np.asarray(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[geom_id], float)


def _mesh3d(mesh: trimesh.Trimesh, rgba) -> rr.Mesh3D:
    """Rerun mesh with vertex normals, split at sharp edges so boxes and caps shade flat."""
    shaded = mesh.smooth_shaded if len(mesh.faces) > 0 else mesh
    return rr.Mesh3D(
        vertex_positions=np.asarray(shaded.vertices, np.float32),
        triangle_indices=np.asarray(shaded.faces, np.uint32),
        vertex_normals=np.asarray(shaded.vertex_normals, np.float32),
        albedo_factor=np.clip(np.round(np.asarray(rgba, float) * 255.0), 0, 255).astype(np.uint8),
    )


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, prefix: str) -> str:
    """Entity-path-safe name of a model object, or ``<prefix>_<id>`` when it has none."""
    name = mujoco.mj_id2name(model, obj, i)
    return rr.escape_entity_path_part(name) if name else f"{prefix}_{i}"


class GrowingPoints:
    """A growing list of 3D points stored as float32 (a line strip as Rerun stores it): appending is O(1)
    amortised and `points` is a view of the points so far, which later appends never change."""

    def __init__(self) -> None:
        self._points = np.empty((64, 3), np.float32)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, point: np.ndarray) -> None:
        if self._n == len(self._points):  # a new, larger array: views of the old one stay valid
            self._points = np.concatenate([self._points, np.empty_like(self._points)])
        self._points[self._n] = point
        self._n += 1

    def points(self) -> np.ndarray:
        """(n, 3) float32 view of the points so far."""
        return self._points[: self._n]


def _plane_outline(width_m: float, depth_m: float) -> np.ndarray:
    """(5, 3) closed outline of the image rectangle x ∈ [−w/2, w/2], y ∈ [0, depth] in {s}."""
    h = 0.5 * width_m
    return np.array([[-h, 0, 0], [h, 0, 0], [h, depth_m, 0], [-h, depth_m, 0], [-h, 0, 0]], np.float32)


def _error_panels(feature_set: FeatureSet) -> list[rrb.TimeSeriesView]:
    """One time-series panel per display unit of the feature errors (mm, deg, mm², dimensionless)."""
    by_unit: dict[str, list[tuple[str, str]]] = {}
    for entity, name, _, unit in error_series(feature_set):
        by_unit.setdefault(unit, []).append((entity, name))
    return [rrb.TimeSeriesView(name=f"{', '.join(n for _, n in items)} error{'s' if len(items) > 1 else ''}"
                               + (f" ({unit})" if unit else ""), contents=[f"/{e}" for e, _ in items])
            for unit, items in by_unit.items()]


@dataclass(frozen=True)
class CloseUp:
    """An orbital eye of a Rerun 3D view, in {w}, metres.

    Attributes:
        eye: (3,) the eye's position; target: (3,) the point it looks at and orbits around;
        up: (3,) the eye's up axis (world +z); radius_m: radius about `target` of the points it frames.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    radius_m: float

    def controls(self) -> rrb.EyeControls3D:
        """The blueprint's eye controls for this eye (orbital, so the user can still turn around the target)."""
        return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=self.eye, look_target=self.target,
                                 eye_up=self.up)


def close_up_points(organ_bounds_o: np.ndarray, wMo: np.ndarray, wMs: np.ndarray, image_width_m: float,
                    image_depth_m: float) -> np.ndarray:
    """(13, 3) points of {w} the close-up must show: the 8 corners of the organ's bounding box (`organ_bounds_o`
    (2, 3) in {o}, as `trimesh.Trimesh.bounds`) at wMo, the 4 corners of the image plane and the probe origin at wMs."""
    lo, hi = np.asarray(organ_bounds_o, float)
    corners_o = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    plane_s = _plane_outline(image_width_m, image_depth_m)[:4].astype(float)
    wMo, wMs = np.asarray(wMo, float), np.asarray(wMs, float)
    return np.vstack([corners_o @ wMo[:3, :3].T + wMo[:3, 3], plane_s @ wMs[:3, :3].T + wMs[:3, 3], wMs[:3, 3]])


def eye_direction(wRs: np.ndarray, away_w: np.ndarray) -> np.ndarray:
    """(3,) unit direction from the target to the eye, for a probe orientation wRs (3, 3).

    Mostly along the image plane's normal z_s (the contours are seen face on), tilted towards the probe's back
    −y_s by `EYE_ELEVATION` (the probe is seen above the plane) and along x_s by `EYE_SIDEWAYS`. The signs of z_s
    and x_s are those pointing along `away_w` (3,) (from the arm's base to the organ), so the eye is on the far side
    of the organ from the arm and the arm does not hide it; a zero component takes +.
    """
    x_s, y_s, z_s = np.asarray(wRs, float).T
    away = np.asarray(away_w, float)
    normal = z_s if z_s @ away >= 0 else -z_s
    lateral = x_s if x_s @ away >= 0 else -x_s
    d = normal - EYE_ELEVATION * y_s + EYE_SIDEWAYS * lateral
    return d / np.linalg.norm(d)


def fit_distance(points: np.ndarray, target: np.ndarray, direction: np.ndarray, fov_y_deg: float = FOV_Y_DEG) -> float:
    """Least distance d of an eye at target + d·direction whose cone of half-angle fov/2 about the line of sight
    holds every point (N, 3).

    A point p at a = (p − target)·u along the unit direction u and b = ‖p − target − a·u‖ off the axis is in the
    cone when b ≤ (d − a)·tan(fov/2): d = max over the points of a + b / tan(fov/2) (and at least 0).
    """
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    rel = np.asarray(points, float) - np.asarray(target, float)
    a = rel @ u
    b = np.linalg.norm(rel - np.outer(a, u), axis=1)
    return max(float(np.max(a + b / np.tan(0.5 * np.deg2rad(fov_y_deg)))), 0.0)


def close_up(organ_bounds_o: np.ndarray, wMo: np.ndarray, wMs: np.ndarray, image_width_m: float,
             image_depth_m: float, *, base_w: np.ndarray | None = None, fov_y_deg: float = FOV_Y_DEG) -> CloseUp:
    """The eye of the 3D close-up: looking at the organ centre from the side of the probe pose wMs (4, 4).

    The target is the centre of the organ's bounding box at wMo (4, 4); the eye is along `eye_direction` at
    `CLOSE_UP_MARGIN` times the `fit_distance` of `close_up_points` (the vertical field of view is the narrow one
    of a view wider than tall). base_w (3,): the arm's base in {w} (default the world origin).
    """
    lo, hi = np.asarray(organ_bounds_o, float)
    wMo = np.asarray(wMo, float)
    target = wMo[:3, :3] @ (0.5 * (lo + hi)) + wMo[:3, 3]
    points = close_up_points(organ_bounds_o, wMo, wMs, image_width_m, image_depth_m)
    away = target - (np.zeros(3) if base_w is None else np.asarray(base_w, float))
    away[2] = 0.0
    direction = eye_direction(np.asarray(wMs, float)[:3, :3], away)
    distance = CLOSE_UP_MARGIN * fit_distance(points, target, direction, fov_y_deg)
    radius = float(np.max(np.linalg.norm(points - target, axis=1)))
    return CloseUp(target + distance * direction, target, np.array([0.0, 0.0, 1.0]), radius)


def _servo_panels(label: RunLabel | None, interaction_error: bool) -> list[rrb.TimeSeriesView]:
    """Error norm, cond(L̂) and, when the run computes it, the L̂ error against the exact L."""
    model = f" {label.interaction}" if label is not None else ""
    panels = [rrb.TimeSeriesView(name="scaled error norm", contents=f"/{ERROR_NORM}"),
              rrb.TimeSeriesView(name=f"cond({L_HAT}{model})", contents=f"/{CONDITION}")]
    if interaction_error:
        panels.append(rrb.TimeSeriesView(name=f"{L_HAT}{model} error vs exact L", contents=f"/{INTERACTION_ERROR}"))
    return panels


def _spatial_views(image_width_m: float, image_depth_m: float, label: RunLabel | None, bmode: bool,
                   eye: CloseUp | None) -> rrb.Vertical:
    """The 3D close-up above the image plane (mm) and the whole arm side by side."""
    h = 0.5 * image_width_m * MM
    bounds = rrb.VisualBounds2D(x_range=[-1.05 * h, 1.05 * h], y_range=[-0.05 * h, image_depth_m * MM * 1.05])
    setup = label.setup_text(L_HAT) if label is not None else "probe, image plane, organ"
    image = "B-mode" if bmode else "exact section"
    return rrb.Vertical(
        rrb.Spatial3DView(origin=WORLD, name=f"3D: {setup}",
                          eye_controls=None if eye is None else eye.controls()),
        rrb.Horizontal(
            rrb.Spatial2DView(origin=IMAGE, name=f"Image (mm, {image}): current green, desired red",
                              visual_bounds=bounds,
                              contents=["$origin/**"] if bmode else ["$origin/**", f"- /{IMAGE_BMODE}"]),
            rrb.Spatial3DView(origin=WORLD, name="Whole arm (m)"),
            column_shares=[3, 2],
        ),
        row_shares=[3, 2],
    )


def make_blueprint(image_width_m: float, image_depth_m: float, feature_set: FeatureSet | None = None, *,
                   label: RunLabel | None = None, interaction_error: bool = True, bmode: bool = False,
                   eye: CloseUp | None = None) -> rrb.Blueprint:
    """Layout: on the left the 3D close-up (eye `eye`, or Rerun's automatic one), the image plane (mm) and the whole
    arm; on the right the time series: the feature errors of `feature_set` (default the paper's five) by unit, the
    error norm, cond(L̂), the L̂ error vs the exact L (only if `interaction_error`: the run computes it), the twists
    and the joints. `label` names the L̂ model, the feature set and the imaging mode in the titles; `bmode`: the run
    has B-mode images (else the image plane shows the exact section only)."""
    right = rrb.Vertical(
        rrb.Horizontal(*_error_panels(feature_set or PaperFeatures())),
        rrb.Horizontal(*_servo_panels(label, interaction_error)),
        rrb.Horizontal(
            rrb.TimeSeriesView(name="twist v (mm/s): commanded, measured (light)",
                               contents=[f"/{TWIST_CMD_LINEAR}", f"/{TWIST_MEAS_LINEAR}"]),
            rrb.TimeSeriesView(name="twist ω (deg/s): commanded, measured (light)",
                               contents=[f"/{TWIST_CMD_ANGULAR}", f"/{TWIST_MEAS_ANGULAR}"]),
        ),
        rrb.TimeSeriesView(name="joint angles (deg)", contents=f"/{JOINTS}"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(_spatial_views(image_width_m, image_depth_m, label, bmode, eye), right, column_shares=[1, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
    )


def _checked_arguments(image_width_m: float, image_depth_m: float, contour_star: np.ndarray) -> np.ndarray:
    """The desired contour as an (M ≥ 3, 2) float array; raises `RecordError` for a bad image size or contour."""
    if image_width_m <= 0 or image_depth_m <= 0:
        raise RecordError(f"image size must be positive, got {image_width_m} x {image_depth_m} m")
    contour_star = np.asarray(contour_star, float)
    if contour_star.ndim != 2 or contour_star.shape[1] != 2 or len(contour_star) < 3:
        raise RecordError(f"contour_star must be (M ≥ 3, 2), got shape {contour_star.shape}")
    return contour_star


def _centroid_index(names: Sequence[str]) -> list[int] | None:
    """Indices of (xg, yg) in a feature set's names, or None when it has not both."""
    return [names.index("xg"), names.index("yg")] if {"xg", "yg"} <= set(names) else None


def _recording_name(scene_name: str, label: RunLabel | None) -> str:
    """The scene's name, with the overrides in parentheses when there are any."""
    return scene_name if label is None or not label.overrides else f"{scene_name} ({label.overrides_text})"


class Recorder:
    """Writes one run to a Rerun ``.rrd`` file (static scene at construction, then `log_frame`).

    Args:
        path: output ``.rrd`` file (parent directories are created).
        model: the MuJoCo model; its visual geoms (groups 0–2) are logged once, per body.
        organ_mesh: organ surface in {o}, metres.
        image_width_m: lateral extent of the image, x ∈ [−w/2, w/2] in {s}.
        image_depth_m: depth of the image, y ∈ [0, depth] in {s}.
        contour_star: (M, 2) desired section contour in {s}, metres.
        s_star: (k,) desired features of `feature_set`, SI.
        scene_name: recording name.
        bmode_image_size: (H, W, pixel_m) of the B-mode images, or None (then, if images do
            come, the pixel size is taken as image_width_m / W).
        wMs_star: (4, 4) desired probe pose in {w}, or None to skip the desired pose in 3D.
        joint_names: names of the entries of `FrameRecord.q` (default: the model's hinge and
            slide joints, in order).
        path_resolution_m: the probe path gets a new point when the probe origin moved at least
            this much since the last one (keeps the per-frame path log short).
        image_jpeg_quality: JPEG-compress B-mode images at this quality (1–100); None logs raw
            pixels.
        flush_every, flush_interval_s: send the kept frames (poses, contours, probe path, time series and B-mode
            images) when this many frames are kept or this many wall seconds passed since the last send, whichever
            comes first, or when the kept images hold `IMAGE_SEND_BYTES` (a live viewer lags by as much); everything
            is sent on `close` (which the command line's signal handling reaches: only a SIGKILL loses the frames
            kept since the last send). Keeping a frame costs ~5 µs (and a copy of its image); a send costs
            ~0.2–0.4 ms per entity (two dozen entities) plus ~20 µs per frame, so sending rarely is what makes
            recording cheap.
        spawn: also stream to a Rerun viewer spawned for the purpose (needs the ``rerun``
            executable and a display). Off by default: the recorder is headless.
        application_id: Rerun application id.
        feature_set: the run's feature set (names and units of the error series); default the paper's.
        wMo: (4, 4) the organ's pose in {w} at the start: with `wMs_star`, aims the 3D close-up (`close_up`) at the
            organ from the desired probe pose; without it, the close-up looks at the desired image plane's centre.
        label: what produced the run (`RunLabel`: L̂ model, feature set, imaging mode, overrides), for the titles
            and the recording's name.
        interaction_error: the run computes the L̂ error against the exact L
            (`usvs.sim.experiment.Experiment.scores_interaction`); without it the recording has no such panel.
    """

    def __init__(
        self,
        path: Path,
        *,
        model: mujoco.MjModel,
        organ_mesh: trimesh.Trimesh,
        image_width_m: float,
        image_depth_m: float,
        contour_star: np.ndarray,
        s_star: np.ndarray,
        scene_name: str,
        bmode_image_size: tuple[int, int, float] | None = None,
        wMs_star: np.ndarray | None = None,
        joint_names: Sequence[str] | None = None,
        path_resolution_m: float = 5e-4,
        image_jpeg_quality: int | None = None,
        flush_every: int = 500,
        flush_interval_s: float = 0.5,
        spawn: bool = False,
        application_id: str = "usvs",
        feature_set: FeatureSet | None = None,
        wMo: np.ndarray | None = None,
        label: RunLabel | None = None,
        interaction_error: bool = True,
    ) -> None:
        contour_star = _checked_arguments(image_width_m, image_depth_m, contour_star)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._model = model
        self._width, self._depth = float(image_width_m), float(image_depth_m)
        self._bmode = bmode_image_size
        self._path_resolution = float(path_resolution_m)
        self._jpeg_quality = image_jpeg_quality
        self._closed = False
        self._flush_every = max(1, int(flush_every))
        self._flush_interval_s = float(flush_interval_s)
        self._next_send = time.perf_counter() + self._flush_interval_s
        self._frames: list[tuple[FrameRecord, np.ndarray, np.ndarray]] = []
        self._images: list[tuple[int, np.ndarray]] = []
        self._image_bytes = 0
        self._buffer = ColumnBuffer()
        self._image_placed = False
        self._last_wMo: np.ndarray | None = None
        self._last_wMo_seen: np.ndarray | None = None
        self._path = GrowingPoints()
        self._path_last: np.ndarray | None = None
        feature_set = feature_set or PaperFeatures()
        self._error_series = error_series(feature_set)
        self._centroid_index = _centroid_index(feature_set.names)

        eye = self._close_up(organ_mesh, wMo, wMs_star)
        blueprint = make_blueprint(self._width, self._depth, feature_set, label=label,
                                   interaction_error=interaction_error, bmode=self._bmode is not None, eye=eye)
        self._rec = self._open_stream(application_id, spawn, blueprint, _recording_name(scene_name, label))
        self._log_robot_static()
        self._log_static_scene(organ_mesh, contour_star, np.asarray(s_star, float), wMs_star)
        self._log_series_styles(joint_names)

    def _open_stream(self, application_id: str, spawn: bool, blueprint, name: str) -> rr.RecordingStream:
        """The Rerun stream on sim_time only, saving to `self.path` (and to a spawned viewer with `spawn`), with
        the blueprint and the recording's name sent."""
        rec = rr.RecordingStream(application_id, send_properties=True)
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        if spawn:
            rec.spawn(connect=False)
            rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(self.path)))
        else:
            rec.save(self.path)
        rec.send_blueprint(blueprint)
        rec.send_recording_name(name)
        return rec

    # ----------------------------------------------------------------------------- static

    def _close_up(self, organ_mesh: trimesh.Trimesh, wMo: np.ndarray | None,
                  wMs_star: np.ndarray | None) -> CloseUp | None:
        """The close-up's eye from the desired probe pose (None without one: Rerun frames the scene itself)."""
        if wMs_star is None:
            return None
        bounds = organ_mesh.bounds
        if wMo is None:  # no organ pose: aim at the desired image plane's centre instead
            bounds, wMo = np.array([[-0.5 * self._width, 0.0, 0.0], [0.5 * self._width, self._depth, 0.0]]), wMs_star
        return close_up(bounds, wMo, wMs_star, self._width, self._depth, base_w=self._arm_base())

    def _arm_base(self) -> np.ndarray | None:
        """(3,) position in {w} of the root body of the first joint's chain (the arm's base), or None."""
        if self._model.njnt == 0:
            return None
        root = int(self._model.body_rootid[int(self._model.jnt_bodyid[0])])
        return np.array(self._model.body_pos[root], float)

    def _log_robot_static(self) -> None:
        """Visual geoms as static meshes under ``world/robot/<body>``; poses of fixed bodies."""
        model, log = self._model, self._rec.log
        log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        by_body: dict[int, list[int]] = {}
        for g in visual_geoms(model):
            body = int(model.geom_bodyid[g])
            if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) == ORGAN_BODY:
                continue  # the organ is logged on its own, under world/organ
            by_body.setdefault(body, []).append(g)
        body_names = {b: _name(model, mujoco.mjtObj.mjOBJ_BODY, b, "body") for b in by_body}
        if len(set(body_names.values())) != len(body_names):  # duplicate names: disambiguate by id
            body_names = {b: f"{n}_{b}" for b, n in body_names.items()}
        data0 = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data0)
        self._moving_bodies: list[tuple[int, str]] = []
        for b, geoms in by_body.items():
            entity = f"{ROBOT}/{body_names[b]}"
            for g in geoms:
                mesh = geom_trimesh(model, g)
                if mesh is None:
                    continue
                log(f"{entity}/{_name(model, mujoco.mjtObj.mjOBJ_GEOM, g, 'geom')}",
                    _mesh3d(mesh, _geom_rgba(model, g)), static=True)
            moving = int(model.body_weldid[b]) != 0 or int(model.body_mocapid[b]) >= 0
            if moving:
                self._moving_bodies.append((b, entity))
            else:
                log(entity, rr.Transform3D(translation=data0.xpos[b], mat3x3=data0.xmat[b].reshape(3, 3)),
                    static=True)
        self._moving_ids = np.array([b for b, _ in self._moving_bodies], int)
        self._moving_entities = [entity for _, entity in self._moving_bodies]

    def _log_static_scene(self, organ_mesh: trimesh.Trimesh, contour_star: np.ndarray,
                          s_star: np.ndarray, wMs_star: np.ndarray | None) -> None:
        """Organ mesh, probe axes and image plane, desired contour (2D, and 3D at wMs_star)."""
        log = self._rec.log
        log(ORGAN_MESH, _mesh3d(organ_mesh, np.array(ORGAN_COLOR) / 255.0), static=True)
        log(PROBE, rr.TransformAxes3D(axis_length=0.3 * self._width), static=True)
        h = 0.5 * self._width
        quad = np.array([[-h, 0, 0], [h, 0, 0], [h, self._depth, 0], [-h, self._depth, 0]], np.float32)
        log(PROBE_PLANE, rr.Mesh3D(vertex_positions=quad, triangle_indices=[[0, 1, 2], [0, 2, 3]],
                                   vertex_normals=[[0, 0, 1]] * 4, albedo_factor=PLANE_COLOR,
                                   face_rendering=rr.components.MeshFaceRendering.DoubleSided), static=True)
        outline = _plane_outline(self._width, self._depth)
        log(PROBE_PLANE_EDGE, rr.LineStrips3D([outline], colors=[PLANE_COLOR[:3]], radii=[2e-4]), static=True)
        star_in_image, star_3d = closed_contour_strips([contour_star], MM)  # (mm, 2D), (m, 3D at z = 0)
        if wMs_star is not None:
            wMs_star = np.asarray(wMs_star, float)
            log(PROBE_STAR, rr.Transform3D(translation=wMs_star[:3, 3], mat3x3=wMs_star[:3, :3]), static=True)
            log(PROBE_STAR, rr.TransformAxes3D(axis_length=0.2 * self._width), static=True)
            log(PROBE_STAR_PLANE_EDGE, rr.LineStrips3D([outline], colors=[DESIRED_COLOR], radii=[1.5e-4]),
                static=True)
            log(PROBE_STAR_CONTOUR, rr.LineStrips3D(star_3d, colors=[DESIRED_COLOR], radii=[CONTOUR_RADIUS_3D_M]),
                static=True)
        # Image plane (mm): border, desired contour and centroid.
        log(IMAGE_BORDER, rr.LineStrips2D([outline[:, :2] * MM], colors=[(150, 150, 150)], radii=[0.15],
                                          draw_order=10.0), static=True)
        log(IMAGE_CONTOUR_STAR, rr.LineStrips2D(star_in_image, colors=[DESIRED_COLOR], radii=[DESIRED_RADIUS_MM],
                                                draw_order=20.0), static=True)
        centroid_star = self._centroid(s_star)
        if centroid_star is not None:
            log(IMAGE_CENTROID_STAR, rr.Points2D([centroid_star * MM], colors=[DESIRED_COLOR], radii=[0.8],
                                                 draw_order=21.0), static=True)
        # Styles of the per-frame entities, static so that each frame only carries its geometry.
        log(PROBE_CONTOUR, rr.LineStrips3D.from_fields(colors=[CURRENT_COLOR], radii=[CONTOUR_RADIUS_3D_M]),
            static=True)
        log(PROBE_PATH, rr.LineStrips3D.from_fields(colors=[PATH_COLOR], radii=[3e-4]), static=True)
        log(IMAGE_CONTOUR, rr.LineStrips2D.from_fields(colors=[CURRENT_COLOR], radii=[CURRENT_RADIUS_MM],
                                                       draw_order=30.0),
            static=True)
        log(IMAGE_CENTROID, rr.Points2D.from_fields(colors=[CURRENT_COLOR], radii=[0.8], draw_order=31.0),
            static=True)
        if self._bmode is not None:  # geometric runs have no image entity
            self._place_image(int(self._bmode[1]), float(self._bmode[2]))

    def _centroid(self, s: np.ndarray) -> np.ndarray | None:
        """(xg, yg) (2,) m from a feature vector, when the set has them and they are finite."""
        if self._centroid_index is None:
            return None
        xy = np.asarray(s, float)[self._centroid_index]
        return xy if np.all(np.isfinite(xy)) else None

    def _place_image(self, width_px: int, pixel_m: float) -> None:
        """The image's draw order (below the contours) and placement in the image plane (mm)."""
        translation, scale = bmode_image_transform(width_px, pixel_m)
        self._rec.log(IMAGE_BMODE, rr.Image.from_fields(draw_order=0.0), static=True)
        self._rec.log(IMAGE_BMODE, rr.Transform3D(translation=translation, scale=[scale, scale, 1.0]),
                      static=True)
        self._image_placed = True

    def _log_series_styles(self, joint_names: Sequence[str] | None) -> None:
        """Static names and colours of the time series."""
        log = self._rec.log
        for k, (entity, name, _, unit) in enumerate(self._error_series):
            label = f"{name} error ({unit})" if unit else f"{name} error"
            log(entity, rr.SeriesLines(names=[label], colors=[ERROR_COLORS[k % len(ERROR_COLORS)]]), static=True)
        log(ERROR_NORM, rr.SeriesLines(names=["‖(s − s*)/SCALE‖"], colors=[(30, 30, 30)]), static=True)
        log(CONDITION, rr.SeriesLines(names=[f"cond({L_HAT})"], colors=[(120, 120, 120)]), static=True)
        log(INTERACTION_ERROR, rr.SeriesLines(names=[f"‖{L_HAT} − L‖/‖L‖ (scaled rows)"], colors=[(200, 90, 30)]),
            static=True)
        for entity, names, cols in (
            (TWIST_CMD_LINEAR, ["vx", "vy", "vz"], XYZ_COLORS),
            (TWIST_CMD_ANGULAR, ["ωx", "ωy", "ωz"], XYZ_COLORS),
            (TWIST_MEAS_LINEAR, ["vx measured", "vy measured", "vz measured"], XYZ_COLORS_LIGHT),
            (TWIST_MEAS_ANGULAR, ["ωx measured", "ωy measured", "ωz measured"], XYZ_COLORS_LIGHT),
        ):
            log(entity, rr.SeriesLines(names=names, colors=list(cols)), static=True)
        if joint_names is None:
            kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
            joint_names = [_name(self._model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint")
                           for j in range(self._model.njnt) if int(self._model.jnt_type[j]) in kinds]
        log(JOINTS, rr.SeriesLines(names=list(joint_names)), static=True)

    # ----------------------------------------------------------------------------- per frame

    def log_frame(self, rec: FrameRecord, data: mujoco.MjData) -> None:
        """Log one image frame at ``sim_time = rec.t``: body poses from `data` (xpos, xquat),
        probe and organ poses, contours, image, probe path and the time series.

        The frame is kept as it is (its arrays are not copied: a `FrameRecord` is not changed once made) with a
        copy of the body poses, and sent with the frames before it as columns, one send per entity (every
        `flush_every` frames, `IMAGE_SEND_BYTES` of images or `flush_interval_s` wall seconds, and on `close`).
        """
        if self._closed:
            raise RecordError(f"recorder for {self.path} is closed")
        # One append per frame: an interruption lands before or after it, never between a frame and its bodies.
        self._frames.append((rec, data.xpos.copy(), data.xquat.copy()))
        t = nanos(rec.t)
        self._log_organ_and_path(rec, t)
        if rec.image is not None:
            self._log_image(rec.image, t)
        if (len(self._frames) >= self._flush_every or self._image_bytes >= IMAGE_SEND_BYTES
                or time.perf_counter() >= self._next_send):
            self._send()

    def _log_organ_and_path(self, rec: FrameRecord, t: int) -> None:
        """The organ's pose when it moved, and the probe path when the probe origin moved `path_resolution_m`."""
        if rec.wMo is not self._last_wMo_seen:  # the loop passes the same array while the organ stays put
            self._last_wMo_seen = rec.wMo
            if self._last_wMo is None or not np.array_equal(rec.wMo, self._last_wMo):
                self._buffer.pose(ORGAN, t, rec.wMo[:3, 3], rec.wMo[:3, :3])
                self._last_wMo = np.array(rec.wMo, float)
        origin = np.array(rec.wMs[:3, 3], float)
        last = self._path_last
        if last is not None:
            step = origin - last
            if math.sqrt(step.dot(step)) < self._path_resolution:  # np.linalg.norm's own arithmetic
                return
        self._path_last = origin
        self._path.append(origin)
        if len(self._path) >= 2:  # the whole path so far, each time it grows
            self._buffer.batch(PROBE_PATH, t, "strips3", self._path.points())

    def _log_image(self, image: np.ndarray, t: int) -> None:
        """The B-mode image at sim_time t (ns): a copy kept for the next send, or JPEG-compressed and logged at once."""
        if not self._image_placed:  # images without a declared size: the pixel spans the width
            self._place_image(image.shape[1], self._width / image.shape[1])
        if self._jpeg_quality:
            self._rec.set_time(TIMELINE, duration=np.timedelta64(t, "ns"))
            image = rr.Image(np.ascontiguousarray(image), color_model="L")
            self._rec.log(IMAGE_BMODE, image.compress(self._jpeg_quality))
            return
        kept = np.array(image, order="C")  # a copy: the imaging may reuse its array
        self._images.append((t, kept))
        self._image_bytes += kept.nbytes

    def _send(self) -> None:
        """Send the frames kept since the last send and the buffered rows, whole (`uninterrupted`). Each list is
        emptied once its own send succeeded: a failed send keeps what it did not send for the next one."""
        with uninterrupted():
            if self._frames:
                self._send_frames(self._frames)
                self._frames = []
            if self._images:
                send_grey_images(self._rec, IMAGE_BMODE, np.array([t for t, _ in self._images], np.int64),
                                 [image for _, image in self._images])
                self._images, self._image_bytes = [], 0
            self._buffer.send(self._rec)
        self._next_send = time.perf_counter() + self._flush_interval_s

    def _send_frames(self, frames: list[tuple[FrameRecord, np.ndarray, np.ndarray]]) -> None:
        """The per-frame entities of n frames, one column send each: poses, the section and the time series."""
        records = [rec for rec, _, _ in frames]
        times = nanos_array([rec.t for rec in records])
        send = self._rec.send_columns
        index = [time_column(times)]
        if len(self._moving_ids):  # MuJoCo's body poses, wxyz quaternions as Rerun's xyzw
            xpos = np.array([x for _, x, _ in frames])[:, self._moving_ids]  # (n, b, 3)
            xquat = np.array([x for _, _, x in frames])[:, self._moving_ids][:, :, [1, 2, 3, 0]]  # (n, b, 4)
            for k, entity in enumerate(self._moving_entities):
                send(entity, indexes=index, columns=rr.Transform3D.columns(
                    translation=np.ascontiguousarray(xpos[:, k]), quaternion=np.ascontiguousarray(xquat[:, k])))
        wMs = np.array([rec.wMs for rec in records], float)  # (n, 4, 4)
        send(PROBE, indexes=index, columns=rr.Transform3D.columns(translation=wMs[:, :3, 3],
                                                                  mat3x3=mat3x3_arrow(wMs[:, :3, :3])))
        self._send_section(records, times)
        self._send_series(records, times, index[0])

    def _send_section(self, records: list[FrameRecord], times: np.ndarray) -> None:
        """The contour in 3D and in the image plane (mm) and its centroid; an empty row where the section is lost."""
        rows = [rec.contour if rec.contour is not None and len(rec.contour) >= 2 else None for rec in records]
        found = [c for c in rows if c is not None]
        in_image, in_3d = closed_contour_strips(found, MM) if found else (None, None)
        send_batches(self._rec, PROBE_CONTOUR, times, "strips3", rows, in_3d)
        send_batches(self._rec, IMAGE_CONTOUR, times, "strips2", rows, in_image)
        centroids: list[np.ndarray | None] = [None] * len(records)
        points = None
        if self._centroid_index is not None and found:
            xy = np.array([rec.s for rec in records], float)[:, self._centroid_index] * MM  # (n, 2) mm
            visible = np.isfinite(xy).all(axis=1) & np.array([c is not None for c in rows])
            centroids = [p if v else None for p, v in zip(xy, visible.tolist(), strict=True)]
            points = xy[visible].astype(np.float32)
        send_batches(self._rec, IMAGE_CENTROID, times, "points2", centroids, points)

    def _send_series(self, records: list[FrameRecord], times: np.ndarray, index: rr.TimeColumn) -> None:
        """Feature errors (display units), error norm, cond(L̂), L̂ error, twists (mm/s, deg/s), joints (deg);
        index: the `time_column` of `times`."""
        errors = np.array([r.error for r in records], float).reshape(len(records), -1)  # (n, k)
        twist = np.array([r.twist for r in records], float)  # (n, 6)
        meas = np.array([r.measured_twist for r in records], float)
        series = [(entity, errors[:, k] * factor) for k, (entity, _, factor, _) in enumerate(self._error_series)]
        series += [
            (ERROR_NORM, np.array([r.error_norm for r in records], float)),
            (CONDITION, np.array([r.condition for r in records], float)),
            (INTERACTION_ERROR, np.array([r.interaction_error for r in records], float)),
            (TWIST_CMD_LINEAR, twist[:, :3] * MM),
            (TWIST_CMD_ANGULAR, np.rad2deg(twist[:, 3:])),
            (TWIST_MEAS_LINEAR, meas[:, :3] * MM),
            (TWIST_MEAS_ANGULAR, np.rad2deg(meas[:, 3:])),
            (JOINTS, np.rad2deg(np.array([r.q for r in records], float))),
        ]
        for entity, values in series:
            send_scalars(self._rec, entity, times, values, index)

    # ----------------------------------------------------------------------------- closing

    def sync(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Wait until everything logged so far is in the file.

        Raises:
            RecordError: the file sink failed (a full disk, a file size limit) or did not finish within
                `timeout_s` (a sink stuck on a failed write never finishes).
        """
        try:
            self._rec.flush(timeout_sec=timeout_s)
        except RuntimeError as err:  # Rerun: "File-writer thread shut down prematurely", or the timeout
            raise RecordError(f"{self.path}: the recording cannot be written (is the disk full?): {err}") from None

    def close(self) -> None:
        """Send the kept frames and buffered columns, flush everything to the file (`sync`) and close the sinks
        (idempotent). The flush and the closing happen even when the send fails (the file then holds, whole, what
        was sent before), and the send's error is raised after them."""
        if self._closed:
            return
        self._closed = True
        try:
            self._send()
        finally:
            try:
                self.sync()
            finally:
                self._rec.disconnect()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close; when the block raised, a failure to close is noted on the block's exception (which goes on), not
        raised in its place."""
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except Exception as err:
            exc.add_note(f"and closing the recording {self.path} failed: {type(err).__name__}: {err}")
