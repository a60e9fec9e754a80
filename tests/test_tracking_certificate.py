"""The tracker's raster-free certificate (usvs.imaging.tracking.raster_iou_surely_at_least and
usvs.imaging.compiled_tracking) against OpenCV's raster, shapely's exact geometry and real cuts of the liver."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import trimesh
from shapely.geometry import LinearRing, Polygon

from usvs.deferred import is_pending
from usvs.geometry import inverse, make_pose, twist_exp
from usvs.imaging import compiled_tracking, tracking
from usvs.imaging.section import Section, section_loops
from usvs.imaging.tracking import (
    _SUBPIXEL_BITS,
    RASTER_TOLERANCE_PX,
    LoopTracker,
    TrackEvent,
    _fill,
    _pair_iou,
    raster_iou_surely_at_least,
)
from usvs.resources import MODELS_DIR
from usvs.sim import compiled
from usvs.vision.moments import signed_area

KERNEL_NAMES = ("polygon_measures", "ladder_reach", "is_simple")
COMPILED = compiled_tracking.CertificateKernels(*(compiled.jitted(getattr(compiled_tracking, k)) for k in KERNEL_NAMES))
INTERPRETED = compiled_tracking.CertificateKernels(*(getattr(compiled_tracking, k) for k in KERNEL_NAMES))
THRESHOLD = 0.5 + 1e-6  # the tracker's: min_iou and the float32 margin


@pytest.fixture(scope="module")
def liver() -> trimesh.Trimesh:
    return trimesh.load(MODELS_DIR / "liver.ply", force="mesh")


def star(rng: np.random.Generator, n: int, centre=(0.0, 0.0), radius: float = 0.02, wobble: float = 0.5) -> np.ndarray:
    """A random star-shaped (simple, counter-clockwise) polygon (n, 2)."""
    t = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
    r = radius * rng.uniform(1.0 - wobble, 1.0 + wobble, n)
    return np.column_stack([r * np.cos(t), r * np.sin(t)]) + centre


def resampled(polygon: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """The same closed curve through n random points along its edges (another vertex density and start)."""
    closed = np.vstack([polygon, polygon[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    u = (np.sort(rng.uniform(0.0, s[-1], n)) + rng.uniform(0.0, s[-1])) % s[-1]
    u.sort()
    return np.column_stack([np.interp(u, s, closed[:, 0]), np.interp(u, s, closed[:, 1])])


def densified(polygon: np.ndarray, rng: np.random.Generator, per_edge: int) -> np.ndarray:
    """The same polygon with up to per_edge random points inserted along each edge (its vertices kept)."""
    rows = []
    for p, q in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        t = np.sort(rng.uniform(0.0, 1.0, int(rng.integers(0, per_edge + 1))))
        rows += [p[None], p + t[:, None] * (q - p)]
    return np.vstack(rows)


def adversarial_pairs(rng: np.random.Generator):
    """(previous, current) pairs: moved, scaled and resampled copies near the 0.5 IoU, thin and tiny loops, a band
    hugging the other's boundary (close boundaries, little overlap), self-intersecting current loops, and (kind 2)
    the tracker's usual frame: the same loop with other vertices between, moved by a few pixels."""
    for trial in range(400):
        a = star(rng, int(rng.integers(3, 60)), wobble=float(rng.uniform(0.0, 0.7)))
        kind = trial % 8
        if kind == 0:  # moved: IoU across the threshold
            b = a + rng.normal(0.0, 0.008, 2)
        elif kind == 1:  # scaled about the centre (IoU ≈ s²), or resampled (corners cut) and moved
            b = a * rng.uniform(0.65, 0.8) if trial % 16 == 1 else resampled(a, rng, int(rng.integers(3, 300)))
        elif kind == 2:  # the same curve, more vertices, moved by up to 5 pixels of 512
            b = densified(a, rng, 8) + rng.uniform(-4e-4, 4e-4, 2)
        elif kind == 3:  # thin: 1 % high, moved across it
            a = a * (1.0, 0.01)
            b = a + (0.0, rng.uniform(0.0, 2.0) * np.ptp(a[:, 1]))
        elif kind == 4:  # tiny: a few pixels of a grid spanning a far loop
            a = a * 1e-3
            b = a + rng.normal(0.0, 1e-6, 2)
            a = np.vstack([a, a[-1:] + (0.05, 0.0), a[:1] + (0.05, 0.0)]) if trial % 16 == 4 else a
        elif kind == 5:  # a band along a's boundary: the boundaries within 2 % of each other, the fills not
            ring = resampled(a, rng, 200)
            b = np.vstack([ring[:190], 0.97 * ring[189::-1]])
        elif kind == 6:  # a figure-eight current loop (positive area: one lobe larger)
            t = np.linspace(0.0, 2.0 * np.pi, 80, endpoint=False)
            b = 0.02 * np.column_stack([np.sin(t), np.sin(t) * np.cos(t) * (1.0 + 0.5 * (t < np.pi))])
        else:  # few vertices, large motion
            b = star(rng, int(rng.integers(3, 8)), centre=rng.normal(0.0, 0.005, 2))
        yield kind, a, b


