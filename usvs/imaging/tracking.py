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
sub-pixel precision) on one grid of `resolution` pixels across the union of all loops' bounding box, each
loop filled on its own bounding box and the pixels of every pair counted (one loop against one: both on one mask);
the relative area error is of the
order of perimeter × pixel / area (about 1 % at the default 512 pixels for a loop spanning the grid; exact
areas of tests/test_tracking.py by shapely). Contours are (N, 2) in metres in the image plane of {s}, as
`usvs.imaging.section.Section` gives them.

The usual frame, one loop followed by one loop (97 % of a CT-like kidney's or liver's frames), is decided without
the raster when a bound proves that the rasterised IoU is ≥ min_iou (`raster_iou_surely_at_least`: the loops'
perimeters, the current loop's area and simplicity, how far a ladder of triangles between the two reaches, and the
raster's own error; ~40 µs compiled against ~110 µs for the raster): the event is then NONE, the raster's, and
`TrackResult.iou` is rasterised only when read (the same float). Otherwise, or before the certificate's kernels
are compiled (`usvs.imaging.compiled_tracking`), the raster decides.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import cv2
import numpy as np

from usvs.deferred import Deferred, DeferredField
from usvs.imaging import compiled_tracking
from usvs.imaging.section import Section, section_loops

if TYPE_CHECKING:  # trimesh (half a second at import) only for mesh files; a generated organ is an OrganMesh
    import trimesh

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
    over union of the followed loop with the last tracked one (0 when lost, rasterised as `overlap_areas`);
    n_loops: outer loops in the frame. When `LoopTracker.update` decided the event without rasterising
    (`raster_iou_surely_at_least`), iou is rasterised from the pair of contours it keeps when first read:
    the same float.
    """

    section: Section | None
    event: TrackEvent
    iou: float = DeferredField()  # (a certified result's: `_pair_iou` of the pair, computed on first read)
    n_loops: int


class _Fill(NamedTuple):
    """One filled polygon on the common grid: its mask (uint8, 0/1) over the rows and columns [r0, r0 + h) and
    [c0, c0 + w) of the grid that hold it (its bounding box with a margin, clipped to the grid)."""

    mask: np.ndarray
    r0: int
    c0: int


def _box(points: np.ndarray, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """(r0, r1, c0, c1): the rows [r0, r1) and columns [c0, c1) of a grid of `shape` (rows, columns) that a fill of
    the fixed-point vertices `points` (N, 2) int32 (x, y, _SUBPIXEL_BITS fractional bits) can touch: their bounding
    box with a margin of two pixels, which holds every pixel the 8-connected boundary can touch, clipped to the
    grid."""
    x, y, w, h = cv2.boundingRect(points)  # integer points: x..x + w − 1, y..y + h − 1 (one pass, exact)
    c0, r0 = max((x >> _SUBPIXEL_BITS) - 2, 0), max((y >> _SUBPIXEL_BITS) - 2, 0)
    c1, r1 = min(((x + w - 1) >> _SUBPIXEL_BITS) + 3, shape[1]), min(((y + h - 1) >> _SUBPIXEL_BITS) + 3, shape[0])
    return r0, max(r1, r0), c0, max(c1, c0)


def _fill_at(mask: np.ndarray, points: np.ndarray, r0: int, c0: int, value: int) -> None:
    """Fill the polygon `points` (fixed point, grid coordinates) with `value` on `mask`, the grid's rows and
    columns from (r0, c0) on, like ``cv2.fillPoly`` on the whole grid: the polygon moved by a whole number of
    pixels, which leaves its rasterisation as it is."""
    shifted = points - np.array([c0 << _SUBPIXEL_BITS, r0 << _SUBPIXEL_BITS], np.int32)
    cv2.fillPoly(mask, [shifted], value, lineType=cv2.LINE_8, shift=_SUBPIXEL_BITS)


def _fill(points: np.ndarray, shape: tuple[int, int]) -> _Fill:
    """The polygon of fixed-point vertices `points` (N, 2) int32 filled like ``cv2.fillPoly`` on a zero grid of
    `shape` (rows, columns), on its `_box` only."""
    r0, r1, c0, c1 = _box(points, shape)
    mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
    if mask.size:
        _fill_at(mask, points, r0, c0, 1)
    return _Fill(mask, r0, c0)


def _pair_pixels(a: np.ndarray, b: np.ndarray, shape: tuple[int, int]) -> list[int] | None:
    """[|A ∩ B|, |A|, |B|]: the pixel counts of the fills of two polygons (fixed point, `_fill`) on one mask over
    both `_box`es, A filled with 1 and counted, then B with 2 over it: the mask then sums |A ∖ B| + 2·|B| over
    |A ∖ B| + |B| set pixels (one mask and no pairwise product: the counts of `_fill`'s two masks). None when a
    box is empty (then `_fill`'s masks)."""
    boxes = _box(a, shape), _box(b, shape)
    if any(r1 <= r0 or c1 <= c0 for r0, r1, c0, c1 in boxes):
        return None
    (ra0, ra1, ca0, ca1), (rb0, rb1, cb0, cb1) = boxes
    r0, c0 = min(ra0, rb0), min(ca0, cb0)
    mask = np.zeros((max(ra1, rb1) - r0, max(ca1, cb1) - c0), dtype=np.uint8)
    _fill_at(mask, a, r0, c0, 1)
    area_a = cv2.countNonZero(mask)
    _fill_at(mask, b, r0, c0, 2)
    set_pixels, total = cv2.countNonZero(mask), int(cv2.sumElems(mask)[0])
    area_b = total - set_pixels
    return [area_a - (set_pixels - area_b), area_a, area_b]


def _common_pixels(a: _Fill, b: _Fill) -> int:
    """Pixels set in both fills (their masks over the rows and columns they share)."""
    r0, c0 = max(a.r0, b.r0), max(a.c0, b.c0)
    r1, c1 = min(a.r0 + a.mask.shape[0], b.r0 + b.mask.shape[0]), min(a.c0 + a.mask.shape[1], b.c0 + b.mask.shape[1])
    if r1 <= r0 or c1 <= c0:
        return 0
    part_a = a.mask[r0 - a.r0:r1 - a.r0, c0 - a.c0:c1 - a.c0]
    part_b = b.mask[r0 - b.r0:r1 - b.r0, c0 - b.c0:c1 - b.c0]
    return cv2.countNonZero(cv2.bitwise_and(part_a, part_b))


def _set_pixels(fill: _Fill) -> int:
    """Pixels set in a fill."""
    return cv2.countNonZero(fill.mask) if fill.mask.size else 0


def _pixel_areas(polygons: Sequence[np.ndarray], n_first: int, resolution: int) -> list[float]:
    """`overlap_areas` flat: [intersections of the first n_first polygons with the others, row by row, then the
    areas of every polygon] (m², Python floats: the float32 products of `overlap_areas`, widened).

    The grid's scalars are Python floats (the float64 operations numpy did on the (2,) corners, in the same order)
    and every polygon's fixed-point vertices one numpy expression on all of them together (element-wise: the same
    integers); the bounding box by contiguous one-axis reductions (numpy's ``min(axis=0)`` of an (N, 2) array is
    several times slower)."""
    lengths = [len(p) for p in polygons]
    if 0 in lengths:
        raise ValueError("cannot rasterise an empty polygon")
    both = np.concatenate([np.asarray(p, dtype=float) for p in polygons])  # (ΣN, 2)
    columns = both.T.copy()  # (2, ΣN), each row contiguous
    (x_lo, y_lo), (x_hi, y_hi) = columns.min(axis=1).tolist(), columns.max(axis=1).tolist()
    width, height = x_hi - x_lo, y_hi - y_lo
    pixel = max(max(width, height), 1e-9) / resolution  # (a NaN or infinite corner: the grid's size raises, as there)
    shape = (math.ceil(height / pixel) + 2, math.ceil(width / pixel) + 2)  # rows (y), columns (x)
    scale = (1 << _SUBPIXEL_BITS) / pixel
    points = np.round((both - np.array([x_lo, y_lo]) + 0.5 * pixel) * scale).astype(np.int32)
    ends = np.cumsum(lengths).tolist()
    parts = [points[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]
    counts = _pair_pixels(*parts, shape) if n_first == 1 and len(parts) == 2 else None
    if counts is None:
        fills = [_fill(part, shape) for part in parts]
        counts = [_common_pixels(a, b) for a in fills[:n_first] for b in fills[n_first:]]
        counts += [_set_pixels(f) for f in fills]
    # float32 × weak float → float32 (the counts are exact below 2²⁴), as the float32 masks' product this replaces
    return (np.array(counts, np.float32) * pixel**2).astype(float).tolist()


def overlap_areas(first: Sequence[np.ndarray], second: Sequence[np.ndarray],
                  resolution: int = 512) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rasterised areas and pairwise intersections of two lists of closed polygons (each (N, 2), m).

    Returns:
        (intersections (P, C) m², areas of `first` (P,) m², areas of `second` (C,) m²), each polygon filled
        (holes ignored) on a common grid of `resolution` pixels across the union of their bounding boxes. Each
        polygon is filled on its own bounding box (`_fill`) and the pixels are counted; the counts are scaled by
        the pixel area in float32, as the product of float32 masks this replaces did (the same floats).
    """
    n, c = len(first), len(second)
    flat = np.array(_pixel_areas([*first, *second], n, resolution))
    return flat[:n * c].reshape(n, c), flat[n * c:n * c + n], flat[n * c + n:]


def polygon_iou(a: np.ndarray, b: np.ndarray, resolution: int = 512) -> float:
    """Intersection over union of two filled polygons a (N, 2) and b (M, 2), m (rasterised: `overlap_areas`)."""
    inter, area_a, area_b = overlap_areas([a], [b], resolution)
    union = area_a[0] + area_b[0] - inter[0, 0]
    return float(inter[0, 0] / union) if union > 0 else 0.0


def _pair_iou(previous: np.ndarray, current: np.ndarray, resolution: int) -> float:
    """`LoopTracker.update`'s IoU of one last-frame loop and one current loop (both (N, 2) m): the same floats."""
    inter, area_previous, area_current = _pixel_areas([previous, current], 1, resolution)
    return inter / max(area_previous + area_current - inter, 1e-300)


RASTER_TOLERANCE_PX = 2.0
"""δ: how far from a polygon's boundary (pixels) a pixel centre may lie whose raster (`_pixel_areas`: the vertices
rounded to 1/256 pixel, Bresenham outlines between vertices rounded to whole pixels, even-odd scanline fill) is not
its even-odd membership: measured up to 1.08 px (tests/test_tracking_certificate.py checks 1.5), the outline's
rounding allows up to √2/2 + 1/2 ≈ 1.21."""


def raster_iou_surely_at_least(previous: np.ndarray, current: np.ndarray, threshold: float, resolution: int,
                               kernels: compiled_tracking.CertificateKernels) -> bool:
    """Whether the rasterised IoU of two closed polygons (N, 2) and (M, 2) (`_pair_iou`: `overlap_areas` on their
    common grid) is surely ≥ threshold, without rasterising; False when it cannot tell.

    In pixels of that grid, with ρ how far a ladder between the two reaches from the previous loop's boundary
    (`compiled_tracking.ladder_reach`), δ = `RASTER_TOLERANCE_PX` and s = √2/2 (a unit pixel square lies within s
    of its centre): the pixels of one fill and not the other have their centres in the symmetric difference of the
    even-odd fills or within δ of a boundary, all within δ + ρ of that boundary; there are at most the area of its
    (r = δ + ρ + s)-neighbourhood, 2·r·L + π·r² (L that loop's perimeter: each new edge of a polyline adds at most
    its rectangle to the union of discs along it). The current loop, when
    simple (`compiled_tracking.is_simple`), fills at least its shoelace area less 2·r'·L' + π·r'² (r' = δ + s).
    IoU = I / (I + D) ≥ 1 − D / |current| then decides."""
    if len(previous) < 3 or len(current) < 3 or not 0.0 <= threshold < 1.0:
        return False
    _, length_previous, ax0, ax1, ay0, ay1 = kernels.polygon_measures(previous)
    area, length, bx0, bx1, by0, by1 = kernels.polygon_measures(current)
    pixel = max(max(max(ax1, bx1) - min(ax0, bx0), max(ay1, by1) - min(ay0, by0)), 1e-9) / resolution
    reach = RASTER_TOLERANCE_PX + math.sqrt(0.5)
    filled = area / pixel**2 - 2.0 * reach * length / pixel - math.pi * reach**2  # pixels of the current fill, ≥
    if not filled > 0.0:  # (NaN too)
        return False
    reach += kernels.ladder_reach(previous, current) / pixel
    differ = 2.0 * reach * length_previous / pixel + math.pi * reach**2  # |A Δ B| pixels, ≤
    return bool(differ <= (1.0 - threshold) * filled) and kernels.is_simple(current)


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
        if len(self._previous) == 1 and len(outer) == 1:
            certified = self._certified_follow(outer[0])
            if certified is not None:
                return certified
        n_prev, n_cur, t = len(self._previous), len(outer), self._index
        flat = _pixel_areas([*self._previous, *(s.contour for s in outer)], n_prev, self.resolution)
        inter = [flat[i * n_cur:(i + 1) * n_cur] for i in range(n_prev)]  # (P, C) m²
        area_prev, area_cur = flat[n_prev * n_cur:n_prev * n_cur + n_prev], flat[n_prev * n_cur + n_prev:]
        # numpy's float64 operations on the same floats, one by one (the areas are finite: no NaN to propagate)
        iou = [inter[t][j] / max(area_prev[t] + area_cur[j] - inter[t][j], 1e-300) for j in range(n_cur)]
        best = max(range(n_cur), key=iou.__getitem__)  # (the first of the largest, as np.argmax)
        if iou[best] <= 0.0:
            if not allow_jump:
                return TrackResult(None, TrackEvent.LOST, 0.0, n_cur)
            centre = self.tracked.contour.mean(axis=0)
            best = int(np.argmin([np.linalg.norm(s.contour.mean(axis=0) - centre) for s in outer]))
        overlapping = [[inter[i][j] >= self.min_share * min(area_prev[i], area_cur[j]) and inter[i][j] > 0.0
                        for j in range(n_cur)] for i in range(n_prev)]
        if sum(overlapping[t]) >= 2:
            event = TrackEvent.SPLIT
        elif sum(row[best] for row in overlapping) >= 2:
            event = TrackEvent.MERGE
        else:
            event = TrackEvent.SWITCH if iou[best] < self.min_iou else TrackEvent.NONE
        self.tracked, self._previous, self._index = outer[best], [s.contour for s in outer], best
        return TrackResult(outer[best], event, iou[best], n_cur)

    def _certified_follow(self, current: Section) -> TrackResult | None:
        """`update`'s answer for one last-frame loop and one current loop when `raster_iou_surely_at_least` proves
        their rasterised IoU ≥ min_iou (then > 0: no LOST; one loop each: no SPLIT or MERGE; so NONE), its iou
        rasterised only when read; None when it cannot (or the certificate's kernels are not compiled yet:
        `compiled_tracking.certificate_kernels`), and `update` rasterises."""
        kernels = compiled_tracking.certificate_kernels()
        previous = self._previous[0]
        if kernels is None or not raster_iou_surely_at_least(
                np.asarray(previous, dtype=np.float64), np.asarray(current.contour, dtype=np.float64),
                max(self.min_iou, 0.0) + 1e-6, self.resolution, kernels):  # the margin: float32 areas' rounding
            return None
        self.tracked, self._previous, self._index = current, [current.contour], 0
        return TrackResult(current, TrackEvent.NONE, Deferred(_pair_iou, previous, current.contour, self.resolution),
                           1)

    def track(self, mesh: trimesh.Trimesh, sMo: np.ndarray, allow_jump: bool = False) -> TrackResult:
        """`update` with the loops cut in mesh (closed, {o}) by the image plane at sMo (4, 4)."""
        return self.update(section_loops(mesh, sMo), allow_jump)
