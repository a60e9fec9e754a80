"""Organ meshes in the organ frame {o}: ellipsoid, egg, heart-like, or a user's mesh file.

Every mesh is a closed, watertight, consistently wound triangle mesh in metres with outward face normals
(positive volume), ready for `usvs.imaging.section`: a generated one (ellipsoid, egg) an
`usvs.imaging.organ_mesh.OrganMesh` (numpy arrays; trimesh only on demand), one read from a file a
`trimesh.Trimesh`. Frame conventions of {o}:

- ellipsoid: centred at the origin, semi-axes (a1, a2, a3) along x, y, z (paper eq 15);
- egg: a convex Hügelschäffer egg of revolution stretched to half-widths a1 along x and a2 along
  y, length 2·a3 along z; the origin is the centre of its bounding box, the blunt end towards −z,
  the pointed end towards +z;
- heart: `models/heart.ply` (made by `models/make_heart.py`), about 3 × 2.5 × 4 cm, long axis z,
  origin at the centre of its bounding box, blunt base towards −z, pointed apex towards +z;
- user mesh: the frame of the file, scaled to metres, or its centre of volume or bounding-box centre as the origin
  (``organ.origin``); open meshes repaired and large ones decimated on request (`usvs.imaging.mesh_repair`).

Curved organs are sampled on a geodesic sphere (an icosahedron, one vertex on each pole, each face
split into frequency² triangles) mapped onto the surface, then scaled about the origin so that the
mesh volume equals the exact one: the faces straddle the true surface instead of lying inside it,
which balances the area error of plane sections (an inscribed mesh under-estimates every section).

The kinds a scene's ``organ.type`` names are registered in `ORGAN_KINDS` (an `OrganKind` each: the
builder from the scene's organ section, whether the kind is convex, which optional organ fields it
requires or accepts); a new kind is one registration. `build_organ_mesh` builds the mesh of a scene's
organ section, `make_organ_mesh` one by kind and keyword parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from usvs import limits
from usvs.errors import RegistryError, UsvsError
from usvs.imaging.mesh_repair import MeshOptions, MeshRepairError, prepare_mesh
from usvs.imaging.organ_mesh import OrganMesh
from usvs.registry import Registry
from usvs.resources import CT_LIKE_MESHES, HEART_PATH

if TYPE_CHECKING:  # trimesh is imported where a mesh file is read (half a second at import)
    import trimesh

    from usvs.scene import Organ

# Geodesic frequency of the ellipsoid and the egg: 20·f² faces. With f = 10 (2000 faces) and the volume
# balance, the area of every plane section that is at least 10 % of the largest section parallel to it is
# within 0.43 % of the exact ellipse (worst case over 20 000 random oblique planes; ≥ 25 %: 0.21 %,
# ≥ 50 %: 0.10 %, near-central: 0.04 %; tests/test_organs.py, benchmarks/section_speed.py). An inscribed
# mesh (f ≈ 28, 8 times the faces) would be needed for the same bound.
ELLIPSOID_FREQUENCY = 10
EGG_FREQUENCY = 10

# Paper values (cm in the paper, m here): the simulated ellipsoid (a1, a2, a3) = (1, 2.5, 4) cm and
# the estimated egg phantom axes (0.56, 0.8, 1.65) cm.
PAPER_ELLIPSOID_AXES = (0.01, 0.025, 0.04)
PAPER_EGG_AXES = (0.0056, 0.008, 0.0165)

_A, _B = 0.5257311121191336, 0.85065080835204
ICOSAHEDRON_VERTICES = np.array([
    [-_A, _B, 0.0], [_A, _B, 0.0], [-_A, -_B, 0.0], [_A, -_B, 0.0], [0.0, -_A, _B], [0.0, _A, _B],
    [0.0, -_A, -_B], [0.0, _A, -_B], [_B, 0.0, -_A], [_B, 0.0, _A], [-_B, 0.0, -_A], [-_B, 0.0, _A]])
ICOSAHEDRON_FACES = np.array([
    [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
    [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
    [8, 6, 7], [9, 8, 1]], dtype=np.int64)
"""The unit icosahedron, outward faces: trimesh.creation.icosahedron's vertices and faces, the same floats."""


