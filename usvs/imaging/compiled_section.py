"""The mesh section's loops, written once as plain Python loops and compiled by numba where it pays.

`usvs.imaging.section.MeshSlicer` cuts a closed triangle mesh by the plane z = 0 of {s} every image (25 Hz):
one segment per cut face and the successor map, its walk into loops and their gathering: loops over the n
segments (~100), as numpy calls ~40 µs of a 2000-face mesh's ~70. The arithmetic over the mesh (the vertices'
distances, the faces' side codes) and the intersection points and normals stay numpy's: vectorised where the
interpreted kernels would be slow, and bit for bit the floats the section always had (BLAS rounds its small
products with fused multiply-adds that a loop would not reproduce).
Compiled, the faces' side codes also come from a kernel (`near_side_codes`: only the faces of the clusters whose
bounding sphere the plane may cut, `usvs.imaging.section.face_clusters`, a few % of a CT-like organ's, instead of
numpy's five passes over every face), and the intersection points in {o} from another (`segment_points`): integer
work,
comparisons and the same element-wise float operations as numpy's, so the same bits; the rotation of the points
into {s} stays numpy's product. A section is three calls: the side codes, then the segments linked, their points
and their walk into loops (`walked_segments`), then each loop gathered (`gather_loop`).
The kernels follow `usvs.sim.compiled`'s pattern: plain functions on numpy arrays (loops only),
`usvs.sim.compiled.jitted` compiles them; `section_kernels` keeps them interpreted for the first
sections of a process unless numba is loaded already, so a scene's build and its first frame never import numba
(a handful of sections, ~1 ms each interpreted; the side codes then by `side_codes_vectorised`, a loop over every
face being slow interpreted), while the loop and a pose search do.

Face side code: bit k set when vertex k of the face is above the plane (d > 0, a vertex on the plane counts as
below); codes 1..6 are cut. For a cut face the segment starts on slot START[code] and ends on slot END[code] of the
face's edges, slot k being the directed edge (v_k → v_{k+1}): the start edge goes from above to below in the
face winding, so the material lies on the segment's left seen from +z.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from usvs.sim import compiled

START_SLOT = np.array([0, 0, 1, 1, 2, 0, 2, 0], dtype=np.int64)
END_SLOT = np.array([0, 2, 0, 2, 1, 1, 0, 0], dtype=np.int64)
NON_MANIFOLD = -1
"""`link_segments`' and `walk_loops`' answer for a cut that is not a set of closed loops."""

#: Relative slack of the clusters' plane test (`near_side_codes`): the rounding of the distances is ~1e-16.
CLUSTER_SLACK = 1e-9


class SectionKernels(NamedTuple):
    """The section's kernels for one section (`section_kernels`), each compiled or interpreted."""

    near_side_codes: Callable
    walked_segments: Callable
    gather_loop: Callable


def section_kernels() -> SectionKernels:
    """The `SectionKernels` for one more section: compiled once it pays (`usvs.sim.compiled.compiled_once_it_pays`,
    counted on `near_side_codes`: once numba is loaded or after a few sections in the process), else interpreted, with
    `near_side_codes_vectorised` for `near_side_codes` (the same floats and integers either way: no fast-math)."""
    if _compiled:
        return _compiled[0]
    if compiled.compiled_once_it_pays(near_side_codes) is None:
        return SectionKernels(near_side_codes_vectorised, walked_segments, gather_loop)
    kernels = (near_side_codes, walked_segments, gather_loop)
    _compiled.append(SectionKernels(*(compiled.jitted(k) for k in kernels)))
    return _compiled[0]


_compiled: list[SectionKernels] = []


def side_codes_vectorised(d: np.ndarray, f0: np.ndarray, f1: np.ndarray, f2: np.ndarray, cut: np.ndarray,
                          code: np.ndarray) -> int:
    """The cut faces and their side codes, by numpy over every face; returns their number n (the interpreted
    sections' `near_side_codes`, for which a Python loop over the faces would be slow).

    d (V,) the vertices' signed distances to the plane (m), f0, f1, f2 (F,) the faces' vertex indices. Outputs
    (first n entries): cut (F,) the indices of the cut faces (codes 1..6) in index order, code (F,) uint8 their
    side codes (module docstring: bit k set when d > 0 at vertex k).
    """
    above = (d > 0.0).view(np.uint8)
    codes = above[f0] | (above[f1] << 1) | (above[f2] << 2)
    faces = np.flatnonzero(codes - np.uint8(1) < 6)  # codes 1..6 (uint8: 0 wraps to 255)
    n = faces.size
    cut[:n], code[:n] = faces, codes[faces]
    return n


