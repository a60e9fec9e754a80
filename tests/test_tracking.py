"""Loop tracking (usvs.imaging.tracking) on synthetic polygons, a torus and real cuts of the CT-like liver."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from usvs.geometry import inverse, make_pose, pose_from_rotvec, twist_exp
from usvs.imaging.section import Section, section, section_loops
from usvs.imaging.tracking import LoopTracker, TrackEvent, overlap_areas, polygon_iou
from usvs.resources import MODELS_DIR
from usvs.vision.moments import signed_area

# image plane of {s} = the plane y = c of the torus frame: x_s = x_o, y_s = z_o, z_s = −y_o
TORUS_R = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
MAJOR, MINOR = 0.03, 0.01


def loop(contour) -> Section:
    """A synthetic loop (no mesh behind it): contour (N, 2) m, counter-clockwise."""
    contour = np.asarray(contour, dtype=float)
    n = len(contour)
    return Section(contour, np.zeros((n, 3)), np.zeros(n, dtype=np.intp), signed_area(contour), 1)


def rectangle(x0: float, x1: float, y0: float = 0.02, y1: float = 0.05) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


@pytest.fixture(scope="module")
def torus() -> trimesh.Trimesh:
    return trimesh.creation.torus(major_radius=MAJOR, minor_radius=MINOR, major_sections=64, minor_sections=32)


@pytest.fixture(scope="module")
def liver() -> trimesh.Trimesh:
    return trimesh.load(MODELS_DIR / "liver.ply", force="mesh")


def random_polygon(rng: np.random.Generator, centre) -> np.ndarray:
    t = np.sort(rng.uniform(0.0, 2.0 * np.pi, 12))
    r = rng.uniform(0.5, 1.5, 12) * 0.02
    return np.column_stack([r * np.cos(t), r * np.sin(t)]) + centre


def test_overlap_areas_match_exact_polygon_areas(rng):
    for _ in range(30):
        a, b = random_polygon(rng, (0.0, 0.05)), random_polygon(rng, rng.normal(0.0, 0.01, 2) + (0.0, 0.05))
        inter, area_a, area_b = overlap_areas([a], [b])
        pa, pb = Polygon(a), Polygon(b)
        assert area_a[0] == pytest.approx(pa.area, rel=0.02)
        assert area_b[0] == pytest.approx(pb.area, rel=0.02)
        assert inter[0, 0] == pytest.approx(pa.intersection(pb).area, rel=0.03, abs=1e-3 * pa.area)
        assert polygon_iou(a, b) == pytest.approx(pa.intersection(pb).area / pa.union(pb).area, abs=0.01)


def _overlap_areas_by_product(first, second, resolution=512):
    """The former `overlap_areas`, kept as the reference: every polygon filled on the whole grid as float32
    masks, the intersections one matrix product, the areas the masks' sums."""
    import cv2

    bits = 8
    polygons = [np.asarray(p, dtype=float) for p in (*first, *second)]
    lo = np.min([p.min(axis=0) for p in polygons], axis=0)
    hi = np.max([p.max(axis=0) for p in polygons], axis=0)
    pixel = max(float(np.max(hi - lo)), 1e-9) / resolution
    shape = tuple(int(n) + 2 for n in np.ceil((hi - lo) / pixel)[::-1])
    masks = np.zeros((len(polygons), shape[0] * shape[1]), dtype=np.float32)
    for k, p in enumerate(polygons):
        mask = np.zeros(shape, dtype=np.uint8)
        points = np.round((p - lo + 0.5 * pixel) * ((1 << bits) / pixel)).astype(np.int32)
        cv2.fillPoly(mask, [points], 1, lineType=cv2.LINE_8, shift=bits)
        masks[k] = mask.ravel()
    n = len(first)
    inter = masks[:n] @ masks[n:].T * pixel**2
    areas = masks.sum(axis=1) * pixel**2
    return inter.astype(float), areas[:n].astype(float), areas[n:].astype(float)


@pytest.mark.parametrize("resolution", [64, 512])
def test_overlap_areas_by_bounding_boxes_are_the_whole_grids_bit_for_bit(rng, resolution):
    """Each polygon filled on its own bounding box gives the floats of the whole-grid masks and their product:
    random polygons, several per side, apart, touching the grid's edge, and one thinner than a pixel."""
    for trial in range(25):
        count = 1 + trial % 3
        first = [random_polygon(rng, rng.normal(0.0, 0.03, 2)) for _ in range(count)]
        second = [random_polygon(rng, rng.normal(0.0, 0.03, 2)) for _ in range(1 + (trial + 1) % 3)]
        if trial == 0:
            second.append(np.array([[0.0, 0.0], [0.04, 0.0], [0.04, 1e-6]]))  # a sliver
        for got, want in zip(overlap_areas(first, second, resolution),
                             _overlap_areas_by_product(first, second, resolution), strict=True):
            assert got.shape == want.shape and np.array_equal(got, want)


