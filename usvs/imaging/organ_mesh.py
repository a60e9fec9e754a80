"""A generated organ's closed triangle mesh without importing trimesh: its arrays and the few properties a run reads.

`trimesh` costs about half a second at import (networkx, scipy.spatial, scipy.optimize, shapely, rtree), more
than the rest of the time to the first frame. The built-in organs (`usvs.imaging.organs`: ellipsoid, egg) are
computed from numpy arrays, and a run only reads their vertices, faces, volume, bounds, face normals, unique
edges and closedness (`usvs.sim.world`, `usvs.imaging.section.MeshSlicer`). `OrganMesh` computes those here,
with trimesh's own arithmetic (the same floats, bit for bit, and the same edge order: tests/test_organ_mesh.py
compares them with trimesh's), and hands every other attribute to a `trimesh.Trimesh` of the same arrays
(``process=False``), built on first use (`to_trimesh`). The mesh is immutable: its arrays are read-only and
trimesh's in-place methods are refused (``mesh.copy()`` is a `trimesh.Trimesh` to change).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

_IN_PLACE = frozenset({
    "apply_transform", "apply_scale", "apply_translation", "apply_obb", "invert", "fix_normals", "fill_holes",
    "merge_vertices", "update_faces", "update_vertices", "remove_unreferenced_vertices", "remove_degenerate_faces",
    "remove_duplicate_faces", "remove_infinite_values", "unmerge_vertices", "process", "rezero",
})
"""trimesh's methods that change a mesh in place: refused by `OrganMesh` (they would change its trimesh only)."""
_TOL_ZERO = float(np.finfo(np.float64).resolution * 100)
"""trimesh.util.TOL_ZERO: a face whose cross product is no longer than this has no normal (zeros)."""


class _FixedArray(np.ndarray):
    """A read-only array whose hash is its content's, fixed when `OrganMesh` makes it (trimesh's arrays hash
    their content too: `usvs.imaging.section.slicer_for` keys its cache on ``hash(mesh.vertices)``). Arrays
    derived from it hash their own content."""

    _fixed_hash: int | None = None

    def __hash__(self) -> int:
        if self._fixed_hash is not None:
            return self._fixed_hash
        return hash((self.shape, self.dtype.str, np.ascontiguousarray(self).tobytes()))


def _fixed(values, dtype) -> _FixedArray:
    array = np.array(values, dtype=dtype).view(_FixedArray)
    array.flags.writeable = False
    array._fixed_hash = None
    array._fixed_hash = hash(array)
    return array


