"""The B-scan section: the closed contour where the image plane z = 0 of {s} cuts an organ mesh.

The mesh is a closed, consistently wound `trimesh.Trimesh` in the organ frame {o} (metres, outward
face normals); ``sMo`` (4, 4) maps {o} points to {s}. The arithmetic is numpy's, the bookkeeping (side codes,
successors, the walk, the gathering) plain loops compiled by numba (`usvs.imaging.compiled_section`,
interpreted for a process's first few sections):

1. signed distances d = (sRo p + sto)_z of the vertices to the plane; a vertex exactly on the plane
   (d == 0) counts as below it (d > 0 is "above"), a consistent tie-break, so every loop still
   closes and a plane that only touches the mesh misses it;
2. a face is cut when its three vertices are not all on one side; its segment runs from the edge
   that the face winding traverses from above to below to the edge traversed from below to above.
   That orientation has the material on its left in the (x, y) image plane seen from +z, so outer
   boundaries are counter-clockwise and holes clockwise (paper eq 1 needs no particular winding);
3. intersection points are computed once per unique mesh edge, so consecutive segments share
   their endpoints exactly, and a successor array (the end edge of one segment is the start edge of
   the next) is walked into loops.

Everything that depends only on the mesh (unique edges, the edges of each face, face normals, the faces grouped
in small clusters of bounded radius, `face_clusters`) is precomputed once in a `MeshSlicer`; `section` keeps one
slicer per mesh object, rebuilt when the mesh data change. Step 2 looks only at the faces of the clusters whose
bounding sphere the plane may cut (a few % of a CT-like organ's 20 000 faces): every other cluster lies strictly
on one side, with a slack far above the rounding of the distances, so the cut faces, and everything after, are
those of the test of every face.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from usvs.deferred import Deferred, DeferredField
from usvs.imaging.compiled_section import END_SLOT, NON_MANIFOLD, START_SLOT, section_kernels
from usvs.vision.moments import signed_area

if TYPE_CHECKING:  # trimesh (half a second at import) only for mesh files; a generated organ is an OrganMesh
    import trimesh


class SectionError(ValueError):
    """A mesh that cannot be sectioned into closed contours (open, non-manifold or inconsistently wound)."""


@dataclass(frozen=True)
class Section:
    """One closed loop of the plane section of a mesh, in the image plane of {s}.

    contour: (N, 2) vertices (x, y) in metres in {s}, implicitly closed (contour[N−1] → contour[0]);
        material on the left: counter-clockwise for an outer boundary.
    normals: (N, 3) unit outward surface normal in {s} of the mesh face cut by the segment
        contour[k] → contour[k+1].
    faces: (N,) index of that mesh face.
    area: signed area in m² (Green's theorem), > 0 for a counter-clockwise loop.
    (`MeshSlicer` gives normals and area as `usvs.deferred.Deferred`: computed when first read, most runs never do.)
    n_loops: number of loops the plane cut in the mesh (this one included, holes counted).
    bounds: (x_min, y_min, x_max, y_max) of the contour in metres, or None (then `leaves_field_of_view`
        computes them).
    """

    contour: np.ndarray
    normals: np.ndarray = DeferredField()
    faces: np.ndarray
    area: float = DeferredField()
    n_loops: int
    bounds: tuple[float, float, float, float] | None = None


class FaceClusters(NamedTuple):
    """A mesh's faces grouped in K clusters of bounded radius (`face_clusters`).

    faces: (F,) face indices, cluster after cluster; corners: (F, 3) their vertex indices (the mesh's faces in that
    order); start: (K + 1,) cluster k is faces[start[k]:start[k + 1]]; centres: (K, 3) m in {o}; radii: (K,) m,
    every vertex of a cluster's faces within its radius of its centre.
    """

    faces: np.ndarray
    corners: np.ndarray
    start: np.ndarray
    centres: np.ndarray
    radii: np.ndarray


#: Faces per cell of `face_clusters`' grid, about (the per-frame cost: K cluster tests + the candidate clusters' faces).
FACES_PER_CLUSTER = 16


def face_clusters(vertices: np.ndarray, faces: np.ndarray, per_cluster: int = FACES_PER_CLUSTER) -> FaceClusters:
    """The faces (F, 3) of a mesh (vertices (V, 3), m) grouped by the cell of a cubic grid holding their centroid,
    the cell's side chosen so that a cell cut by the surface holds about `per_cluster` faces (its side² ≈
    per_cluster × the mean face area); each cluster's centre is the middle of its vertices' bounding box, its radius
    their largest distance to it. (Column by column: numpy's reductions over a short middle axis are slow.)"""
    a, b, c = (vertices[faces[:, k]] for k in range(3))  # (F, 3) each
    side = math.sqrt(per_cluster * 0.5 * float(_norms(np.cross(b - a, c - a)).mean()))
    side = side if side > 0.0 else 1.0  # (degenerate faces only: one cell)
    centroids = ((a + b + c) / 3.0).T.copy()  # (3, F)
    cells = np.floor((centroids - centroids.min(axis=1)[:, None]) / side).astype(np.int64)
    dims = cells.max(axis=1) + 1
    key = (cells[0] * dims[1] + cells[1]) * dims[2] + cells[2]
    order = np.argsort(key, kind="stable").astype(np.intp)
    key = key[order]
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    a, b, c = a[order], b[order], c[order]
    low = np.minimum.reduceat(np.minimum(np.minimum(a, b), c), start, axis=0)
    high = np.maximum.reduceat(np.maximum(np.maximum(a, b), c), start, axis=0)
    centres = 0.5 * (low + high)
    centre_of_face = np.repeat(centres, np.diff(np.r_[start, len(faces)]), axis=0)
    reach = np.maximum(np.maximum(_norms(a - centre_of_face), _norms(b - centre_of_face)), _norms(c - centre_of_face))
    return FaceClusters(order, np.ascontiguousarray(faces[order], dtype=np.intp),
                        np.r_[start, len(faces)].astype(np.intp), centres, np.maximum.reduceat(reach, start))


def _norms(v: np.ndarray) -> np.ndarray:
    """(N,) Euclidean norms of the rows of v (N, 3)."""
    return np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2 + v[:, 2] ** 2)


