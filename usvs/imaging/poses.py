"""Probe poses a person can write: look-at, the organ's principal frame, and suggested desired/initial poses.

All poses are oMs (4, 4): the probe frame {s} in the organ frame {o}, metres (docs/design.md): x lateral
in the image, y depth (the viewing direction), image plane z = 0, the probe face at the origin of {s}.

- `look_at`: the probe face position, the viewing direction and the image x direction, in {o};
- `principal_frame`: the organ's centre of volume and principal axes, largest first, with a sign
  convention (each of the first two axes points towards the organ's longer tail; the third completes a
  right-handed frame);
- `pose_from_principal`: a pose relative to that frame ("look along +middle with image x along +major,
  the centre 6 cm deep, then tilt 10° about the image x axis, about the centre");
- `suggest_poses`: a desired pose whose section fits the image with a well-conditioned six-feature L̂,
  and an initial pose a given distance and angle away whose section fits too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from usvs.errors import UsvsError
from usvs.geometry import inverse, make_pose, pose_from_rotvec
from usvs.imaging.section import Section, leaves_field_of_view, section_loops
from usvs.vision.feature_set import PaperChiFeatures

if TYPE_CHECKING:  # trimesh (half a second at import) only for mesh files; a generated organ is an OrganMesh
    import trimesh

#: Axis names of `principal_frame`, in its order (largest spread first).
AXIS_NAMES = ("major", "middle", "minor")
#: Columns of the twist in units of 1 mm and 1° for condition numbers (as `usvs.analysis.conditioning`).
TWIST_UNITS = np.array([1e-3] * 3 + [math.radians(1.0)] * 3)
_SIGN_TOLERANCE = 1e-3  # |skewness| below this (dimensionless) leaves an axis sign to the fallback rule


class PoseError(UsvsError, ValueError):
    """A pose that cannot be built (zero or parallel directions, an unknown axis, no pose that fits)."""


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise PoseError(f"{what} must be a non-zero finite 3-vector, got {v.tolist()}")
    return v / n


def look_at(face_position, view_direction, image_x_direction) -> np.ndarray:
    """oMs (4, 4) of a probe whose face is at face_position (3,) m in {o}, looking along view_direction (3,).

    The image depth axis y of {s} is the unit view direction; the lateral axis x is image_x_direction made
    orthogonal to it (Gram–Schmidt); z = x × y (right-handed), the normal of the image plane.

    Raises:
        PoseError: a zero direction, or an image x direction parallel to the view direction.
    """
    y = _unit(view_direction, "view_direction")
    x_raw = _unit(image_x_direction, "image_x_direction")
    x = x_raw - (x_raw @ y) * y
    if np.linalg.norm(x) < 1e-6:
        raise PoseError("image_x_direction is parallel to view_direction: the image plane is undefined")
    x /= np.linalg.norm(x)
    return make_pose(np.column_stack([x, y, np.cross(x, y)]), np.asarray(face_position, dtype=float))


def _third_moments(mesh: trimesh.Trimesh, centre: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """∫_V (uₖ·(p − c))³ dV (3,) m⁶ for the columns uₖ of axes (3, 3), exact for a closed mesh.

    Each face and the centre form a signed tetrahedron of volume V_f; for a linear L with vertex values
    (L1, L2, L3, 0), ∫ L³ dV = V_f/20 · h₃(L1, L2, L3) (h₃: the complete homogeneous polynomial of degree 3).
    """
    tri = np.asarray(mesh.triangles, dtype=float) - centre  # (F, 3 vertices, 3)
    volumes = np.linalg.det(tri) / 6.0  # (F,)
    L = tri @ axes  # (F, 3 vertices, 3 axes)
    a, b, c = L[:, 0], L[:, 1], L[:, 2]
    h3 = a**3 + b**3 + c**3 + a * a * (b + c) + b * b * (a + c) + c * c * (a + b) + a * b * c
    return (volumes[:, None] * h3).sum(axis=0) / 20.0


def principal_frame(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,) m, axes (3, 3)) of a closed mesh in {o}: centre of volume and principal axes as columns.

    Columns are the eigenvectors of the second-moment tensor ∫ (p − c)(p − c)ᵀ dV, largest spread first
    (major, middle, minor). Signs: axes 0 and 1 point where the third moment ∫ (u·(p − c))³ dV is positive
    (towards the longer tail of the organ); when that skewness is below 1e-3 (a near-symmetric shape) the
    axis's largest-magnitude component is made positive instead. Axis 2 = axis 0 × axis 1, so the columns
    form a rotation: the pose of the principal frame in {o} is make_pose(axes, centre).
    """
    centre = np.asarray(mesh.center_mass, dtype=float)
    inertia = np.asarray(mesh.moment_inertia, dtype=float)  # at the centre of mass, unit density
    second = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    values, vectors = np.linalg.eigh(second)
    order = np.argsort(values)[::-1]
    values, axes = values[order], vectors[:, order].copy()
    volume = abs(float(mesh.volume))
    skew = _third_moments(mesh, centre, axes) / (volume * np.maximum(values / volume, 1e-30) ** 1.5)  # m₃ / (V·σ³)
    for k in range(2):
        sign = skew[k] if abs(skew[k]) > _SIGN_TOLERANCE else axes[np.argmax(np.abs(axes[:, k])), k]
        axes[:, k] *= 1.0 if sign > 0 else -1.0
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    return centre, axes