class OrganMesh:
    """A closed triangle mesh in {o}: vertices (V, 3) float64 m, faces (F, 3) int64 vertex indices.

    Reads `vertices`, `faces`, `triangles`, `volume`, `bounds`, `face_normals`, `edges_unique`,
    `edges_unique_inverse`, `is_watertight` and `is_winding_consistent` without trimesh; any other attribute
    of `trimesh.Trimesh` is the one of `to_trimesh()`.
    """

    def __init__(self, vertices, faces) -> None:
        self._vertices = _fixed(vertices, np.float64)
        self._faces = _fixed(faces, np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"vertices (V, 3) and faces (F, 3) expected, got {self.vertices.shape} and "
                             f"{self.faces.shape}")
        self.metadata: dict = {}

    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) float64 m, read-only (a property: the cached properties below are of these arrays)."""
        return self._vertices

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 vertex indices, read-only."""
        return self._faces

    def __reduce__(self) -> tuple:  # picklable (dask) without its trimesh, its metadata kept
        return (type(self), (np.asarray(self.vertices), np.asarray(self.faces)), {"metadata": dict(self.metadata)})

    def __repr__(self) -> str:
        return f"<OrganMesh(vertices.shape={self.vertices.shape}, faces.shape={self.faces.shape})>"

    def to_trimesh(self):
        """The `trimesh.Trimesh` of the same arrays (``process=False``), made once (trimesh imported then)."""
        mesh = self.__dict__.get("_trimesh")
        if mesh is None:
            import trimesh  # here: half a second at import, which a run of a generated organ does not need

            mesh = self.__dict__["_trimesh"] = trimesh.Trimesh(self.vertices, self.faces, process=False)
            mesh.metadata.update(self.metadata)
        return mesh

    def __getattr__(self, name: str):
        if name.startswith("__") or name == "_trimesh":
            raise AttributeError(name)
        if name in _IN_PLACE:
            raise AttributeError(f"OrganMesh is immutable: {name} would change its trimesh only (use mesh.copy(), "
                                 "a trimesh.Trimesh)")
        return getattr(self.to_trimesh(), name)

    @cached_property
    def triangles(self) -> np.ndarray:
        """(F, 3 vertices, 3) float64 m: the corners of each face."""
        return np.asarray(self.vertices)[self.faces]

    @cached_property
    def _crosses(self) -> np.ndarray:
        """(F, 3) the cross product (v1 − v0) × (v2 − v1) of each face (trimesh.triangles.cross)."""
        vectors = self.triangles[:, 1:, :] - self.triangles[:, :2, :]
        return np.cross(vectors[:, 0], vectors[:, 1])

    @cached_property
    def volume(self) -> float:
        """Enclosed volume, m³ (positive for outward normals): trimesh's surface integral (its mass_properties,
        offset to the centre of a sample of faces' box, with the cross products of the faces unshifted)."""
        triangles = self.triangles
        sample = triangles[:: len(triangles) // 10 + 1].reshape((-1, 3))
        triangles = triangles - (sample.min(axis=0) + sample.max(axis=0)) / 2.0
        f1 = triangles[:, 0, :] + triangles[:, 1, :] + triangles[:, 2, :]
        return float((self._crosses[:, 0] * f1[:, 0]).sum() / np.float64(6))

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) m: the [min, max] corners of the box of the vertices the faces use."""
        used = np.asarray(self.vertices)[np.unique(self.faces)]
        return np.array([used.min(axis=0), used.max(axis=0)])

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit outward normals (trimesh's unitize of the cross products; a degenerate face gets zeros)."""
        crosses = self._crosses
        norm = np.sqrt(np.dot(crosses * crosses, [1.0] * 3))
        valid = norm > _TOL_ZERO
        norm[valid] **= -1
        unit = crosses * norm.reshape((-1, 1))
        normals = np.zeros((len(crosses), 3))
        normals[valid] = unit[valid]
        return normals

    @cached_property
    def edges(self) -> np.ndarray:
        """(3F, 2) directed edges, face by face: (v0, v1), (v1, v2), (v2, v0)."""
        return np.asarray(self.faces)[:, [0, 1, 1, 2, 2, 0]].reshape((-1, 2))

    @cached_property
    def _unique_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The index (E,) of each unique undirected edge's first occurrence in `edges`, the inverse (3F,), and
        the count (E,), in trimesh's order (grouping.unique_rows of the sorted edges: rows packed in uint64)."""
        edges_sorted = np.sort(self.edges, axis=1)
        shift = 2**31
        packed = np.zeros(len(edges_sorted), dtype=np.uint64)
        for offset, column in enumerate((edges_sorted.T + shift).astype(np.uint64)):
            np.bitwise_xor(packed, column << np.uint64(offset * 32), out=packed)
        _, index, inverse, counts = np.unique(packed, return_index=True, return_inverse=True, return_counts=True)
        return index, inverse.ravel(), counts

    @property
    def edges_unique(self) -> np.ndarray:
        """(E, 2) int64: each undirected edge once, vertex indices ascending (trimesh's order)."""
        return np.sort(self.edges[self._unique_edges[0]], axis=1)

    @property
    def edges_unique_inverse(self) -> np.ndarray:
        """(3F,) int64: the index in `edges_unique` of each directed edge of `edges`."""
        return self._unique_edges[1]

    @cached_property
    def is_watertight(self) -> bool:
        """Whether every undirected edge belongs to exactly two faces."""
        return bool(len(self.faces) > 0 and np.all(self._unique_edges[2] == 2))

    @cached_property
    def is_winding_consistent(self) -> bool:
        """Whether each edge shared by two faces runs in opposite directions in them (trimesh: edges of other
        multiplicities are not compared)."""
        if len(self.faces) == 0:
            return False
        _, inverse, counts = self._unique_edges
        forward = self.edges[:, 0] < self.edges[:, 1]
        forwards = np.bincount(inverse, weights=forward, minlength=len(counts))
        return bool(np.all(forwards[counts == 2] == 1))
