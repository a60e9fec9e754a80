"""Loop tracking: follow the same loop of a non-convex organ's section from frame to frame.

A plane cuts a non-convex organ (a lobed liver, a torus) in several loops. `usvs.imaging.section.section`
returns the largest one, which can switch between loops from one frame to the next: a jump of every
feature the servo must never see. A `LoopTracker` instead starts from a target loop (the one at the
desired pose) and, each frame, follows the outer loop (positive area) of greatest overlap with the loop it
followed last; it reports a topology change as a `TrackEvent`:

- NONE: one current loop overlaps the last tracked one, and that one only, with IoU ≥ min_iou;
- SPLIT: two or more current loops each overlap the last tracked one (the one of greatest IoU is followed);
- MERGE: the followed loop also overlaps another loop of the last frame (two loops became one);
- SWITCH: no split or merge, but the followed loop's IoU with the last tracked one is below min_iou
  (the section changed too much between two frames to call it the same loop without doubt);
- LOST: no current loop overlaps the last tracked one (or the plane cuts nothing): the target is lost,
  and the tracker keeps its last loop (with ``allow_jump``, e.g. on a first frame, it follows the loop of
  nearest centroid instead and reports SWITCH, unless the plane cuts nothing).

When several apply, the first in the order LOST, SPLIT, MERGE, SWITCH is reported. Two loops "overlap"
when their intersection is at least min_share of the smaller one's area (a loop nested in the hole of
another counts as inside its outer boundary, so an island appearing in the tracked loop is a split).

Overlap is measured by rasterising the filled outer boundaries with OpenCV (`cv2.fillPoly`, 8 bits of
sub-pixel precision) on one grid of `resolution` pixels across the union of all loops' bounding box, so
each loop filled on its own bounding box and the pixels of every pair counted; the relative area error is of the
order of perimeter × pixel / area (about 1 % at the default 512 pixels for a loop spanning the grid; exact
areas of tests/test_tracking.py by shapely). Contours are (N, 2) in metres in the image plane of {s}, as
`usvs.imaging.section.Section` gives them.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import trimesh

from usvs.imaging.section import Section, section_loops

_SUBPIXEL_BITS = 8


class TrackEvent(enum.Enum):
    """What happened to the tracked loop between two frames (module docstring)."""

    NONE = "none"
    SPLIT = "split"
    MERGE = "merge"
    SWITCH = "switch"
    LOST = "lost"


@dataclass(frozen=True)
class TrackResult:
    """One frame of tracking.

    section: the followed loop (None when the event is LOST); event: the `TrackEvent`; iou: intersection
    over union of the followed loop with the last tracked one (0 when lost); n_loops: outer loops in the frame.
    """

    section: Section | None
    event: TrackEvent
    iou: float
    n_loops: int


class _Fill(NamedTuple):
    """One filled polygon on the common grid: its mask (uint8, 0/1) over the rows and columns [r0, r0 + h) and
    [c0, c0 + w) of the grid that hold it (its bounding box with a margin, clipped to the grid)."""

    mask: np.ndarray
    r0: int
    c0: int


def _fill(points: np.ndarray, shape: tuple[int, int]) -> _Fill:
    """The polygon of fixed-point vertices `points` (N, 2) int32 (x, y, _SUBPIXEL_BITS fractional bits) filled
    like ``cv2.fillPoly`` on a zero grid of `shape` (rows, columns), on its bounding box only: the polygon is moved
    by a whole number of pixels, which leaves its rasterisation as it is, and a margin of two pixels holds every
    pixel the 8-connected boundary can touch."""
    lo, hi = points.min(axis=0) >> _SUBPIXEL_BITS, points.max(axis=0) >> _SUBPIXEL_BITS
    c0, r0 = max(int(lo[0]) - 2, 0), max(int(lo[1]) - 2, 0)
    c1, r1 = min(int(hi[0]) + 3, shape[1]), min(int(hi[1]) + 3, shape[0])
    mask = np.zeros((max(r1 - r0, 0), max(c1 - c0, 0)), dtype=np.uint8)
    if mask.size:
        shifted = points - np.array([c0 << _SUBPIXEL_BITS, r0 << _SUBPIXEL_BITS], np.int32)
        cv2.fillPoly(mask, [shifted], 1, lineType=cv2.LINE_8, shift=_SUBPIXEL_BITS)
    return _Fill(mask, r0, c0)


def _common_pixels(a: _Fill, b: _Fill) -> int:
    """Pixels set in both fills (their masks over the rows and columns they share)."""
    r0, c0 = max(a.r0, b.r0), max(a.c0, b.c0)
    r1, c1 = min(a.r0 + a.mask.shape[0], b.r0 + b.mask.shape[0]), min(a.c0 + a.mask.shape[1], b.c0 + b.mask.shape[1])
    if r1 <= r0 or c1 <= c0:
        return 0
    part_a = a.mask[r0 - a.r0:r1 - a.r0, c0 - a.c0:c1 - a.c0]
    part_b = b.mask[r0 - b.r0:r1 - b.r0, c0 - b.c0:c1 - b.c0]
    return int(np.count_nonzero(part_a & part_b))


def overlap_areas(first: Sequence[np.ndarray], second: Sequence[np.ndarray],
                  resolution: int = 512) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rasterised areas and pairwise intersections of two lists of closed polygons (each (N, 2), m).

    Returns:
        (intersections (P, C) m², areas of `first` (P,) m², areas of `second` (C,) m²), each polygon filled
        (holes ignored) on a common grid of `resolution` pixels across the union of their bounding boxes. Each
        polygon is filled on its own bounding box (`_fill`) and the pixels are counted; the counts are scaled by
        the pixel area in float32, as the product of float32 masks this replaces did (the same floats).
    """
    polygons = [np.asarray(p, dtype=float) for p in (*first, *second)]
    lo = np.min([p.min(axis=0) for p in polygons], axis=0)
    hi = np.max([p.max(axis=0) for p in polygons], axis=0)
    pixel = max(float(np.max(hi - lo)), 1e-9) / resolution
    shape = tuple(int(n) + 2 for n in np.ceil((hi - lo) / pixel)[::-1])  # rows (y), columns (x)
    scale = (1 << _SUBPIXEL_BITS) / pixel
    fills = [_fill(np.round((p - lo + 0.5 * pixel) * scale).astype(np.int32), shape) for p in polygons]
    n = len(first)
    counts = np.array([[_common_pixels(a, b) for b in fills[n:]] for a in fills[:n]], np.float32)
    counts = counts.reshape(n, len(fills) - n)
    areas = np.array([np.count_nonzero(f.mask) for f in fills], np.float32)
    inter = counts * pixel**2  # float32 × weak float → float32 (the counts are exact below 2²⁴)
    areas = areas * pixel**2
    return inter.astype(float), areas[:n].astype(float), areas[n:].astype(float)