def near_side_codes(d: np.ndarray, f0: np.ndarray, f1: np.ndarray, f2: np.ndarray, sMo: np.ndarray,
                    mesh_scale: float, cluster_faces: np.ndarray, cluster_corners: np.ndarray,
                    cluster_start: np.ndarray, centres: np.ndarray, radii: np.ndarray, cut: np.ndarray,
                    code: np.ndarray) -> int:
    """`side_codes_vectorised` (same contract, same answers: the cut faces in index order and their codes) looking
    only at the faces of the clusters the plane may cut; returns their number n.

    The plane z = 0 of {s}: its normal n = sMo[2, :3] in {o} and offset c = sMo[2, 3] (d = n·v + c, sMo (4, 4)).
    The faces are grouped in K clusters (`usvs.imaging.section.face_clusters`): cluster k holds the faces
    cluster_faces[cluster_start[k]:cluster_start[k + 1]] (their vertex indices: the same rows of cluster_corners
    (F, 3)), whose vertices lie within radii[k] (m) of centres[k] (K, 3) in {o}. When |n·centre + c| exceeds |n|
    times that radius plus the slack `CLUSTER_SLACK` × (1 + |c| + |n| × mesh_scale) (m; mesh_scale bounds |v|,
    |centre| and every radius), which bounds every rounding of d, of |n| and of this test (~1e-16 m) by far, every
    vertex of the cluster has the centre's side strictly (d > 0 everywhere, or d < 0): no face of it is cut; a pose
    that is not finite looks at every cluster. f0, f1, f2 are `side_codes_vectorised`'s (unused: the clusters'
    copy is read in their order).
    """
    nx, ny, nz, c = sMo[2, 0], sMo[2, 1], sMo[2, 2], sMo[2, 3]
    scale = math.sqrt(nx * nx + ny * ny + nz * nz)
    slack = CLUSTER_SLACK * (1.0 + abs(c) + scale * mesh_scale)
    if not math.isfinite(slack):
        slack = math.inf
    n = 0
    for k in range(centres.shape[0]):
        s = centres[k, 0] * nx + centres[k, 1] * ny + centres[k, 2] * nz + c
        if abs(s) > radii[k] * scale + slack:  # (NaN compares false: the cluster is looked at)
            continue
        for i in range(cluster_start[k], cluster_start[k + 1]):
            side = ((d[cluster_corners[i, 0]] > 0.0) + 2 * (d[cluster_corners[i, 1]] > 0.0)
                    + 4 * (d[cluster_corners[i, 2]] > 0.0))
            if 0 < side < 7:
                cut[n] = 8 * cluster_faces[i] + side  # (sorted below by face, the code riding along)
                n += 1
    cut[:n].sort()
    for i in range(n):
        code[i] = cut[i] & 7
        cut[i] >>= 3
    return n


def near_side_codes_vectorised(d: np.ndarray, f0: np.ndarray, f1: np.ndarray, f2: np.ndarray, sMo: np.ndarray,
                               mesh_scale: float, cluster_faces: np.ndarray, cluster_corners: np.ndarray,
                               cluster_start: np.ndarray, centres: np.ndarray, radii: np.ndarray, cut: np.ndarray,
                               code: np.ndarray) -> int:
    """`near_side_codes` interpreted: `side_codes_vectorised` over every face (the plane's pose and the clusters
    unused)."""
    return side_codes_vectorised(d, f0, f1, f2, cut, code)


@compiled.callable_from_kernels
def link_segments(cut: np.ndarray, code: np.ndarray, face_edges: np.ndarray, start_slot: np.ndarray,
                  end_slot: np.ndarray, local: np.ndarray, succ: np.ndarray, start_edge: np.ndarray) -> int:
    """The successor map of the section's segments, one per cut face; returns their number n, or `NON_MANIFOLD`
    when a segment ends on an edge where none starts.

    Inputs: cut (n,) the cut faces in index order, code (n,) their side codes (1..6), face_edges (3F,) the unique
    edge of each face slot, `START_SLOT`, `END_SLOT`. Scratch: local (E,) int64 all −1 (left so). Outputs (first n
    entries): start_edge (F,) the edge each segment starts on, succ (F,) the segment that follows each (its start
    edge is this one's end edge). No float arithmetic: the caller computes the side codes and the points with numpy,
    as the section always did.
    """
    n = cut.shape[0]
    for k in range(n):
        base = 3 * cut[k]
        start_edge[k] = face_edges[base + start_slot[code[k]]]
        succ[k] = face_edges[base + end_slot[code[k]]]  # (the end edge, until mapped below)
        local[start_edge[k]] = k
    closed = True
    for k in range(n):
        succ[k] = local[succ[k]]
        closed = closed and succ[k] >= 0
    for k in range(n):
        local[start_edge[k]] = -1
    return n if closed else NON_MANIFOLD


