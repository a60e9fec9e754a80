"""Meshes as users have them: units, repair of open or non-manifold meshes, decimation, origin, and a report.

A segmentation exported from CT or MR software is rarely ready to image: in millimetres, in scanner coordinates
far from the origin, with holes or non-manifold edges, and 5k–200k faces. `prepare_mesh` turns a loaded mesh into
the organ mesh in {o} (metres, closed, outward normals), in a fixed order:

1. scale to metres (`MeshOptions.metres_per_unit`: 1, 0.01 or 0.001 for the scene's ``organ.units`` m, cm, mm);
2. repair: ``none`` (an open mesh is refused by `open_mesh_error`, which says which repair would work), ``fill``
   (trimesh's ``fill_holes``: closes holes bounded by simple loops), or ``voxel`` (`voxel_remesh`: voxelise the
   surface at a pitch, fill the inside, keep the largest piece, marching cubes: the route of a segmentation,
   `usvs.models.voxel_organ`; the surface moves outwards by up to a pitch, so the volume grows by about
   area × pitch / 2: the report says by how much);
3. decimate to a face budget (`decimate`: quadric decimation, trimesh's fast-simplification backend, after a
   light Taubin smoothing when the staircase of a voxelised mesh would make it pinch edges);
4. orient (consistent winding, outward normals);
5. origin: ``file`` (keep the file's frame), ``centroid`` (the centre of volume) or ``bbox_centre`` (the centre of
   the bounding box) becomes the origin of {o}, so that the organ pose wMo positions that centre.

What was done is a `MeshReport`, kept in the mesh's metadata (`mesh_report`) for the run summary.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from usvs import limits
from usvs.errors import UsvsError

if TYPE_CHECKING:  # trimesh is imported where a mesh file is repaired (half a second at import)
    import trimesh

#: The mesh's metadata key of its `MeshReport`.
REPORT_KEY = "usvs_mesh_report"
ORIGINS = ("file", "centroid", "bbox_centre")
REPAIRS = ("none", "fill", "voxel")
#: Voxels across the smallest extent of the mesh at the pitch `suggest_pitch` proposes.
_SUGGESTED_VOXELS_ACROSS = 40
#: Empty voxels padded on each side of the grid (marching cubes needs an empty border to close the surface).
_PAD = 2
#: Quadric-decimation aggressions tried, most aggressive first (lower ones pinch fewer edges, keep more faces).
_AGGRESSIONS = (7, 5, 3)
#: Largest relative volume change a decimation may make.
_DECIMATION_VOLUME_TOLERANCE = 0.05
#: Taubin smoothing iterations before decimating a mesh that plain decimation cannot keep closed.
_SMOOTHING_ITERATIONS = 3


class MeshRepairError(UsvsError, ValueError):
    """A mesh option that cannot be applied; `field` names the scene's organ field (``repair``, ``decimate_to``)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field

    def __reduce__(self) -> tuple:  # picklable (dask) despite the extra attribute
        return (type(self), (str(self), self.field))


@dataclass(frozen=True)
class MeshOptions:
    """How a loaded mesh becomes the organ mesh (module docstring); the scene's organ fields of the same names.

    metres_per_unit: factor to metres; origin: one of `ORIGINS`; repair: one of `REPAIRS`; repair_pitch_m: voxel
    size (m) of the voxel repair; decimate_to: face budget, None: keep every face; max_voxels: the budget of the
    voxel grid (`usvs.limits.VOXELS`).
    """

    metres_per_unit: float = 1.0
    origin: str = "file"
    repair: str = "none"
    repair_pitch_m: float | None = None
    decimate_to: int | None = None
    max_voxels: int = limits.VOXELS


@dataclass(frozen=True)
class MeshReport:
    """What `prepare_mesh` did: faces and volume (m³) as loaded (after scaling) and as built, whether the loaded
    mesh was closed, its open (one face) and non-manifold (three or more faces) edges, the repair used and its
    pitch (m), the face budget and the smoothing iterations the decimation needed (`decimate`), the origin and the
    translation applied to the vertices (3,) m."""

    faces_loaded: int
    faces_final: int
    volume_loaded_m3: float
    volume_final_m3: float
    closed_loaded: bool
    open_edges: int
    nonmanifold_edges: int
    repair: str
    repair_pitch_m: float | None
    decimate_to: int | None
    smoothing_iterations: int
    origin: str
    origin_shift_m: tuple[float, float, float]

    @property
    def volume_change_pct(self) -> float | None:
        """100·(final − loaded)/loaded, None when the loaded volume is zero."""
        if self.volume_loaded_m3 == 0:
            return None
        return 100.0 * (self.volume_final_m3 - self.volume_loaded_m3) / abs(self.volume_loaded_m3)

    def as_dict(self) -> dict:
        """A JSON mapping of the fields and `volume_change_pct`."""
        out = asdict(self)
        out["origin_shift_m"] = [float(x) for x in self.origin_shift_m]
        out["volume_change_pct"] = self.volume_change_pct
        return out


def is_closed(mesh: trimesh.Trimesh) -> bool:
    """Watertight (every edge shared by exactly two faces) and consistently wound."""
    return bool(mesh.is_watertight and mesh.is_winding_consistent)


