"""The mesh section's loops, written once as plain Python loops and compiled by numba where it pays.

`usvs.imaging.section.MeshSlicer` cuts a closed triangle mesh by the plane z = 0 of {s} every image (25 Hz):
the signed distance of every vertex, the side code of every face, one segment per cut face, the intersection
point on each segment's start edge, the successor map and its walk into loops. As numpy calls, a mesh of 2000
faces costs ~70 µs; compiled, a few µs. The kernels follow `usvs.sim.compiled`'s pattern: plain functions on
numpy arrays (loops and ``math``), `usvs.sim.compiled.jitted` compiles them; `section_kernels` keeps them interpreted
for the first `PLAIN_CALLS` sections of a process unless numba is loaded already, so a scene's build and its first
frame never import numba (a handful of sections, ~2 ms each interpreted), while the loop and a pose search do.

Face side code: bit k set when vertex k of the face is above the plane (d > 0, a vertex on the plane counts as
below); codes 1..6 are cut. For a cut face the segment starts on slot START[code] and ends on slot END[code] of the
face's edges, slot k being the directed edge (v_k → v_{k+1}): the start edge goes from above to below in the
face winding, so the material lies on the segment's left seen from +z.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from usvs.sim import compiled

START_SLOT = np.array([0, 0, 1, 1, 2, 0, 2, 0], dtype=np.int64)
END_SLOT = np.array([0, 2, 0, 2, 1, 1, 0, 0], dtype=np.int64)
NON_MANIFOLD = -1
"""`cut_segments`' and `walk_loops`' answer for a cut that is not a set of closed loops."""
PLAIN_CALLS = 8
"""Sections of a process run interpreted before the kernels are compiled (unless numba is loaded already)."""

_sections = [0]


def section_kernels() -> tuple[Callable, Callable, Callable]:
    """(`cut_segments`, `walk_loops`, `gather_loop`) for one more section: compiled (`usvs.sim.compiled.jitted`)
    once numba is loaded or after `PLAIN_CALLS` sections in the process, else interpreted (the same floats: no
    fast-math)."""
    _sections[0] += 1
    kernels = (cut_segments, walk_loops, gather_loop)
    if _sections[0] > PLAIN_CALLS or compiled.numba_loaded():
        return tuple(compiled.jitted(k) for k in kernels)
    return kernels


def cut_segments(vertices: np.ndarray, faces: np.ndarray, face_edges: np.ndarray, edges: np.ndarray,
                 sMo: np.ndarray, start_slot: np.ndarray, end_slot: np.ndarray, local: np.ndarray,
                 d: np.ndarray, cut: np.ndarray, succ: np.ndarray, start_edge: np.ndarray,
                 points: np.ndarray) -> int:
    """The segments of the section of a closed mesh by the plane z = 0 of {s}; returns their number n.

    Inputs: vertices (V, 3) m in {o}, faces (F, 3) int64, face_edges (3F,) the unique edge of each face slot,
    edges (E, 2) vertex indices, sMo (4, 4), `START_SLOT`, `END_SLOT`. Scratch: local (E,) int64 all −1 (left so),
    d (V,). Outputs, first n rows: cut (F,) the cut faces in index order, succ (F,) the segment that follows each
    (its start edge is this one's end edge), start_edge (F,), points (F, 2) the intersection (x, y) in {s} on each
    start edge, p = a + t·(b − a) with t = d_a/(d_a − d_b), computed once per edge so consecutive segments share
    their endpoints exactly. Returns `NON_MANIFOLD` when a segment ends on an edge where none starts.
    """
    for v in range(vertices.shape[0]):
        d[v] = vertices[v, 0] * sMo[2, 0] + vertices[v, 1] * sMo[2, 1] + vertices[v, 2] * sMo[2, 2] + sMo[2, 3]
    n = 0
    for f in range(faces.shape[0]):
        code = (d[faces[f, 0]] > 0.0) + 2 * (d[faces[f, 1]] > 0.0) + 4 * (d[faces[f, 2]] > 0.0)
        if 0 < code < 7:
            cut[n] = f
            start_edge[n] = face_edges[3 * f + start_slot[code]]
            succ[n] = face_edges[3 * f + end_slot[code]]  # (the end edge, until mapped below)
            local[start_edge[n]] = n
            n += 1
    closed = True
    for k in range(n):
        succ[k] = local[succ[k]]
        closed = closed and succ[k] >= 0
    for k in range(n):
        a, b = edges[start_edge[k], 0], edges[start_edge[k], 1]
        t = d[a] / (d[a] - d[b])
        x = vertices[a, 0] + t * (vertices[b, 0] - vertices[a, 0])
        y = vertices[a, 1] + t * (vertices[b, 1] - vertices[a, 1])
        z = vertices[a, 2] + t * (vertices[b, 2] - vertices[a, 2])
        points[k, 0] = x * sMo[0, 0] + y * sMo[0, 1] + z * sMo[0, 2] + sMo[0, 3]
        points[k, 1] = x * sMo[1, 0] + y * sMo[1, 1] + z * sMo[1, 2] + sMo[1, 3]
        local[start_edge[k]] = -1
    return n if closed else NON_MANIFOLD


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


def gather_loop(points: np.ndarray, cut: np.ndarray, order: np.ndarray, face_normals: np.ndarray, sMo: np.ndarray,
                contour: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> int:
    """One loop's contour in walking order; returns its number of vertices m (the first m rows written).

    contour (n, 2) ← points[order] (m, {s}), faces (n,) ← cut[order], normals (n, 3) ← the outward unit normal in
    {s} of each face, sRo · face_normals[face]. Zero-length segments (a vertex on the plane yields the same point
    on two edges: contour[k] == contour[k+1], cyclically) are dropped, unless fewer than 3 vertices would remain.
    """
    n = order.shape[0]
    drop = 0
    for i in range(n):
        j = order[(i + 1) % n]
        same = points[order[i], 0] == points[j, 0] and points[order[i], 1] == points[j, 1]
        drop += same
    m = 0
    for i in range(n):
        k = order[i]
        j = order[(i + 1) % n]
        if drop > 0 and n - drop >= 3 and points[k, 0] == points[j, 0] and points[k, 1] == points[j, 1]:
            continue
        contour[m, 0], contour[m, 1] = points[k, 0], points[k, 1]
        faces[m] = f = cut[k]
        for r in range(3):
            normals[m, r] = (sMo[r, 0] * face_normals[f, 0] + sMo[r, 1] * face_normals[f, 1]
                             + sMo[r, 2] * face_normals[f, 2])
        m += 1
    return m