@pytest.mark.parametrize("resolution", [64, 512])
def test_overlap_areas_of_one_pair_on_one_mask_are_the_whole_grids_bit_for_bit(rng, resolution):
    """One polygon against one (the tracker's usual frame: both filled on one mask, `_pair_pixels`): the floats of
    the whole-grid masks, for overlapping, nested, disjoint and sub-pixel polygons."""
    sliver = np.array([[0.0, 0.0], [0.04, 0.0], [0.04, 1e-6]])
    for trial in range(40):
        a = random_polygon(rng, rng.normal(0.0, 0.01, 2))
        b = [random_polygon(rng, rng.normal(0.0, 0.01, 2)), 0.3 * a + 0.001, a + 0.08, sliver][trial % 4]
        for first, second in (([a], [b]), ([b], [a])):
            for got, want in zip(overlap_areas(first, second, resolution),
                                 _overlap_areas_by_product(first, second, resolution), strict=True):
                assert got.shape == want.shape and np.array_equal(got, want)


def test_synthetic_split_merge_switch_and_loss():
    whole = loop(rectangle(0.0, 0.04))
    tracker = LoopTracker(whole)
    assert tracker.update([whole]).event is TrackEvent.NONE
    left, right = loop(rectangle(0.0, 0.025)), loop(rectangle(0.028, 0.04))
    result = tracker.update([right, left])
    assert result.event is TrackEvent.SPLIT and result.section is left and result.n_loops == 2
    assert tracker.update([right, left]).event is TrackEvent.NONE
    assert tracker.update([whole]).event is TrackEvent.MERGE
    moved = loop(rectangle(0.025, 0.065))  # IoU with the last one 15/65
    result = tracker.update([moved])
    assert result.event is TrackEvent.SWITCH and result.iou == pytest.approx(15 / 65, abs=0.01)
    far = loop(rectangle(0.1, 0.12))
    result = tracker.update([far])
    assert result.event is TrackEvent.LOST and result.section is None
    assert tracker.tracked is moved  # the last tracked loop is kept
    assert tracker.update([]).event is TrackEvent.LOST
    nearer = loop(rectangle(0.07, 0.09))
    result = tracker.update([far, nearer], allow_jump=True)  # a first frame: nearest centroid, never lost
    assert result.event is TrackEvent.SWITCH and result.section is nearer and result.iou == 0.0
    assert tracker.update([], allow_jump=True).event is TrackEvent.LOST


def test_holes_are_ignored_and_the_target_must_be_outer():
    outer = loop(rectangle(0.0, 0.04))
    hole = loop(rectangle(0.01, 0.03, 0.03, 0.04)[::-1])
    tracker = LoopTracker(outer)
    result = tracker.update([outer, hole])
    assert result.event is TrackEvent.NONE and result.n_loops == 1
    with pytest.raises(ValueError, match="outer"):
        LoopTracker(hole)


def torus_pose(angle: float) -> np.ndarray:
    """sMo of a plane parallel to the torus axis (5 mm from it), turned by `angle` about the axis and rocked."""
    oMs = pose_from_rotvec((0, 0, 0), (0, 0, angle)) @ make_pose(TORUS_R, (0.0, 0.005, 0.0))
    return inverse(oMs @ pose_from_rotvec((0, 0, 0), (0.1 * np.sin(20 * angle), 0, 0)))


def test_torus_tracker_keeps_its_disc_where_the_largest_loop_flips(torus):
    start = [s for s in section_loops(torus, torus_pose(0.0)) if s.area > 0]
    assert len(start) == 2
    tracker = LoopTracker(max(start, key=lambda s: s.contour[:, 0].mean()))
    largest_side, tracked_side = [], []
    for angle in np.linspace(0.0, 0.5, 26):
        result = tracker.track(torus, torus_pose(angle))
        assert result.event is TrackEvent.NONE and result.n_loops == 2
        tracked_side.append(np.sign(result.section.contour[:, 0].mean()))
        largest_side.append(np.sign(section(torus, torus_pose(angle)).contour[:, 0].mean()))
    assert set(tracked_side) == {1.0}
    assert set(largest_side) == {-1.0, 1.0}  # the two discs have equal areas: the largest loop flickers


def test_torus_sweep_merges_then_loses_and_splits_back(torus):
    def sweep(offsets):
        tracker = LoopTracker.at_pose(torus, inverse(make_pose(TORUS_R, (0, offsets[0], 0))))
        return [tracker.track(torus, inverse(make_pose(TORUS_R, (0, c, 0)))).event for c in offsets]

    out = sweep(np.arange(0.0, 0.0455, 0.001))  # two discs until R − r = 20 mm, one loop until R + r
    assert out.count(TrackEvent.MERGE) == 1 and out.index(TrackEvent.MERGE) in (20, 21)
    assert all(e is TrackEvent.LOST for e in out[41:]) and TrackEvent.SPLIT not in out
    back = sweep(np.arange(0.035, -0.0005, -0.001))
    assert back.count(TrackEvent.SPLIT) == 1 and TrackEvent.MERGE not in back and TrackEvent.LOST not in back