def edge_defects(mesh: trimesh.Trimesh) -> tuple[int, int]:
    """(open edges: used by one face, non-manifold edges: used by three faces or more)."""
    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    return int(np.sum(counts == 1)), int(np.sum(counts > 2))


def fill_repair(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """A copy with its holes filled (trimesh ``fill_holes``) and its winding made consistent, or None when it is
    still not closed (holes not bounded by simple loops, non-manifold edges)."""
    import trimesh.repair

    out = mesh.copy()
    out.merge_vertices()
    trimesh.repair.fill_holes(out)
    trimesh.repair.fix_winding(out)
    return out if is_closed(out) else None


def voxel_cells(extents_m: np.ndarray, pitch_m: float) -> float:
    """Cells of the voxel grid of `voxel_remesh` for a mesh of bounding-box extents (3,) m, padding included."""
    return float(np.prod(np.ceil(np.asarray(extents_m, float) / pitch_m) + 1 + 2 * _PAD))


def suggest_pitch(mesh: trimesh.Trimesh, max_voxels: int = limits.VOXELS) -> float:
    """A voxel pitch (m, one significant digit) of about 40 voxels across the smallest extent, coarser if that grid
    would exceed `max_voxels`."""
    extents = np.asarray(mesh.extents, float)
    pitch = float(f"{extents.min() / _SUGGESTED_VOXELS_ACROSS:.1g}")
    while voxel_cells(extents, pitch) > max_voxels:
        pitch = float(f"{pitch * 1.5:.1g}")
    return pitch


def open_mesh_error(mesh: trimesh.Trimesh, name: str, max_voxels: int = limits.VOXELS) -> MeshRepairError:
    """The error for a mesh that is not closed (field ``file``, the bad input), saying which repair would work:
    ``fill`` when it closes a copy in memory, else ``voxel`` with a pitch (`suggest_pitch`)."""
    open_edges, nonmanifold = edge_defects(mesh)
    what = (f"{name}: the mesh is not closed ({open_edges} open and {nonmanifold} non-manifold edges), so its plane "
            "sections would be open curves")
    if fill_repair(mesh) is not None:
        return MeshRepairError(f"{what}; organ.repair: fill closes it", "file")
    pitch = suggest_pitch(mesh, max_voxels)
    return MeshRepairError(f"{what}; organ.repair: fill cannot close it, organ.repair: voxel with "
                           f"organ.repair_pitch_m: {pitch:g} would (or close it in a mesh editor)", "file")


def voxel_remesh(mesh: trimesh.Trimesh, pitch_m: float, max_voxels: int = limits.VOXELS) -> trimesh.Trimesh:
    """The closed surface of the solid the mesh bounds, voxelised at pitch_m (m): the surface voxels (trimesh's
    subdivision voxeliser) and every voxel they enclose, its largest 6-connected piece, marching-cubed at level ½
    (`usvs.models.voxel_organ.marching_cubes_mesh`). Open, non-manifold and self-overlapping meshes give one closed
    surface, provided their holes are smaller than a voxel.

    Raises:
        BudgetError: the grid would have more than max_voxels cells (checked before allocating it).
        MeshRepairError: no voxel is enclosed (holes wider than the pitch), or scikit-image is missing.
    """
    from usvs.models.voxel_organ import LabelVolume, marching_cubes_mesh, solid_labels

    limits.check(voxel_cells(mesh.extents, pitch_m), "voxels", max_voxels, what="voxels of the repair grid",
                 hint="use a coarser organ.repair_pitch_m", field="organ.repair_pitch_m")
    grid = mesh.voxelized(pitch_m)
    shell = np.pad(np.asarray(grid.matrix, bool), _PAD)
    origin = np.asarray(grid.transform[:3, 3], float) - _PAD * pitch_m  # centre of voxel (0, 0, 0), a pitch multiple
    labels = solid_labels(shell)
    if not np.any(labels & ~shell):
        raise MeshRepairError(f"the voxel repair at organ.repair_pitch_m {pitch_m:g} found no inside: the mesh has "
                              "holes wider than the pitch; use a coarser pitch", "repair_pitch_m")
    try:
        return marching_cubes_mesh(LabelVolume(labels, np.full(3, float(pitch_m)), origin))
    except ImportError:
        raise MeshRepairError("organ.repair: voxel needs scikit-image (pip install 'usvs[anatomy]')",
                              "repair") from None


def _quadric_pass(mesh: trimesh.Trimesh, faces: int) -> trimesh.Trimesh | None:
    """The first closed result within `faces` faces and `_DECIMATION_VOLUME_TOLERANCE` of the volume among quadric
    decimations at each aggression of `_AGGRESSIONS` (trimesh's fast-simplification backend), or None."""
    for aggression in _AGGRESSIONS:
        try:
            out = mesh.simplify_quadric_decimation(face_count=faces, aggression=aggression)
        except ImportError:
            raise MeshRepairError("organ.decimate_to needs the fast-simplification package (pip install "
                                  "'usvs[anatomy]')", "decimate_to") from None
        out.merge_vertices()
        change = abs(abs(out.volume) / abs(mesh.volume) - 1.0)
        if is_closed(out) and len(out.faces) <= faces and change <= _DECIMATION_VOLUME_TOLERANCE:
            return out
    return None


def decimate(mesh: trimesh.Trimesh, faces: int) -> tuple[trimesh.Trimesh, int]:
    """(the mesh decimated to at most `faces` faces, closed; the Taubin smoothing iterations applied first): the
    mesh itself and 0 when it has no more faces than that.

    Quadric decimation (`_quadric_pass`) pinches edges of staircase meshes (the flat terraces of a voxelised
    segmentation or of the voxel repair), leaving them open; such a mesh is first smoothed by
    `_SMOOTHING_ITERATIONS` of Taubin's λ|μ filter (volume-preserving to about 0.2 %; it removes the terraces, a
    sub-voxel change) and decimated again.

    Raises:
        MeshRepairError: no pass gives a closed mesh, or fast-simplification is missing.
    """
    if faces >= len(mesh.faces):
        return mesh, 0
    out = _quadric_pass(mesh, faces)
    if out is not None:
        return out, 0
    smoothed = mesh.copy()
    import trimesh.smoothing

    trimesh.smoothing.filter_taubin(smoothed, iterations=_SMOOTHING_ITERATIONS)
    out = _quadric_pass(smoothed, faces)
    if out is not None:
        return out, _SMOOTHING_ITERATIONS
    raise MeshRepairError(f"decimating {len(mesh.faces)} faces to organ.decimate_to {faces} does not give a closed "
                          "mesh (the decimation pinches edges); try another decimate_to", "decimate_to")


def _repaired(mesh: trimesh.Trimesh, options: MeshOptions, name: str) -> trimesh.Trimesh:
    """The mesh after the repair of `options` (step 2 of the module docstring)."""
    if options.repair == "voxel":
        return voxel_remesh(mesh, float(options.repair_pitch_m), options.max_voxels)
    if mesh.is_watertight:
        return mesh  # a watertight mesh wound inconsistently is re-wound by `_oriented`
    if options.repair == "fill":
        filled = fill_repair(mesh)
        if filled is None:
            open_edges, nonmanifold = edge_defects(mesh)
            raise MeshRepairError(
                f"{name}: organ.repair: fill cannot close the mesh ({open_edges} open and {nonmanifold} non-manifold "
                f"edges); use organ.repair: voxel with organ.repair_pitch_m: "
                f"{suggest_pitch(mesh, options.max_voxels):g}", "repair")
        return filled
    raise open_mesh_error(mesh, name, options.max_voxels)


def _oriented(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Consistent winding and outward normals (positive volume)."""
    if not mesh.is_winding_consistent:
        import trimesh.repair

        trimesh.repair.fix_winding(mesh)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def organ_centre(mesh: trimesh.Trimesh, origin: str) -> np.ndarray:
    """(3,) m, the point `origin` names: the file's origin, the centre of volume, or the bounding-box centre."""
    if origin == "centroid":
        return np.asarray(mesh.center_mass, float)
    if origin == "bbox_centre":
        return np.asarray(mesh.bounds.mean(axis=0), float)
    return np.zeros(3)


def prepare_mesh(mesh: trimesh.Trimesh, options: MeshOptions, name: str) -> trimesh.Trimesh:
    """The organ mesh in {o}, metres, closed with outward normals, from a loaded mesh (module docstring, steps
    1–5); its `MeshReport` is in ``metadata[REPORT_KEY]``. `name` (the file's) prefixes the messages.

    Raises:
        MeshRepairError: an open mesh without a repair that closes it, a repair or decimation that fails.
        BudgetError: a voxel grid over `MeshOptions.max_voxels`.
    """
    mesh = mesh.copy()
    if options.metres_per_unit != 1.0:
        mesh.apply_scale(float(options.metres_per_unit))
    faces_loaded, volume_loaded = len(mesh.faces), abs(float(mesh.volume))
    open_edges, nonmanifold = edge_defects(mesh)
    closed_loaded = bool(mesh.is_watertight)
    mesh = _oriented(_repaired(mesh, options, name))
    smoothing = 0
    if options.decimate_to is not None:
        mesh, smoothing = decimate(mesh, int(options.decimate_to))
        mesh = _oriented(mesh)
    shift = -organ_centre(mesh, options.origin)
    if np.any(shift != 0):
        mesh.apply_translation(shift)
    mesh.metadata[REPORT_KEY] = MeshReport(
        faces_loaded, len(mesh.faces), volume_loaded, float(mesh.volume), closed_loaded, open_edges, nonmanifold,
        options.repair, options.repair_pitch_m if options.repair == "voxel" else None, options.decimate_to, smoothing,
        options.origin, tuple(float(x) for x in shift))
    return mesh


def mesh_report(mesh: trimesh.Trimesh) -> MeshReport | None:
    """The `MeshReport` `prepare_mesh` left on the mesh, None for a generated one."""
    report = getattr(mesh, "metadata", {}).get(REPORT_KEY)
    return report if isinstance(report, MeshReport) else None