class OrganError(UsvsError, ValueError):
    """An organ mesh that cannot be built or loaded (bad parameters, unreadable or open mesh file).

    Attributes:
        field: the scene's organ field to blame (``file``, ``scale``, ``semi_axes_m``), when known.
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field

    def __reduce__(self) -> tuple:  # picklable (dask) despite the extra attribute
        return (type(self), (str(self), self.field))


def geodesic_sphere(frequency: int) -> OrganMesh:
    """Unit geodesic sphere: an icosahedron with vertices at (0, 0, ±1), each face split into frequency².

    Returns a watertight mesh with 20·frequency² faces and 10·frequency² + 2 vertices, all on the
    unit sphere, outward normals.
    """
    if int(frequency) != frequency or frequency < 1:
        raise OrganError(f"geodesic frequency must be a positive integer, got {frequency!r}")
    f = int(frequency)
    # rotate about x so that the vertex (0, 1, φ)/|.| goes to +z
    verts = ICOSAHEDRON_VERTICES
    top = verts[np.argmax(verts[:, 2] + 1e-3 * verts[:, 1])]
    theta = np.arctan2(top[1], top[2])
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    verts = verts @ rot.T
    # barycentric grid on each face: (i, j) with i + j ≤ f, point = A + i/f (B − A) + j/f (C − A)
    ij = np.array([(i, j) for i in range(f + 1) for j in range(f + 1 - i)])
    index = {(i, j): k for k, (i, j) in enumerate(ij)}
    tri = []
    for i in range(f):
        for j in range(f - i):
            tri.append((index[i, j], index[i + 1, j], index[i, j + 1]))
            if i + j < f - 1:
                tri.append((index[i + 1, j], index[i + 1, j + 1], index[i, j + 1]))
    tri = np.array(tri)
    A, B, C = (verts[ICOSAHEDRON_FACES[:, k]] for k in range(3))  # (20, 3)
    u = (ij[:, 0] / f)[None, :, None]
    v = (ij[:, 1] / f)[None, :, None]
    pts = A[:, None] + u * (B - A)[:, None] + v * (C - A)[:, None]  # (20, P, 3)
    pts = pts / np.linalg.norm(pts, axis=2, keepdims=True)
    faces = (tri[None] + (np.arange(20) * len(ij))[:, None, None]).reshape(-1, 3)
    pts = pts.reshape(-1, 3)
    _, first, inverse = np.unique(np.round(pts, 9), axis=0, return_index=True, return_inverse=True)
    # keep vertices in first-seen order so the mesh is reproducible and independent of rounding order
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vertices = pts[first[order]]
    faces = rank[inverse.ravel()][faces]
    mesh = OrganMesh(vertices, faces)
    return mesh if mesh.volume >= 0 else OrganMesh(vertices, np.fliplr(faces))


def _balance_volume(vertices: np.ndarray, faces: np.ndarray, exact_volume: float) -> np.ndarray:
    """Vertices scaled about the origin so that the closed mesh encloses exact_volume."""
    v = OrganMesh(vertices, faces).volume
    return vertices * (exact_volume / v) ** (1.0 / 3.0)


def _check_axes(semi_axes: Sequence[float], what: str) -> np.ndarray:
    axes = np.asarray(semi_axes, dtype=float)
    if axes.shape != (3,) or not np.all(np.isfinite(axes)) or np.any(axes <= 0):
        raise OrganError(f"{what} semi_axes must be three positive lengths in metres, got {semi_axes!r}")
    return axes


def ellipsoid_mesh(
    semi_axes: Sequence[float] = PAPER_ELLIPSOID_AXES, frequency: int = ELLIPSOID_FREQUENCY
) -> OrganMesh:
    """Ellipsoid x²/a1² + y²/a2² + z²/a3² = 1 in {o} (paper eq 15), centred at the origin.

    The unit geodesic sphere, scaled by (1 + δ) so its volume is 4π/3, then by
    diag(a1, a2, a3). Plane-section area ratios are affine invariant, so the relative area error of a
    section equals that of the corresponding sphere section, whatever the semi-axes.

    Args:
        semi_axes: (a1, a2, a3) in metres along the x, y, z axes of {o}.
        frequency: geodesic frequency; the mesh has 20·frequency² faces.
    """
    axes = _check_axes(semi_axes, "ellipsoid")
    sphere = geodesic_sphere(frequency)
    unit = _balance_volume(np.asarray(sphere.vertices), np.asarray(sphere.faces), 4.0 * np.pi / 3.0)
    return OrganMesh(unit * axes, sphere.faces)


MAX_EGG_ASYMMETRY = 0.15


def egg_profile(zeta: np.ndarray, asymmetry: float) -> np.ndarray:
    """Normalised Hügelschäffer egg radius ρ(ζ) at ζ = z / a3 ∈ [−1, 1] (0 outside).

    ρ(ζ)² = (1 − ζ²) / (1 + 2wζ + w²) with w = 2·asymmetry (the Hügelschäffer shift over the
    half-length): w = 0 is an ellipse; w > 0 narrows the +z end. The maximum, ρ = 1, is at ζ = −w.
    """
    w = 2.0 * asymmetry
    zeta = np.asarray(zeta, float)
    return np.sqrt(np.clip((1.0 - zeta**2) / (1.0 + 2.0 * w * zeta + w**2), 0.0, None))


def egg_mesh(
    semi_axes: Sequence[float] = PAPER_EGG_AXES, asymmetry: float = 0.1, frequency: int = EGG_FREQUENCY
) -> OrganMesh:
    """Convex egg in {o}: a Hügelschäffer egg of revolution about z, stretched to an elliptic girth.

    Surface: (x/a1)² + (y/a2)² = ρ(z/a3)² with ρ the normalised Hügelschäffer profile
    (`egg_profile`): the half-widths are exactly a1 (x) and a2 (y) at the girth z = −2·asymmetry·a3,
    and z spans [−a3, a3], so the origin is the centre of the bounding box; the blunt end is at −a3,
    the pointed end at +a3. The profile is concave for every allowed asymmetry, so the egg is convex.

    Args:
        semi_axes: (a1, a2, a3) in metres: half-widths along x, y and half-length along z.
        asymmetry: Hügelschäffer shift over the length, from 0 (ellipsoid) to 0.15.
        frequency: geodesic frequency; the mesh has 20·frequency² faces.
    """
    axes = _check_axes(semi_axes, "egg")
    if not 0.0 <= asymmetry <= MAX_EGG_ASYMMETRY:
        raise OrganError(f"egg asymmetry must be in [0, {MAX_EGG_ASYMMETRY}], got {asymmetry!r}")
    sphere = geodesic_sphere(frequency)
    u = np.asarray(sphere.vertices)
    # ray from the origin through the ellipsoid point diag(a)·u: p = t·diag(a)·u, with t solving
    # g(t) = t²(ux² + uy²) − ρ²(t·uz) = 0; g(0) < 0 and the egg lies in the box, so t ∈ (0, √2]
    lo, hi = np.zeros(len(u)), np.full(len(u), 1.5)
    s2 = u[:, 0] ** 2 + u[:, 1] ** 2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        inside = mid**2 * s2 < egg_profile(mid * u[:, 2], asymmetry) ** 2
        inside &= np.abs(mid * u[:, 2]) < 1.0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    vertices = (0.5 * (lo + hi))[:, None] * u * axes
    from scipy.integrate import quad  # here: scipy.integrate costs a tenth of a second at import, only eggs need it

    area = quad(lambda zz: float(egg_profile(zz, asymmetry)) ** 2, -1.0, 1.0)[0]
    volume = np.pi * axes[0] * axes[1] * axes[2] * area
    vertices = _balance_volume(vertices, np.asarray(sphere.faces), volume)
    return OrganMesh(vertices, sphere.faces)


def heart_mesh(path: str | Path = HEART_PATH) -> trimesh.Trimesh:
    """The shipped heart-like mesh (`models/heart.ply`, from `models/make_heart.py`) in {o}, metres.

    About 3 × 2.5 × 4 cm (x × y × z), origin at the centre of its bounding box, base towards −z,
    apex towards +z; closed genus-0 surface without cavities.
    """
    return user_mesh(path, scale=1.0)


def read_mesh(path: str | Path, max_faces: int | None = limits.MESH_FACES) -> trimesh.Trimesh:
    """The triangle mesh of an STL/OBJ/PLY file, in the file's units and frame, as it is (open or closed).

    Args:
        path: mesh file.
        max_faces: budget of faces (`usvs.limits.MESH_FACES`), checked before parsing (`mesh_file_faces`) and
            after; None: no check (the caller checks).

    Raises:
        OrganError: the file is missing or unreadable, or holds no triangles; the message names the file.
        BudgetError: more faces than `max_faces` (or a file too large to hold at most that many).
    """
    path = Path(path)
    if not path.is_file():
        raise OrganError(f"{path}: no such mesh file (or not a regular file)", "file")
    if max_faces is not None:
        limits.check(mesh_file_faces(path), "mesh_faces", max_faces, what=f"mesh faces in {path.name}",
                     hint="decimate the mesh file", field="organ.file")
    import trimesh  # here: half a second at import, which a generated organ does not need

    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many exception types for bad files
        raise OrganError(f"{path}: cannot read the mesh ({type(exc).__name__}: {exc})", "file") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise OrganError(f"{path}: the file holds no triangle mesh", "file")
    if max_faces is not None:
        limits.check(len(mesh.faces), "mesh_faces", max_faces, what=f"mesh faces in {path.name}",
                     hint="decimate the mesh file", field="organ.file")
    return mesh


def prepared_mesh(path: str | Path, options: MeshOptions, max_faces: int | None = limits.MESH_FACES) -> trimesh.Trimesh:
    """`read_mesh` then `usvs.imaging.mesh_repair.prepare_mesh` (units, repair, decimation, orientation, origin; the
    `MeshReport` in its metadata); a `MeshRepairError` becomes an `OrganError` naming the same organ field."""
    mesh = read_mesh(path, max_faces)
    try:
        return prepare_mesh(mesh, options, str(path))
    except MeshRepairError as err:
        raise OrganError(str(err), err.field) from None


def user_mesh(path: str | Path, scale: float = 1.0, center: bool = False,
              max_faces: int | None = limits.MESH_FACES) -> trimesh.Trimesh:
    """Load a closed STL/OBJ/PLY mesh as an organ in {o} (`prepared_mesh` without repair or decimation).

    Args:
        path: mesh file; its coordinates define {o}.
        scale: factor to metres (0.001 for a mesh in mm).
        center: translate so that the origin is the centre of the bounding box.
        max_faces: budget of faces (`usvs.limits.MESH_FACES`), checked before parsing (`mesh_file_faces`)
            and after; None: no check (the caller checks).

    Returns:
        A watertight mesh with outward normals (inconsistent winding is repaired, an inward-wound mesh
        is inverted).

    Raises:
        OrganError: the file is missing or unreadable, holds no triangles, or is not closed (its plane
            sections would be open curves; the message says which ``organ.repair`` would close it).
        BudgetError: more faces than `max_faces` (or a file too large to hold at most that many).
    """
    if not (np.isfinite(scale) and scale > 0):
        raise OrganError(f"{path}: scale must be a positive number, got {scale!r}", "scale")
    options = MeshOptions(metres_per_unit=float(scale), origin="bbox_centre" if center else "file")
    return prepared_mesh(path, options, max_faces)


_PLY_HEADER_BYTES = 1 << 16


def _ply_header_faces(head: bytes) -> int | None:
    """The face count of a PLY header (``element face N``), if `head` holds one."""
    if not head.startswith(b"ply"):
        return None
    for line in head.split(b"end_header", 1)[0].splitlines():
        words = line.split()
        if len(words) == 3 and words[0] == b"element" and words[1] == b"face" and words[2].isdigit():
            return int(words[2])
    return None


def mesh_file_faces(path: str | Path) -> int:
    """The faces a mesh file holds, known without parsing it: the count of a binary STL (from its header,
    when the file size agrees with it) or of a PLY header; otherwise a lower bound from the file size
    (`usvs.limits.MESH_FILE_BYTES_PER_FACE`, more than any text format takes per face).

    Raises:
        OrganError: the file cannot be read.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as file:
            head = file.read(_PLY_HEADER_BYTES)
    except OSError as exc:
        raise OrganError(f"{path}: cannot read the mesh ({exc.strerror or exc})", "file") from None
    if len(head) >= 84:
        count = int.from_bytes(head[80:84], "little")
        if size == 84 + 50 * count:
            return count
    ply = _ply_header_faces(head)
    return ply if ply is not None else math.ceil(size / limits.MESH_FILE_BYTES_PER_FACE)


