"""The mesh section's loops, written once as plain Python loops and compiled by numba where it pays.

`usvs.imaging.section.MeshSlicer` cuts a closed triangle mesh by the plane z = 0 of {s} every image (25 Hz):
one segment per cut face and the successor map, its walk into loops and their gathering: loops over the n
segments (~100), as numpy calls ~40 µs of a 2000-face mesh's ~70. The arithmetic over the mesh (the vertices'
distances, the faces' side codes) and the intersection points and normals stay numpy's: vectorised where the
interpreted kernels would be slow, and bit for bit the floats the section always had (BLAS rounds its small
products with fused multiply-adds that a loop would not reproduce).
The kernels follow `usvs.sim.compiled`'s pattern: plain functions on numpy arrays (loops only),
`usvs.sim.compiled.jitted` compiles them; `section_kernels` keeps them interpreted for the first `PLAIN_CALLS`
sections of a process unless numba is loaded already, so a scene's build and its first frame never import numba
(a handful of sections, ~1 ms each interpreted), while the loop and a pose search do.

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
"""`link_segments`' and `walk_loops`' answer for a cut that is not a set of closed loops."""
PLAIN_CALLS = 8
"""Sections of a process run interpreted before the kernels are compiled (unless numba is loaded already)."""

_sections = [0]


def section_kernels() -> tuple[Callable, Callable, Callable]:
    """(`link_segments`, `walk_loops`, `gather_loop`) for one more section: compiled (`usvs.sim.compiled.jitted`)
    once numba is loaded or after `PLAIN_CALLS` sections in the process, else interpreted (the same floats: no
    fast-math)."""
    _sections[0] += 1
    kernels = (link_segments, walk_loops, gather_loop)
    if _sections[0] > PLAIN_CALLS or compiled.numba_loaded():
        return tuple(compiled.jitted(k) for k in kernels)
    return kernels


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


def gather_loop(points: np.ndarray, cut: np.ndarray, order: np.ndarray, contour: np.ndarray,
                faces: np.ndarray) -> int:
    """One loop's contour in walking order; returns its number of vertices m (the first m rows written).

    contour (n, 2) ← points[order] (m, {s}), faces (n,) ← cut[order]. Zero-length segments (a vertex on the
    plane yields the same point on two edges: contour[k] == contour[k+1], cyclically) are dropped, unless fewer
    than 3 vertices would remain.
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
    return m