class MeshSlicer:
    """Precomputed plane sections of one closed mesh in {o}.

    Args:
        mesh: a watertight, consistently wound `trimesh.Trimesh` with outward normals (positive volume).

    Raises:
        SectionError: when the mesh is open, non-manifold or wound inward.
    """

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        if len(mesh.faces) == 0:
            raise SectionError("cannot section an empty mesh")
        if not mesh.is_watertight:
            raise SectionError("cannot section an open mesh: its sections would be open curves")
        if not mesh.is_winding_consistent:
            raise SectionError("cannot section a mesh whose face winding is inconsistent")
        if mesh.volume <= 0.0:
            raise SectionError("cannot section a mesh wound inward (negative volume): invert it first")
        self.vertices = np.array(mesh.vertices, dtype=float)  # (V, 3) m in {o}
        self.faces = np.array(mesh.faces, dtype=np.intp)  # (F, 3)
        self._f0, self._f1, self._f2 = (np.ascontiguousarray(self.faces[:, k]) for k in range(3))
        self.face_normals = np.array(mesh.face_normals, dtype=float)  # (F, 3) unit, outward, {o}
        self.edges = np.array(mesh.edges_unique, dtype=np.intp)  # (E, 2) vertex indices
        # slot k of face f is the directed edge (v_k -> v_k+1); trimesh lists mesh.edges in that order.
        self._face_edges_flat = np.array(mesh.edges_unique_inverse, dtype=np.intp)  # (3F,)
        n_faces = len(self.faces)  # the kernels' buffers (`usvs.imaging.compiled_section`)
        self._local = np.full(len(self.edges), -1, dtype=np.intp)
        self._succ, self._start_edge = np.empty(n_faces, dtype=np.intp), np.empty(n_faces, dtype=np.intp)
        self._order, self._loop_ends = np.empty(n_faces, dtype=np.intp), np.empty(n_faces, dtype=np.intp)
        self._visited = np.empty(n_faces, dtype=np.uint8)
        self._cut, self._code = np.empty(n_faces, dtype=np.intp), np.empty(n_faces, dtype=np.uint8)
        self._points, self._rotated = np.empty((n_faces, 3)), np.empty((n_faces, 2))
        self._d = np.empty(len(self.vertices))
        self._summary = np.empty(4)
        self.clusters = face_clusters(self.vertices, self.faces)
        self._scale_m = 3.0 * float(np.abs(self.vertices).max())  # ≥ |v|, |centre|, radius of every cluster

    def loops(self, sMo: np.ndarray) -> list[Section]:
        """All loops of the section by the plane z = 0 of {s}, largest signed area first.

        Args:
            sMo: (4, 4) pose of {o} in {s}.

        Returns:
            A list of `Section` (empty when the plane misses the mesh); holes have negative area.

        Raises:
            SectionError: a non-manifold cut.
        """
        sMo = np.array(sMo, dtype=float)  # (a copy: the sections' deferred normals read it)
        d = np.matmul(self.vertices, sMo[2, :3], out=self._d)
        d += sMo[2, 3]
        kernels = section_kernels()
        n_cut = kernels.near_side_codes(d, self._f0, self._f1, self._f2, sMo, self._scale_m, *self.clusters,
                                        self._cut, self._code)
        if n_cut == 0:
            return []
        cut = self._cut[:n_cut]
        n, n_loops = kernels.walked_segments(cut, self._code[:n_cut], self._face_edges_flat, START_SLOT, END_SLOT,
                                             self._local, self._succ, self._start_edge, self.edges, d, self.vertices,
                                             self._points, self._visited, self._order, self._loop_ends)
        if n == NON_MANIFOLD:  # a segment ending on an edge where none starts (the walk catches the rest)
            raise SectionError("non-manifold cut: the mesh is not a closed 2-manifold")
        if n_loops == NON_MANIFOLD:
            raise SectionError("non-manifold cut: a loop does not close")
        points = np.matmul(self._points[:n], sMo[:2, :3].T, out=self._rotated[:n])  # {o} → {s}
        points += sMo[:2, 3]
        order, loop_ends = self._order, self._loop_ends
        if n_loops == 1:
            return [self._make_section(kernels.gather_loop, points, cut, order[:n], sMo, 1)]
        starts = [0, *loop_ends[:n_loops - 1].tolist()]
        sections = [self._make_section(kernels.gather_loop, points, cut, order[a:b], sMo, n_loops)
                    for a, b in zip(starts, loop_ends[:n_loops].tolist(), strict=True)]
        sections.sort(key=lambda s: s.area, reverse=True)
        return sections

    def section(self, sMo: np.ndarray) -> Section | None:
        """The loop of largest (signed) area cut by the plane z = 0 of {s}; None when it misses the mesh."""
        loops = self.loops(sMo)
        return loops[0] if loops else None

    def _make_section(self, gather_loop: Callable, points: np.ndarray, cut: np.ndarray, order: np.ndarray,
                      sMo: np.ndarray, n_loops: int) -> Section:
        """One loop's `Section` (`usvs.imaging.compiled_section.gather_loop`, compiled or not), order (n,) its
        segments in walking order."""
        n = len(order)
        contour, faces, summary = np.empty((n, 2)), np.empty(n, dtype=np.intp), self._summary
        m = gather_loop(points, cut, order, contour, faces, summary)
        if m < n:
            contour, faces = contour[:m].copy(), faces[:m].copy()
        normals = Deferred(_rotated_normals, self.face_normals, faces, sMo)  # (own copies: the caller keeps sMo)
        return Section(contour, normals, faces, Deferred(signed_area, contour), n_loops, tuple(summary.tolist()))