def raster_of(polygon: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(mask (H, W) 0/1, the polygon in pixel units): `_pixel_areas`' grid and fill of a polygon on its own."""
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    pixel = max(float(np.max(hi - lo)), 1e-9) / resolution
    shape = (math.ceil((hi - lo)[1] / pixel) + 2, math.ceil((hi - lo)[0] / pixel) + 2)
    points = np.round((polygon - lo + 0.5 * pixel) * ((1 << _SUBPIXEL_BITS) / pixel)).astype(np.int32)
    fill = _fill(points, shape)
    mask = np.zeros(shape, np.uint8)
    mask[fill.r0:fill.r0 + fill.mask.shape[0], fill.c0:fill.c0 + fill.mask.shape[1]] = fill.mask
    return mask, (polygon - lo) / pixel + 0.5


def even_odd(polygon: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Even-odd membership of the points (x, y) in the closed polygon (crossings of the ray towards +x)."""
    inside = np.zeros(x.shape, bool)
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        if y0 != y1:
            crosses = (y0 > y) != (y1 > y)
            inside ^= crosses & (x < x0 + (y - y0) * (x1 - x0) / (y1 - y0))
    return inside


def test_the_raster_differs_from_the_even_odd_fill_only_near_the_boundary(rng, liver):
    """Every pixel whose fill is not its centre's even-odd membership lies within 1.5 px of the boundary (the
    certificate assumes 2): star-shaped, self-intersecting, thin and real liver loops at three resolutions."""
    cuts = [s.contour for k in range(4) for s in section_loops(liver, inverse(make_pose(None, (0, 0, -0.01 * k))))]
    polygons = [star(rng, int(rng.integers(3, 40))) for _ in range(40)] + cuts
    polygons += [rng.uniform(-1.0, 1.0, (int(rng.integers(4, 20)), 2)) for _ in range(40)]
    polygons += [star(rng, 30) * (1.0, 0.005) for _ in range(10)]
    worst, differing = 0.0, 0
    for k, polygon in enumerate(polygons):
        mask, in_pixels = raster_of(polygon, (16, 128, 512)[k % 3])
        rows, cols = np.indices(mask.shape)
        x, y = cols.ravel().astype(float), rows.ravel().astype(float)
        wrong = even_odd(in_pixels, x, y) != mask.ravel().astype(bool)
        if wrong.any():
            distance = shapely.distance(shapely.points(x[wrong], y[wrong]), LinearRing(in_pixels))
            worst, differing = max(worst, float(distance.max())), differing + int(wrong.sum())
    assert differing > 0 and 0.5 < worst <= 1.5 < RASTER_TOLERANCE_PX


@pytest.mark.parametrize(("resolution", "at_least", "easy_at_least"), [(128, 10, 10), (512, 40, 25)])
def test_a_certified_pair_has_a_raster_iou_above_the_threshold(rng, resolution, at_least, easy_at_least):
    """Never a false certificate on adversarial pairs (the raster's IoU, `_pair_iou`, is the judge), and at the
    tracker's 512 pixels the certificate decides most of the easy ones: the same curve with more vertices, moved by a
    few pixels (not all: spiky stars have little area for their perimeter; at 128 pixels the tubes of a few pixels
    about the boundaries leave it less to decide: 20 of 400 here, 9 at 96 and none at 64)."""
    certified = easy = 0
    for kind, a, b in adversarial_pairs(rng):
        surely = raster_iou_surely_at_least(a, b, THRESHOLD, resolution, COMPILED)
        assert surely == raster_iou_surely_at_least(a, b, THRESHOLD, resolution, INTERPRETED)
        if surely:
            assert _pair_iou(a, b, resolution) >= THRESHOLD
        certified += surely
        easy += surely and kind == 2
    assert certified >= at_least and easy >= easy_at_least  # (of 400 and of 50)


def test_ladder_reach_bounds_the_distance_and_the_symmetric_difference(rng):
    """Every vertex of the current loop lies within ρ of the previous loop's boundary, and their exact symmetric
    difference (shapely) within the area 2ρL + πρ² of its tube (simple loops)."""
    for _, a, b in adversarial_pairs(rng):
        pa, pb = Polygon(a), Polygon(b)
        rho = COMPILED.ladder_reach(a, b)
        assert rho == pytest.approx(INTERPRETED.ladder_reach(a, b), rel=1e-12)  # (numba may round a product)
        assert shapely.distance(shapely.points(b), LinearRing(a)).max() <= rho * (1 + 1e-12) + 1e-15
        if pa.is_valid and pb.is_valid:
            assert pa.symmetric_difference(pb).area <= 2.0 * rho * pa.length + math.pi * rho**2 + 1e-15


def test_is_simple_is_shapelys_on_simple_and_crossing_loops(rng, liver):
    """`is_simple` says simple only of simple rings (shapely), and of every star-shaped loop and real liver cut;
    a repeated vertex, a fold back along an edge and a figure-eight are not."""
    for _ in range(200):
        polygon = rng.uniform(-1.0, 1.0, (int(rng.integers(3, 12)), 2))
        assert not COMPILED.is_simple(polygon) or LinearRing(polygon).is_simple
        assert COMPILED.is_simple(polygon) == INTERPRETED.is_simple(polygon)
    cuts = [s.contour for k in range(4) for s in section_loops(liver, inverse(make_pose(None, (0, 0, -0.01 * k))))]
    assert all(COMPILED.is_simple(p) for p in [star(rng, 200) for _ in range(20)] + cuts)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    t = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    for bad in (np.vstack([square, square[-1:]]), np.array([[0, 0], [2, 0], [1, 0], [1, 1]], float),
                np.column_stack([np.sin(t), np.sin(t) * np.cos(t)]), square[[0, 2, 1, 3]]):
        assert not COMPILED.is_simple(bad)


def test_certified_frames_keep_the_rasters_events_and_iou(liver, rng, monkeypatch):
    """Along a probe motion over the liver, the tracker with the certificate gives each frame the event, the
    followed loop and (read lazily) the IoU of the tracker that always rasterises, and most frames skip the
    raster."""
    oMs, moves = make_pose(None, (0.0, 0.0, 0.01)), []  # one loop
    for _ in range(60):
        moves.append(twist_exp(np.concatenate([rng.normal(0, 0.0006, 3), rng.normal(0, 0.008, 3)])))
    results = {}
    for mode in ("certified", "raster"):
        monkeypatch.setattr(compiled_tracking, "certificate_kernels",
                            (lambda: COMPILED) if mode == "certified" else (lambda: None))
        tracker, pose, results[mode] = LoopTracker.at_pose(liver, inverse(oMs)), oMs, []
        for move in moves:
            pose = pose @ move
            result = tracker.update(section_loops(liver, inverse(pose)))
            lazy = is_pending(result, "iou")
            results[mode].append((result.event, result.iou, result.n_loops, signed_area(result.section.contour)
                                  if result.section is not None else None, lazy))
    assert [r[:4] for r in results["certified"]] == [r[:4] for r in results["raster"]]
    assert sum(r[4] for r in results["certified"]) >= 40 and not any(r[4] for r in results["raster"])
    assert {r[0] for r in results["raster"]} >= {TrackEvent.NONE}


def test_a_certified_result_rasterises_its_iou_once_when_read():
    """The lazy IoU is `_pair_iou` of the kept pair, computed on the first read and kept."""
    square = np.array([[0.0, 0.0], [0.04, 0.0], [0.04, 0.03], [0.0, 0.03]])
    tracker = LoopTracker(Section(square, np.zeros((4, 3)), np.zeros(4, np.intp), signed_area(square), 1))
    moved = square + 1e-4
    kernels = compiled_tracking.certificate_kernels
    compiled_tracking.certificate_kernels = lambda: COMPILED
    try:
        result = tracker.update([Section(moved, np.zeros((4, 3)), np.zeros(4, np.intp), signed_area(moved), 1)])
    finally:
        compiled_tracking.certificate_kernels = kernels
    assert result.event is TrackEvent.NONE and is_pending(result, "iou")
    assert result.iou == _pair_iou(square, moved, 512) == tracking.polygon_iou(square, moved)
    assert not is_pending(result, "iou")