def geodesic_faces(frequency: int) -> int:
    """Faces of `geodesic_sphere(frequency)`: 20·frequency²."""
    return 20 * int(frequency) ** 2


def half_extents(mesh: trimesh.Trimesh | OrganMesh) -> np.ndarray:
    """(3,) half-sizes of the axis-aligned bounding box in {o}, metres (a rough ellipsoid estimate)."""
    return 0.5 * (mesh.bounds[1] - mesh.bounds[0])


@dataclass(frozen=True)
class OrganKind:
    """One value of the scene's ``organ.type``: how to build the mesh, and what the scene must give.

    Attributes:
        build: the scene's ``organ`` section (`usvs.scene.Organ`) → the closed mesh in {o}, metres;
            raises `OrganError`.
        convex: whether every mesh of this kind is convex (the estimated interaction model then
            parametrises the normals by direction, `usvs.vision.interaction_model`).
        requires: optional organ fields this kind needs (``semi_axes_m``, ``file``).
        accepts: further optional organ fields it may take (``resolution_m``, ``scale``); every other
            optional field must stay at its default (the scene validator says so, naming the field).
        make: the builder by keyword parameters (`make_organ_mesh`), or None.
        faces: the organ section → the number of faces its mesh will have (or a lower bound), computed
            without building it, for the face budget (`estimated_faces`); None: known only once built.
        multi_loop: whether image planes often cut it in several loops (lobes, concavities): the geometric
            sensor then follows one loop by default (scene ``imaging.loops: auto``).
        source: the organ section → the mesh file a kind made from a file reads; `build_organ_mesh` then loads
            it with the organ's mesh options and budgets (`prepared_mesh`, `mesh_options`); None: use `build`.
    """

    build: Callable[[Organ], trimesh.Trimesh | OrganMesh]
    convex: bool
    requires: tuple[str, ...] = ()
    accepts: tuple[str, ...] = ()
    make: Callable[..., trimesh.Trimesh | OrganMesh] | None = None
    faces: Callable[[Organ], int] | None = None
    multi_loop: bool = False
    source: Callable[[Organ], Path] | None = None

    @property
    def takes(self) -> tuple[str, ...]:
        """Every optional organ field this kind uses: `requires` then `accepts`."""
        return self.requires + self.accepts