def _rotated_normals(face_normals: np.ndarray, faces: np.ndarray, sMo: np.ndarray) -> np.ndarray:
    """(n, 3) the unit outward normals in {s} of the mesh faces (n,) of a section, from theirs in {o} (F, 3)."""
    return face_normals[faces] @ sMo[:3, :3].T


_SLICERS: dict[int, tuple[weakref.ref, tuple[int, int], MeshSlicer]] = {}


def slicer_for(mesh: trimesh.Trimesh) -> MeshSlicer:
    """The cached `MeshSlicer` of this mesh object, rebuilt when its vertices or faces change."""
    key = id(mesh)
    data_hash = (hash(mesh.vertices), hash(mesh.faces))  # trimesh's array hashes: cached until a write
    entry = _SLICERS.get(key)
    if entry is not None and entry[0]() is mesh and entry[1] == data_hash:
        return entry[2]
    slicer = MeshSlicer(mesh)
    _SLICERS[key] = (weakref.ref(mesh, lambda _ref, key=key: _SLICERS.pop(key, None)), data_hash, slicer)
    return slicer


def section(mesh: trimesh.Trimesh, sMo: np.ndarray) -> Section | None:
    """The B-scan section of a closed mesh: the loop of largest area cut by the plane z = 0 of {s}.

    Args:
        mesh: closed `trimesh.Trimesh` in {o}, metres, outward normals.
        sMo: (4, 4) pose of {o} in {s}.

    Returns:
        The `Section` (contour counter-clockwise, per-segment outward normals in {s}), or None when the
        plane misses the mesh.
    """
    return slicer_for(mesh).section(sMo)


def section_loops(mesh: trimesh.Trimesh, sMo: np.ndarray) -> list[Section]:
    """Every loop cut by the plane z = 0 of {s}, largest signed area first (holes last, negative area)."""
    return slicer_for(mesh).loops(sMo)


def leaves_field_of_view(section_or_contour: Section | np.ndarray | None, width_m: float, depth_m: float) -> bool:
    """Whether the section is not entirely inside the image.

    The image spans x ∈ [−width/2, width/2], y ∈ [0, depth] in {s} (metres). A missing section (None)
    or an empty contour counts as having left the field of view.

    Args:
        section_or_contour: a `Section`, a contour (N, 2) in metres in {s}, or None.
        width_m: image width (lateral, along x) in metres.
        depth_m: image depth (axial, along y) in metres.
    """
    if section_or_contour is None:
        return True
    half = 0.5 * width_m
    if isinstance(section_or_contour, Section) and section_or_contour.bounds is not None:
        x_min, y_min, x_max, y_max = section_or_contour.bounds  # (a mesh section's contour: finite)
        return x_min < -half or x_max > half or y_min < 0.0 or y_max > depth_m
    contour = section_or_contour.contour if isinstance(section_or_contour, Section) else section_or_contour
    contour = np.asarray(contour, dtype=float)
    if contour.size == 0:
        return True
    (x_min, y_min), (x_max, y_max) = contour.min(axis=0).tolist(), contour.max(axis=0).tolist()
    if math.isnan(x_min + y_min + x_max + y_max):  # a NaN coordinate hides the others' extremes: each point
        x, y = contour[:, 0], contour[:, 1]
        return bool((x < -half).any() or (x > half).any() or (y < 0.0).any() or (y > depth_m).any())
    return x_min < -half or x_max > half or y_min < 0.0 or y_max > depth_m