def test_liver_lobes_merge_and_split_along_a_sweep(liver):
    def sweep(heights):
        tracker = LoopTracker.at_pose(liver, inverse(make_pose(None, (0, 0, heights[0]))))
        return [tracker.track(liver, inverse(make_pose(None, (0, 0, z)))) for z in heights]

    up = sweep(np.arange(-0.010, 0.004, 0.001))  # two lobes below the top of the fissure, one above
    assert up[0].n_loops >= 2 and up[-1].n_loops == 1
    assert [r.event for r in up].count(TrackEvent.MERGE) == 1
    assert {r.event for r in up} <= {TrackEvent.NONE, TrackEvent.MERGE}
    down = sweep(np.arange(0.003, -0.011, -0.001))
    assert [r.event for r in down].count(TrackEvent.SPLIT) == 1
    assert {r.event for r in down} <= {TrackEvent.NONE, TrackEvent.SPLIT}


def shared_faces(a: Section, b: Section) -> int:
    return len(np.intersect1d(a.faces, b.faces))


def test_liver_tracker_follows_the_loop_sharing_the_mesh_faces(liver, rng):
    """Ground truth of "the same loop" between two close cuts: the loop cutting the most of the same faces."""
    oMs = make_pose(None, (0.0, 0.0, -0.006))
    tracker = LoopTracker.at_pose(liver, inverse(oMs), loop=1)  # the left lobe, not the largest loop
    previous, checked = tracker.tracked, 0
    for _ in range(60):
        oMs = oMs @ twist_exp(np.concatenate([rng.normal(0, 0.0003, 3), rng.normal(0, 0.004, 3)]))
        loops = [s for s in section_loops(liver, inverse(oMs)) if s.area > 0]
        result = tracker.update(loops)
        counts = [shared_faces(previous, s) for s in loops]
        if result.event is TrackEvent.NONE and max(counts) > 0:
            assert shared_faces(previous, result.section) == max(counts)
            checked += 1
        previous = result.section or previous
    assert checked >= 50
    assert tracker.tracked.area < max(s.area for s in loops)  # still on the smaller lobe


def _reference_update(tracker: LoopTracker, loops, allow_jump: bool, resolution: int):
    """The former `LoopTracker.update`'s decision, numpy array by array on `_overlap_areas_by_product`'s areas:
    (event, iou, index of the followed loop among the outer ones) or None when lost; the tracker is not changed."""
    outer = [s for s in loops if s.area > 0]
    if not outer:
        return None
    inter, area_prev, area_cur = _overlap_areas_by_product(tracker._previous, [s.contour for s in outer], resolution)
    t = tracker._index
    iou = inter[t] / np.maximum(area_prev[t] + area_cur - inter[t], 1e-300)
    best = int(np.argmax(iou))
    if iou[best] <= 0.0:
        if not allow_jump:
            return None
        centre = tracker.tracked.contour.mean(axis=0)
        best = int(np.argmin([np.linalg.norm(s.contour.mean(axis=0) - centre) for s in outer]))
    overlapping = inter >= tracker.min_share * np.minimum(area_prev[:, None], area_cur[None, :])
    overlapping &= inter > 0.0
    if overlapping[t].sum() >= 2:
        event = TrackEvent.SPLIT
    elif overlapping[:, best].sum() >= 2:
        event = TrackEvent.MERGE
    else:
        event = TrackEvent.SWITCH if iou[best] < tracker.min_iou else TrackEvent.NONE
    return event, float(iou[best]), best


def test_tracker_decisions_are_the_numpy_ones_on_ct_like_cuts(liver, rng):
    """Along random probe motions across the liver's lobes (one to three loops a frame: splits, merges, losses),
    each frame's event, IoU (exactly) and followed loop are those of the former numpy decision on the whole-grid
    areas; the same comparison catches a grid one pixel coarser."""
    oMs, differs, frames, events = make_pose(None, (0.0, 0.0, -0.008)), 0, 0, set()
    tracker = LoopTracker.at_pose(liver, inverse(oMs))
    for _ in range(80):
        oMs = oMs @ twist_exp(np.concatenate([rng.normal(0, 0.0015, 3), rng.normal(0, 0.02, 3)]))
        loops = section_loops(liver, inverse(oMs))
        want = _reference_update(tracker, loops, False, tracker.resolution)
        coarser = _reference_update(tracker, loops, False, tracker.resolution - 1)
        outer = [s for s in loops if s.area > 0]
        got = tracker.update(loops)
        if want is None:
            assert got.event is TrackEvent.LOST and got.section is None
            continue
        assert (got.event, got.iou, got.n_loops) == (want[0], want[1], len(outer))
        assert got.section is outer[want[2]]
        frames, differs = frames + 1, differs + (coarser != want)
        events.add(got.event)
    assert frames >= 60 and differs >= 0.8 * frames
    assert len(events) >= 2


def test_overlap_areas_reject_an_empty_polygon():
    with pytest.raises(ValueError):
        overlap_areas([np.zeros((0, 2))], [rectangle(0.0, 0.01)])