ORGAN_KINDS: Registry[OrganKind] = Registry("organ kind")

#: Edge length of a unit geodesic sphere of subdivision frequency f is about this over f.
_GEODESIC_EDGE = 1.05


def _geodesic_frequency(organ: Organ, default: int) -> int:
    """The geodesic frequency whose edges are about ``resolution_m`` long (`default` when not given)."""
    if organ.resolution_m is None:
        return default
    ratio = _GEODESIC_EDGE * max(organ.semi_axes_m) / organ.resolution_m
    return max(2, math.ceil(min(ratio, 1e12)))  # capped so that an absurd ratio is a number, not an overflow


def _geodesic_params(organ: Organ, default: int) -> dict:
    """Keyword parameters of `ellipsoid_mesh` / `egg_mesh` for an organ section: semi-axes and frequency."""
    return {"semi_axes": organ.semi_axes_m, "frequency": _geodesic_frequency(organ, default)}


ORGAN_KINDS.register("ellipsoid", OrganKind(
    build=lambda organ: ellipsoid_mesh(**_geodesic_params(organ, ELLIPSOID_FREQUENCY)), convex=True,
    requires=("semi_axes_m",), accepts=("resolution_m",), make=ellipsoid_mesh,
    faces=lambda organ: geodesic_faces(_geodesic_frequency(organ, ELLIPSOID_FREQUENCY))))