@compiled.callable_from_kernels
def segment_points(start_edge: np.ndarray, n: int, edges: np.ndarray, d: np.ndarray, vertices: np.ndarray,
                   out: np.ndarray) -> None:
    """out (n, 3) m in {o} ← the point where each of the n segments starts: on its start edge (a, b) = edges
    [start_edge[k]] (E, 2), p = v_a + t·(v_b − v_a) with t = d_a / (d_a − d_b) (vertices (V, 3) m in {o}, d (V,)
    their signed distances), numpy's element-wise ``va + t * (vb - va)`` bit for bit."""
    for k in range(n):
        a, b = edges[start_edge[k], 0], edges[start_edge[k], 1]
        t = d[a] / (d[a] - d[b])
        for c in range(3):
            out[k, c] = vertices[a, c] + t * (vertices[b, c] - vertices[a, c])


@compiled.callable_from_kernels
def walk_loops(succ: np.ndarray, n: int, visited: np.ndarray, order: np.ndarray, loop_ends: np.ndarray) -> int:
    """The cycles of the successor map succ (first n entries) of the cut segments, each from its lowest unvisited
    segment in walking order: order (n,) the segments loop after loop, loop_ends (n,) where each loop ends in order;
    visited (n,) uint8 scratch. Returns the number of loops, or `NON_MANIFOLD` when a walk does not come back to
    its first segment."""
    for k in range(n):
        visited[k] = 0
    m = loops = 0
    for first in range(n):
        if visited[first]:
            continue
        k = first
        while not visited[k]:
            visited[k] = 1
            order[m] = k
            m += 1
            k = succ[k]
        if k != first:
            return NON_MANIFOLD
        loop_ends[loops] = m
        loops += 1
    return loops


def walked_segments(cut: np.ndarray, code: np.ndarray, face_edges: np.ndarray, start_slot: np.ndarray,
                    end_slot: np.ndarray, local: np.ndarray, succ: np.ndarray, start_edge: np.ndarray,
                    edges: np.ndarray, d: np.ndarray, vertices: np.ndarray, points: np.ndarray, visited: np.ndarray,
                    order: np.ndarray, loop_ends: np.ndarray) -> tuple[int, int]:
    """The n cut faces' segments (cut, code (n,): `near_side_codes`' first n entries) linked (`link_segments`), their
    start points in {o} (`segment_points`) and their loops (`walk_loops`), in one call: returns (n, the number of
    loops), (`NON_MANIFOLD`, 0) when a segment ends on an edge where none starts, (n, `NON_MANIFOLD`) when a walk
    does not close. Arrays as those kernels' (face_edges (3F,), `START_SLOT`, `END_SLOT`, local (E,) all −1, left
    so; the others outputs or scratch)."""
    n = link_segments(cut, code, face_edges, start_slot, end_slot, local, succ, start_edge)
    if n == NON_MANIFOLD:
        return NON_MANIFOLD, 0
    segment_points(start_edge, n, edges, d, vertices, points)
    return n, walk_loops(succ, n, visited, order, loop_ends)


def gather_loop(points: np.ndarray, cut: np.ndarray, order: np.ndarray, contour: np.ndarray,
                faces: np.ndarray, summary: np.ndarray) -> int:
    """One loop's contour in walking order; returns its number of vertices m (the first m rows written).

    contour (n, 2) ← points[order] (m, {s}), faces (n,) ← cut[order]. Zero-length segments (a vertex on the
    plane yields the same point on two edges: contour[k] == contour[k+1], cyclically) are dropped, unless fewer
    than 3 vertices would remain. summary (4,) ← the contour's bounds x_min, y_min, x_max, y_max (m) (its area is
    numpy's shoelace sum, `usvs.vision.moments.signed_area`: a running sum here would differ in the last bits).
    """
    n = order.shape[0]
    drop = 0
    for i in range(n):
        k, j = order[i], order[(i + 1) % n]
        drop += points[k, 0] == points[j, 0] and points[k, 1] == points[j, 1]
    m = 0
    for i in range(n):
        k, j = order[i], order[(i + 1) % n]
        if drop > 0 and n - drop >= 3 and points[k, 0] == points[j, 0] and points[k, 1] == points[j, 1]:
            continue
        contour[m, 0], contour[m, 1] = points[k, 0], points[k, 1]
        faces[m] = cut[k]
        m += 1
    x_min = x_max = contour[0, 0]
    y_min = y_max = contour[0, 1]
    for i in range(m):
        x, y = contour[i, 0], contour[i, 1]
        x_min, x_max, y_min, y_max = min(x_min, x), max(x_max, x), min(y_min, y), max(y_max, y)
    summary[0], summary[1], summary[2], summary[3] = x_min, y_min, x_max, y_max
    return m