def principal_axis(axes: np.ndarray, name: str) -> np.ndarray:
    """The unit axis (3,) named "+major", "-middle", "minor" (sign optional, + by default) among axes (3, 3)."""
    sign = -1.0 if name.startswith("-") else 1.0
    key = name.lstrip("+-")
    if key not in AXIS_NAMES:
        raise PoseError(f"unknown principal axis {name!r}: use ±major, ±middle or ±minor")
    return sign * axes[:, AXIS_NAMES.index(key)]


def pose_from_principal(mesh: trimesh.Trimesh, view: str = "+middle", image_x: str = "+major", depth_m: float = 0.06,
                        offset_m=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """oMs (4, 4) relative to the organ's principal frame (`principal_frame`).

    The probe looks along the principal axis `view` with image x along `image_x` (names as in
    `principal_axis`), its face depth_m (m) before the centre, so the centre of volume is imaged at
    (0, depth_m): oMs₀. Then it turns about the centre by the θu rotation rotation_deg (degrees, in the probe
    frame: [20, 0, 0] tilts the image plane 20° about its x axis, [0, 30, 0] turns it 30° about the view
    axis), so that the centre stays imaged at (0, depth_m), and moves by offset_m (m) in the turned probe frame
    (x: lateral, y: depth, z: the plane off the centre): oMs = oMs₀·C·R·C⁻¹·T(offset_m), C = T(0, depth_m, 0).
    """
    centre, axes = principal_frame(mesh)
    return pose_in_principal_frame(centre, axes, view, image_x, depth_m, offset_m, rotation_deg)


def pose_in_principal_frame(centre: np.ndarray, axes: np.ndarray, view: str = "+middle", image_x: str = "+major",
                            depth_m: float = 0.06, offset_m=(0.0, 0.0, 0.0),
                            rotation_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """oMs (4, 4) of `pose_from_principal` from the principal frame itself: centre (3,) m and axes (3, 3) (columns
    major, middle, minor) in {o}, as `principal_frame` returns them.

    Raises:
        PoseError: an unknown axis name, or `view` and `image_x` along the same axis.
    """
    v = principal_axis(axes, view)
    x = principal_axis(axes, image_x)
    if abs(float(v @ x)) > 0.5:
        raise PoseError(f"image_x {image_x!r} is along the view axis {view!r}: choose another principal axis")
    oMs0 = look_at(np.asarray(centre, float) - depth_m * v, v, x)
    about_centre = make_pose(None, (0.0, depth_m, 0.0))
    turn = pose_from_rotvec(np.zeros(3), np.deg2rad(np.asarray(rotation_deg, float)))
    return oMs0 @ about_centre @ turn @ inverse(about_centre) @ make_pose(None, np.asarray(offset_m, float))


@dataclass(frozen=True)
class SuggestedPoses:
    """A desired and an initial probe pose for a mesh (`suggest_poses`).

    desired, initial: oMs (4, 4); condition: cond(diag(1/scale)·L·diag(1 mm, 1°)) of the six-feature L
    (paper_chi, exact boundary form) at the desired pose; desired_section, initial_section: their cuts
    (one loop each, inside the image); offset_m, offset_deg: the distance and angle of Δ = oMs*⁻¹·oMs₀.
    """

    desired: np.ndarray
    initial: np.ndarray
    condition: float
    desired_section: Section
    initial_section: Section
    offset_m: float
    offset_deg: float


def _fitting_section(mesh: trimesh.Trimesh, oMs: np.ndarray, fov: tuple[float, float],
                     margin_m: float) -> Section | None:
    """The single loop cut at oMs when the plane cuts exactly one loop inside the image shrunk by margin_m."""
    loops = section_loops(mesh, inverse(oMs))
    if len(loops) != 1:
        return None
    inner = np.array([loops[0].contour[:, 0], loops[0].contour[:, 1] - margin_m]).T
    return None if leaves_field_of_view(inner, fov[0] - 2 * margin_m, fov[1] - 2 * margin_m) else loops[0]


def _centred(mesh: trimesh.Trimesh, oMs: np.ndarray, fov: tuple[float, float]) -> np.ndarray | None:
    """oMs moved within its image plane so that the bounding box of its largest loop is centred in the image."""
    loops = section_loops(mesh, inverse(oMs))
    if not loops:
        return None
    lo, hi = loops[0].contour.min(axis=0), loops[0].contour.max(axis=0)
    shift = 0.5 * (lo + hi) - np.array([0.0, 0.5 * fov[1]])
    return oMs @ make_pose(None, (shift[0], shift[1], 0.0))


def six_feature_condition(sec: Section) -> float:
    """cond(diag(1/SCALE6)·L·diag(1 mm, 1°)) of the exact six-feature L (paper_chi) of a section."""
    chi = PaperChiFeatures()
    L = chi.boundary_interaction(sec.contour, sec.normals)
    return float(np.linalg.cond(L / chi.scale[:, None] * TWIST_UNITS))


#: With a downward direction given, candidate views at most this far from it (degrees): the probe above the organ.
MAX_VIEW_FROM_DOWN_DEG = 50.0


def _candidate_planes(mesh: trimesh.Trimesh, tilts_deg, shifts: tuple[float, ...], down: np.ndarray | None = None):
    """oMs (4, 4) candidates: each ordered pair of principal axes as (view, image x), turned about the centre of
    volume by each tilt (about the image x then y axis, degrees) and shifted along the plane normal by each
    fraction of the organ's extent along it. With `down` (3,) (the world's downward direction in {o}), both signs
    of each view axis are tried and only views within `MAX_VIEW_FROM_DOWN_DEG` of down are kept."""
    centre, axes = principal_frame(mesh)
    signs = (1.0,) if down is None else (1.0, -1.0)
    min_cos = math.cos(math.radians(MAX_VIEW_FROM_DOWN_DEG))
    for iv in range(3):
        for sign in signs:
            for ix in (k for k in range(3) if k != iv):
                base = look_at(centre, sign * axes[:, iv], axes[:, ix])
                extent = float(np.ptp(np.asarray(mesh.vertices) @ base[:3, 2]))
                for tx in tilts_deg:
                    for ty in tilts_deg:
                        for shift in shifts:
                            turn = pose_from_rotvec((0.0, 0.0, shift * extent), np.deg2rad((tx, 0.0, 0.0)))
                            oMs = base @ turn @ pose_from_rotvec((0.0, 0.0, 0.0), np.deg2rad((0.0, ty, 0.0)))
                            if down is None or oMs[:3, 1] @ down >= min_cos:
                                yield oMs


def _best_desired(mesh: trimesh.Trimesh, fov: tuple[float, float], margin_m: float,
                  down: np.ndarray | None = None) -> tuple[np.ndarray, Section, float]:
    """The candidate plane (`_candidate_planes`) of lowest six-feature condition whose centred section fits."""
    best: tuple[np.ndarray, Section, float] | None = None
    for candidate in _candidate_planes(mesh, (-20.0, 0.0, 20.0), (-0.15, 0.0, 0.15), down):
        oMs = _centred(mesh, candidate, fov)
        sec = None if oMs is None else _fitting_section(mesh, oMs, fov, margin_m)
        if sec is None:
            continue
        cond = six_feature_condition(sec)
        if best is None or cond < best[2]:
            best = (oMs, sec, cond)
    if best is None:
        looking = "" if down is None else f" looking within {MAX_VIEW_FROM_DOWN_DEG:.0f}° of down"
        raise PoseError(f"no section of the mesh (extents {np.round(mesh.extents * 1e3, 1).tolist()} mm){looking} "
                        f"fits a {fov[0] * 100:.1f} × {fov[1] * 100:.1f} cm image as one loop")
    return best


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def suggest_poses(mesh: trimesh.Trimesh, fov_width_m: float, fov_depth_m: float, offset_m: float = 0.015,
                  offset_deg: float = 15.0, margin_m: float = 0.005, seed: int = 0, tries: int = 200,
                  down=None) -> SuggestedPoses:
    """A desired pose and an initial pose for servoing on a closed mesh in {o}, metres.

    Desired: among the planes spanned by two principal axes (`principal_frame`), tilted by 0, ±20° about
    the organ's centre and shifted by 0, ±15 % of the extent along their normal, each moved in its own
    plane so that its section is centred in the image, the one whose section is a single loop inside the
    image (shrunk by margin_m on every side) with the lowest `six_feature_condition`; with `down` (3,), the
    world's downward direction in {o}, only views within `MAX_VIEW_FROM_DOWN_DEG` of it (the probe above the
    organ, each axis taken with both signs). Initial: oMs*·Δ with
    Δ a translation of offset_m (m) along a random direction and a rotation of offset_deg (degrees) about a
    random axis, in {s*}; the first of `tries` draws (`numpy.random.default_rng(seed)`) whose section is
    one loop inside the shrunk image. Reachability by an arm is not checked here.

    Raises:
        PoseError: no candidate section fits the image, or no draw gives a fitting initial section.
    """
    fov = (float(fov_width_m), float(fov_depth_m))
    down = None if down is None else _unit(down, "down")
    desired, desired_section, cond = _best_desired(mesh, fov, margin_m, down)
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        delta = pose_from_rotvec(offset_m * _random_unit(rng), math.radians(offset_deg) * _random_unit(rng))
        initial = desired @ delta
        sec = _fitting_section(mesh, initial, fov, margin_m)
        if sec is not None:
            return SuggestedPoses(desired, initial, cond, desired_section, sec, offset_m, offset_deg)
    raise PoseError(f"no initial pose {offset_m * 1e3:.0f} mm / {offset_deg:.0f}° from the desired one keeps the "
                    f"section inside the image in {tries} draws")