ORGAN_KINDS.register("egg", OrganKind(
    build=lambda organ: egg_mesh(**_geodesic_params(organ, EGG_FREQUENCY)), convex=True,
    requires=("semi_axes_m",), accepts=("resolution_m",), make=egg_mesh,
    faces=lambda organ: geodesic_faces(_geodesic_frequency(organ, EGG_FREQUENCY))))


def mesh_options(organ: Organ, max_voxels: int = limits.VOXELS) -> MeshOptions:
    """The `MeshOptions` of a scene's organ section (units or scale, origin, repair, decimate_to)."""
    return MeshOptions(metres_per_unit=organ.metres_per_unit, origin=organ.origin, repair=organ.repair,
                       repair_pitch_m=organ.repair_pitch_m, decimate_to=organ.decimate_to, max_voxels=max_voxels)


#: Mesh options a shipped mesh (closed, in metres) takes; a user's mesh takes every one.
SHIPPED_MESH_OPTIONS = ("origin", "decimate_to")
USER_MESH_OPTIONS = ("scale", "units", "origin", "repair", "repair_pitch_m", "decimate_to")


def shipped_mesh_kind(path: Path, multi_loop: bool = False) -> OrganKind:
    """The organ kind of a mesh shipped with the package (metres, {o} at the file's origin unless ``organ.origin``
    says otherwise; not convex)."""
    return OrganKind(build=lambda organ: prepared_mesh(path, mesh_options(organ)), convex=False,
                     accepts=SHIPPED_MESH_OPTIONS, make=lambda path=path: user_mesh(path),
                     faces=lambda organ: mesh_file_faces(path), multi_loop=multi_loop, source=lambda organ: path)


