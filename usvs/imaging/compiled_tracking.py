"""Loop tracking's certificate kernels: the geometry that lets `usvs.imaging.tracking.LoopTracker.update` skip the
raster when it cannot change the frame's event, written once as plain Python loops and compiled by numba where it pays.

The certificate (`usvs.imaging.tracking.raster_iou_surely_at_least`) needs, for the last frame's loop A (N, 2) and
this frame's loop B (M, 2), both closed polygons (the last vertex joins the first; metres or any unit):

- `polygon_measures`: B's shoelace area, both perimeters and bounding boxes (the raster's pixel);
- `ladder_reach`: how far from ∂A the triangles of a ladder between A and B reach, a closed strip of
  N + M triangles, each an edge of A or of B and the vertex of the other loop it is joined to (greedy: the shorter
  next rung first). Whatever the rungs, the triangles' oriented boundaries sum to ∂A − ∂B, so the winding numbers
  satisfy w_A − w_B = Σ w_T: the symmetric difference of the even-odd fills lies in the triangles' union, and so
  does ∂B, both within ρ of ∂A;
- `is_simple`: whether B is a simple polygon (no two edges meet but neighbours at their common vertex; decided
  conservatively: an intersection test too close to call counts as a crossing), so that its fill is its
  interior of winding number 1 and its area the shoelace's.

The kernels follow `usvs.sim.compiled`'s pattern (`usvs.imaging.compiled_section`): interpreted, they give the same
answers, only slower; `certificate_kernels` hands them compiled once it pays (else None: the tracker then rasterises,
as it always did).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from usvs.sim import compiled


class CertificateKernels(NamedTuple):
    """The certificate's kernels (`certificate_kernels`), compiled."""

    polygon_measures: Callable
    ladder_reach: Callable
    is_simple: Callable


def certificate_kernels() -> CertificateKernels | None:
    """The compiled `CertificateKernels` once they pay (`usvs.sim.compiled.compiled_once_it_pays`, counted on
    `ladder_reach`: once numba is loaded or after a few frames in the process), else None."""
    if _compiled:
        return _compiled[0]
    if compiled.compiled_once_it_pays(ladder_reach) is None:
        return None
    _compiled.append(CertificateKernels(*(compiled.jitted(k) for k in (polygon_measures, ladder_reach, is_simple))))
    return _compiled[0]


_compiled: list[CertificateKernels] = []


def polygon_measures(p: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """(signed shoelace area (positive counter-clockwise), perimeter, x_min, x_max, y_min, y_max) of the closed
    polygon p (N, 2), N ≥ 1. The area's cross products are taken about p[0] (the same area; about the origin they
    would lose its digits far from it: a 4 cm loop 10⁶ units away is 16 % off)."""
    n = p.shape[0]
    twice_area, length = 0.0, 0.0
    ox, oy = p[0, 0], p[0, 1]
    x_lo, x_hi, y_lo, y_hi = ox, ox, oy, oy
    for k in range(n):
        x0, y0 = p[k, 0], p[k, 1]
        x1, y1 = p[(k + 1) % n, 0], p[(k + 1) % n, 1]
        twice_area += (x0 - ox) * (y1 - oy) - (x1 - ox) * (y0 - oy)
        length += np.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2)
        x_lo, x_hi, y_lo, y_hi = min(x_lo, x0), max(x_hi, x0), min(y_lo, y0), max(y_hi, y0)
    return 0.5 * twice_area, length, x_lo, x_hi, y_lo, y_hi


