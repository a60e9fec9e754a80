"""How far an extracted contour can be trusted: the segmentation's own confidence, read from the image.

`assess` judges one contour from what the segmentation measured along it (no ground truth): for each contour
point the organ/background contrast across the boundary (dB, from the region statistics of the profiles across
it) and whether the contour crosses itself. A point is *visible* where the contrast reaches `min_contrast_db`;
the confidence is the visible fraction of the contour, 0 for a self-intersecting one. A contour that leaked
into the background (or locked onto speckle) shows as a stretch without contrast, so it lowers the confidence
as a boundary lost in noise or in a shadow does. Frame-to-frame jumps are `usvs.imaging.segment.ContourTracker`'s.

Contours are (n, 2) closed polylines in any length unit (the segmentation's pixels), implicitly closed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from usvs.imaging import compiled_bmode


class ContourQuality(NamedTuple):
    """The segmentation's confidence in one contour.

    confidence: visible fraction of the contour in [0, 1] (0 when self-intersecting).
    visible_fraction: fraction of contour points whose contrast reaches the threshold.
    contrast_db: median organ − background contrast along the contour, dB.
    self_intersecting: two non-adjacent segments of the contour cross.
    """

    confidence: float
    visible_fraction: float
    contrast_db: float
    self_intersecting: bool


def _sweep(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sweep along x over the boxes [lo, hi] (n, 2): (order (n,), the boxes by lo_x (stable); end (n,), the
    sorted box a meets the later sorted boxes before end[a] (lo_x at most its hi_x); count (n,) of those)."""
    order = np.argsort(lo[:, 0], kind="stable")
    end = np.searchsorted(lo[order, 0], hi[order, 0], side="right")
    return order, end, np.maximum(end - np.arange(1, len(order) + 1), 0)


def _overlapping_x(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of the boxes [lo, hi] (n, 2) whose x intervals overlap, each unordered pair once
    (`_sweep`)."""
    order, _, count = _sweep(lo, hi)
    a = np.repeat(np.arange(len(order)), count)
    b = a + 1 + np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    return order[a], order[b]


def crossings(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), i < j (k,) each, of the non-adjacent segments P[i] → P[i+1] of the closed polyline
    P (n, 2) that properly cross.

    The pairs whose bounding boxes overlap (a sweep along x, `_overlapping_x`: short segments meet few others),
    then the signs of the four orientation determinants; touching end points of neighbouring segments do not
    count. Compiled (`usvs.imaging.compiled_bmode.crossing_pairs`) once numba is loaded."""
    P = np.asarray(P, float)
    n = len(P)
    none = np.zeros(0, np.intp)
    if n < 4:
        return none, none
    A, B = P, np.roll(P, -1, axis=0)
    lo, hi = np.minimum(A, B), np.maximum(A, B)
    pairs = compiled_bmode.kernel(compiled_bmode.crossing_pairs)
    if pairs is not None:  # compiled: the same pairs in the same order
        order, end, count = _sweep(lo, hi)
        size = int(count.sum())
        out_i, out_j = np.empty(size, np.intp), np.empty(size, np.intp)
        k = pairs(A, B, lo, hi, order, end, out_i, out_j)
        return out_i[:k], out_j[:k]
    i, j = _overlapping_x(lo, hi)
    gap = np.abs(i - j)
    keep = (gap > 1) & (gap != n - 1)  # neighbours share an end point (the first and last segments P[0])
    i, j = i[keep], j[keep]
    boxes = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    i, j = i[boxes], j[boxes]
    if len(i) == 0:
        return none, none

    def orient(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    d1, d2 = orient(A[i], B[i], A[j]), orient(A[i], B[i], B[j])
    d3, d4 = orient(A[j], B[j], A[i]), orient(A[j], B[j], B[i])
    cross = (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.minimum(i[cross], j[cross]), np.maximum(i[cross], j[cross])


def self_intersects(P: np.ndarray) -> bool:
    """Whether two non-adjacent segments of the closed polyline P (n, 2) properly cross (`crossings`)."""
    return len(crossings(P)[0]) > 0


def assess(P: np.ndarray, contrast_db: np.ndarray, min_contrast_db: float) -> ContourQuality:
    """The `ContourQuality` of contour P (n, 2) with per-point contrast (n,) dB (organ minus background)."""
    contrast_db = np.asarray(contrast_db, float)
    visible = float(np.mean(contrast_db >= min_contrast_db)) if len(contrast_db) else 0.0
    crossed = self_intersects(P)
    median = float(np.median(contrast_db)) if len(contrast_db) else 0.0
    return ContourQuality(0.0 if crossed else visible, visible, median, crossed)