ORGAN_KINDS.register("heart", shipped_mesh_kind(HEART_PATH))
for _name, _path in CT_LIKE_MESHES.items():
    ORGAN_KINDS.register(_name, shipped_mesh_kind(_path, multi_loop=True))
ORGAN_KINDS.register("mesh", OrganKind(
    build=lambda organ: prepared_mesh(organ.file, mesh_options(organ), max_faces=None), convex=False,
    requires=("file",), accepts=USER_MESH_OPTIONS, make=user_mesh, faces=lambda organ: mesh_file_faces(organ.file),
    source=lambda organ: organ.file))
ORGAN_KINDS.seal_builtins()


def organ_kind(kind: str) -> OrganKind:
    """The registered organ kind `kind`; raises `OrganError` naming the registered ones."""
    try:
        return ORGAN_KINDS.get(kind)
    except RegistryError as exc:
        raise OrganError(str(exc)) from None


def faces_driver(organ: Organ) -> str:
    """The organ field that sets the number of faces, for the budget's message."""
    if organ.file is not None:
        return "organ.file"
    return "organ.resolution_m" if organ.resolution_m is not None else "organ.type"


def check_faces(organ: Organ, max_faces: int = limits.MESH_FACES) -> None:
    """Raise `BudgetError` if the organ's mesh would have more than `max_faces` faces (without building it;
    nothing is checked for a kind that cannot say, `OrganKind.faces`)."""
    kind = organ_kind(organ.type)
    if kind.faces is not None:
        hint = "use a coarser organ.resolution_m" if organ.resolution_m is not None else "use a smaller mesh"
        limits.check(kind.faces(organ), "mesh_faces", max_faces, what="mesh faces", hint=hint,
                     field=faces_driver(organ))