def polygon_iou(a: np.ndarray, b: np.ndarray, resolution: int = 512) -> float:
    """Intersection over union of two filled polygons a (N, 2) and b (M, 2), m (rasterised: `overlap_areas`)."""
    inter, area_a, area_b = overlap_areas([a], [b], resolution)
    union = area_a[0] + area_b[0] - inter[0, 0]
    return float(inter[0, 0] / union) if union > 0 else 0.0


class LoopTracker:
    """Follows one loop of a plane section from frame to frame (module docstring).

    Args:
        target: the loop to follow first (the loop at the desired pose: `LoopTracker.at_pose`).
        min_iou: below this IoU with the last tracked loop a plain follow is reported as SWITCH.
        min_share: intersection over the smaller area from which two loops overlap (split and merge).
        resolution: pixels across the rasterised region (`overlap_areas`).
    """

    def __init__(self, target: Section, min_iou: float = 0.5, min_share: float = 0.05, resolution: int = 512) -> None:
        if target.area <= 0:
            raise ValueError("the target loop must be an outer boundary (positive area)")
        self.tracked = target
        self.min_iou, self.min_share, self.resolution = min_iou, min_share, resolution
        self._previous: list[np.ndarray] = [target.contour]  # outer loops of the last frame
        self._index = 0  # the tracked loop among them

    @classmethod
    def at_pose(cls, mesh: trimesh.Trimesh, sMo: np.ndarray, loop: int = 0, **options) -> LoopTracker:
        """A tracker whose target is outer loop number `loop` (largest first) cut at sMo (4, 4), e.g. sMo*.

        Raises:
            ValueError: when the plane cuts fewer than loop + 1 outer loops.
        """
        outer = [s for s in section_loops(mesh, sMo) if s.area > 0]
        if loop >= len(outer):
            raise ValueError(f"the plane cuts {len(outer)} outer loop(s): no loop number {loop}")
        return cls(outer[loop], **options)

    def update(self, loops: Sequence[Section], allow_jump: bool = False) -> TrackResult:
        """Follow the tracked loop into this frame's loops (any order; holes, with negative area, are ignored).

        allow_jump: when no loop overlaps the last tracked one, follow the loop of nearest centroid (reported as
        SWITCH) instead of reporting LOST: for a first frame far from the target, e.g. the initial pose of a run
        whose target is the loop at the desired pose.
        """
        outer = [s for s in loops if s.area > 0]
        if not outer:
            return TrackResult(None, TrackEvent.LOST, 0.0, 0)
        inter, area_prev, area_cur = overlap_areas(self._previous, [s.contour for s in outer], self.resolution)
        t = self._index
        iou = inter[t] / np.maximum(area_prev[t] + area_cur - inter[t], 1e-300)
        best = int(np.argmax(iou))
        if iou[best] <= 0.0:
            if not allow_jump:
                return TrackResult(None, TrackEvent.LOST, 0.0, len(outer))
            centre = self.tracked.contour.mean(axis=0)
            best = int(np.argmin([np.linalg.norm(s.contour.mean(axis=0) - centre) for s in outer]))
        overlapping = inter >= self.min_share * np.minimum(area_prev[:, None], area_cur[None, :])
        overlapping &= inter > 0.0
        if overlapping[t].sum() >= 2:
            event = TrackEvent.SPLIT
        elif overlapping[:, best].sum() >= 2:
            event = TrackEvent.MERGE
        else:
            event = TrackEvent.SWITCH if iou[best] < self.min_iou else TrackEvent.NONE
        self.tracked, self._previous, self._index = outer[best], [s.contour for s in outer], best
        return TrackResult(outer[best], event, float(iou[best]), len(outer))

    def track(self, mesh: trimesh.Trimesh, sMo: np.ndarray, allow_jump: bool = False) -> TrackResult:
        """`update` with the loops cut in mesh (closed, {o}) by the image plane at sMo (4, 4)."""
        return self.update(section_loops(mesh, sMo), allow_jump)