@compiled.callable_from_kernels
def _to_segment2(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Squared distance from the point (px, py) to the segment (ax, ay) → (bx, by)."""
    ux, uy, wx, wy = bx - ax, by - ay, px - ax, py - ay
    span = ux * ux + uy * uy
    t = 0.0 if span == 0.0 else min(max((wx * ux + wy * uy) / span, 0.0), 1.0)
    return (wx - t * ux) ** 2 + (wy - t * uy) ** 2


@compiled.callable_from_kernels
def _fan_reach2(b: np.ndarray, j: int, j1: int, a: np.ndarray, h: int, i: int, i1: int) -> float:
    """How far the triangle (a_i, b_j, b_j1) reaches from ∂a, squared, at most: its distance to the edge a_h → a_i
    or a_i → a_i1 (convex, 0 at a_i: its largest at b_j or b_j1), the better one."""
    ax, ay = a[i, 0], a[i, 1]
    before = max(_to_segment2(b[j, 0], b[j, 1], a[h, 0], a[h, 1], ax, ay),
                 _to_segment2(b[j1, 0], b[j1, 1], a[h, 0], a[h, 1], ax, ay))
    after = max(_to_segment2(b[j, 0], b[j, 1], ax, ay, a[i1, 0], a[i1, 1]),
                _to_segment2(b[j1, 0], b[j1, 1], ax, ay, a[i1, 0], a[i1, 1]))
    return min(before, after)


def ladder_reach(a: np.ndarray, b: np.ndarray) -> float:
    """ρ: how far the triangles of the greedy ladder between the closed polygons a (N, 2) and b (M, 2) reach from
    ∂a, at most (module docstring: from a's vertex 0 and b's nearest vertex, N steps along a and M along b, each
    step the one whose new rung is the shorter). A step along a makes (a_i, a_i+1, b_j), within the distance of
    b_j to that edge; a step along b makes (a_i, b_j, b_j+1), within `_fan_reach2`."""
    n, m = a.shape[0], b.shape[0]
    j, nearest = 0, np.inf
    for k in range(m):
        d = (b[k, 0] - a[0, 0]) ** 2 + (b[k, 1] - a[0, 1]) ** 2
        if d < nearest:
            j, nearest = k, d
    reach, i, steps_a, steps_b = 0.0, 0, 0, 0
    while steps_a < n or steps_b < m:
        i1, j1 = i + 1 if i + 1 < n else 0, j + 1 if j + 1 < m else 0
        along_a = (b[j, 0] - a[i1, 0]) ** 2 + (b[j, 1] - a[i1, 1]) ** 2
        along_b = (b[j1, 0] - a[i, 0]) ** 2 + (b[j1, 1] - a[i, 1]) ** 2
        if steps_b == m or (steps_a < n and along_a <= along_b):
            reach = max(reach, _to_segment2(b[j, 0], b[j, 1], a[i, 0], a[i, 1], a[i1, 0], a[i1, 1]))
            i, steps_a = i1, steps_a + 1
        else:
            reach = max(reach, _fan_reach2(b, j, j1, a, i - 1 if i > 0 else n - 1, i, i1))
            j, steps_b = j1, steps_b + 1
    return np.sqrt(reach)


@compiled.callable_from_kernels
def _may_cross(e: np.ndarray, k: int, q: int, tol: float) -> bool:
    """Whether the edges k and q of e (E, 4), rows (x0, y0, x1, y1), may share a point: False only when their
    bounding boxes are apart or one edge lies strictly (beyond tol, an area) on one side of the other's line."""
    ax, ay, bx, by = e[k, 0], e[k, 1], e[k, 2], e[k, 3]
    cx, cy, dx, dy = e[q, 0], e[q, 1], e[q, 2], e[q, 3]
    if max(ax, bx) < min(cx, dx) or max(cx, dx) < min(ax, bx) or max(ay, by) < min(cy, dy) or max(cy, dy) < min(ay, by):
        return False
    d1 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    d2 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if (d1 > tol and d2 > tol) or (d1 < -tol and d2 < -tol):
        return False
    d3 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    d4 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    return not ((d3 > tol and d4 > tol) or (d3 < -tol and d4 < -tol))


@compiled.callable_from_kernels
def _folds_back(p: np.ndarray, k: int, tol: float) -> bool:
    """Whether edge k (p[k] → p[k + 1]) is empty or the next edge may run back along it (the two may overlap
    beyond their common vertex)."""
    n = p.shape[0]
    ux, uy = p[(k + 1) % n, 0] - p[k, 0], p[(k + 1) % n, 1] - p[k, 1]
    vx, vy = p[(k + 2) % n, 0] - p[(k + 1) % n, 0], p[(k + 2) % n, 1] - p[(k + 1) % n, 1]
    return (ux == 0.0 and uy == 0.0) or (abs(ux * vy - uy * vx) <= tol and ux * vx + uy * vy < 0.0)


def is_simple(p: np.ndarray) -> bool:
    """Whether the closed polygon p (N, 2), N ≥ 3, is simple: no edge empty or running back along the next, no
    two other edges sharing a point (`_may_cross`, with a tolerance of 1e-12 · size · (size + largest coordinate),
    far above the rounding of its products: a test too close to call says not simple). The edges are binned on a
    grid of about 2√N × 2√N cells over the bounding box and only the pairs of a common cell are tested (each edge in
    every cell its bounding box touches)."""
    n = p.shape[0]
    if n < 3:
        return False
    x0, x1, y0, y1 = p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()
    size = max(x1 - x0, y1 - y0)
    if not size > 0.0 or not np.isfinite(size):
        return False
    tol = 1e-12 * size * (size + max(abs(x0), abs(x1), abs(y0), abs(y1)))  # ≫ the rounding of a test
    for k in range(n):
        if _folds_back(p, k, tol):
            return False
    cells = max(1, int(2.0 * np.sqrt(n)))
    scale = cells / size * (1.0 - 1e-9)  # cell index = floor((x − x0) · scale) < cells
    edges = np.empty((n, 4))
    box = np.empty((n, 4), np.int64)  # the cells (column from, to, row from, to) of each edge's bounding box
    start = np.zeros(cells * cells + 1, np.int64)
    for k in range(n):
        k1 = k + 1 if k + 1 < n else 0
        edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3] = p[k, 0], p[k, 1], p[k1, 0], p[k1, 1]
        box[k, 0], box[k, 1] = int((min(p[k, 0], p[k1, 0]) - x0) * scale), int((max(p[k, 0], p[k1, 0]) - x0) * scale)
        box[k, 2], box[k, 3] = int((min(p[k, 1], p[k1, 1]) - y0) * scale), int((max(p[k, 1], p[k1, 1]) - y0) * scale)
        for cy in range(box[k, 2], box[k, 3] + 1):
            for cx in range(box[k, 0], box[k, 1] + 1):
                start[cy * cells + cx + 1] += 1
    for c in range(cells * cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    binned = np.empty(start[-1], np.int64)
    for k in range(n):
        for cy in range(box[k, 2], box[k, 3] + 1):
            for cx in range(box[k, 0], box[k, 1] + 1):
                binned[fill[cy * cells + cx]] = k
                fill[cy * cells + cx] += 1
    for c in range(cells * cells):
        for f in range(start[c] + 1, start[c + 1]):
            for e in range(start[c], f):
                k, q = binned[e], binned[f]
                if q - k != 1 and q - k != n - 1 and _may_cross(edges, k, q, tol):
                    return False
    return True