def _check_size(organ: Organ, mesh: trimesh.Trimesh | OrganMesh) -> None:
    """OrganError unless every bounding-box side is within [MIN_SIZE_M, 2·MAX_SIZE_M] (physical sizes)."""
    sides = mesh.bounds[1] - mesh.bounds[0]
    if not (np.all(np.isfinite(sides)) and sides.min() >= limits.MIN_SIZE_M and sides.max() <= 2 * limits.MAX_SIZE_M):
        field = ("units" if organ.units is not None else "scale") if organ.file is not None else "semi_axes_m"
        raise OrganError(
            f"the organ mesh measures {' x '.join(f'{x:.3g}' for x in sides)} m: every side must be within "
            f"[{limits.MIN_SIZE_M:g}, {2 * limits.MAX_SIZE_M:g}] m (check the mesh units: organ.units or organ.scale)",
            field)


def build_organ_mesh(organ: Organ, max_faces: int = limits.MESH_FACES,
                     max_voxels: int = limits.VOXELS) -> trimesh.Trimesh | OrganMesh:
    """The organ mesh in {o}, metres, of a scene's ``organ`` section (`usvs.scene.Organ`).

    The face count is checked against `max_faces` before building (`check_faces`) and after; a mesh file is
    prepared with the organ's mesh options (`mesh_options`), a voxel repair within `max_voxels` cells. A mesh made
    from a file carries its `usvs.imaging.mesh_repair.MeshReport` in its metadata.

    Raises:
        OrganError: unknown kind, a mesh that cannot be built or loaded, or one whose size is not physical
            (the message says why; `OrganError.field` names the organ field).
        BudgetError: more faces than `max_faces`, or a voxel grid over `max_voxels`.
    """
    check_faces(organ, max_faces)
    kind = organ_kind(organ.type)
    if kind.source is not None:
        mesh = prepared_mesh(kind.source(organ), mesh_options(organ, max_voxels), max_faces=None)
    else:
        mesh = kind.build(organ)
    voxel = organ.repair == "voxel"  # the voxel repair's faces follow its pitch
    limits.check(len(mesh.faces), "mesh_faces", max_faces, what="mesh faces",
                 hint="use a coarser organ.repair_pitch_m or an organ.decimate_to" if voxel else "",
                 field="organ.repair_pitch_m" if voxel else faces_driver(organ))
    _check_size(organ, mesh)
    return mesh


def make_organ_mesh(kind: str, **params) -> trimesh.Trimesh | OrganMesh:
    """Build an organ mesh by kind and keyword parameters (tests, benchmarks).

    kind / params:
        "ellipsoid": semi_axes (m), frequency;
        "egg": semi_axes (m), asymmetry, frequency;
        "heart": path (default models/heart.ply);
        "mesh": path, scale (default 1), center (default False);
        a registered kind: the parameters of its `OrganKind.make`.

    Raises:
        OrganError: unknown kind (or one without `make`), unexpected or bad parameters, bad mesh file.
    """
    make = organ_kind(kind).make
    if make is None:
        raise OrganError(f"organ kind {kind!r} has no keyword builder (OrganKind.make)")
    try:
        return make(**params)
    except TypeError as exc:
        raise OrganError(f"bad parameters for organ kind {kind!r}: {exc}") from exc
