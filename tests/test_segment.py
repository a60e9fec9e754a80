"""Contour extraction from simulated B-mode images, against the exact ellipse section of an
ellipsoid; failure detection (water only, tiny region, jumps between frames)."""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter
from scipy.spatial.transform import Rotation

from usvs.geometry import make_pose
from usvs.imaging import compiled_bmode
from usvs.imaging.beam import axial_sigma_m, display_sigma, lateral_sigma_m
from usvs.imaging.bmode import WHITE_DB, BmodeParams, SpeckleField, pixel_to_probe, probe_to_pixel, render_bmode
from usvs.imaging.contour_quality import assess, self_intersects
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals, wrap_half_pi
from usvs.imaging.profiles import PATH_STEP, fit_edges, smooth_path, smooth_path_numpy
from usvs.imaging.segment import (
    ContourTracker,
    SegmentationLost,
    SegmentParams,
    check_quality,
    extract_contour,
    segment,
)
from usvs.sim.compiled import jitted
from usvs.vision.features import features
from usvs.vision.moments import centroid, polygon_moments, signed_area

AXES = np.array([0.0056, 0.008, 0.0165])  # section IV-B's egg phantom, semi-axes in metres
PARAMS = BmodeParams()  # the paper's 180 × 210 px at 0.2 mm


class Cut(NamedTuple):
    contour: np.ndarray
    normals: np.ndarray


@pytest.fixture(scope="module")
def field() -> SpeckleField:
    return SpeckleField.for_ellipsoid(AXES, seed=21)


def image_of(sMo: np.ndarray, field: SpeckleField, axes=AXES, params: BmodeParams = PARAMS,
             rng: np.random.Generator | None = None):
    """(B-mode image, exact ellipse) of the ellipsoid at pose sMo."""
    ell = exact_section(axes, sMo)
    if ell is None:
        return render_bmode(None, sMo, params, field, rng), None
    P = ellipse_polygon(ell, 400)
    return render_bmode(Cut(P, section_normals(axes, sMo, P)), sMo, params, field, rng), ell


def random_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Poses whose (non-degenerate) section lies inside the image with a margin."""
    poses = []
    while len(poses) < n:
        centre = np.array([rng.uniform(-0.004, 0.004), rng.uniform(0.017, 0.025), rng.uniform(-0.002, 0.002)])
        sMo = make_pose(Rotation.random(random_state=rng).as_matrix(), centre)
        ell = exact_section(AXES, sMo)
        if ell is None or ell.area < 2e-5:
            continue
        uv = probe_to_pixel(ellipse_polygon(ell, 100), PARAMS)
        if uv.min() > 4 and uv[:, 0].max() < PARAMS.width_px - 5 and uv[:, 1].max() < PARAMS.depth_px - 5:
            poses.append(sMo)
    return poses


def errors(contour: np.ndarray, ell) -> tuple[float, float, float]:
    """(centroid error in px, α error in degrees, relative area error) of a contour."""
    s = features(polygon_moments(contour))
    centroid = float(np.hypot(*(s[:2] - ell.center))) / PARAMS.pixel_size_m
    alpha = float(np.degrees(abs(wrap_half_pi(s[2] - ell.angle))))
    return centroid, alpha, float(s[4] / ell.area - 1.0)


def test_contour_accuracy_on_random_sections(field):
    """Accuracy goals: centroid within 0.5 px, α within 1.5° (eccentric sections), area within 5%."""
    rng = np.random.default_rng(7)
    results = []
    for sMo in random_poses(rng, 8):
        image, ell = image_of(sMo, field, rng=rng)
        contour = extract_contour(image, PARAMS)
        c, a, e = errors(contour, ell)
        results.append((c, a if ell.semi_axes[0] > 1.3 * ell.semi_axes[1] else np.nan, e))
        assert c < 1.0 and abs(e) < 0.05
    c, a, e = np.array(results).T
    assert np.sqrt(np.mean(c**2)) < 0.5
    assert np.sqrt(np.nanmean(a**2)) < 1.5
    assert abs(np.mean(e)) < 0.03


def test_contour_is_counter_clockwise_in_metres_and_in_the_image(field):
    sMo = random_poses(np.random.default_rng(3), 1)[0]
    image, ell = image_of(sMo, field)
    contour = extract_contour(image, PARAMS)
    assert contour.ndim == 2 and contour.shape[1] == 2 and len(contour) > 50
    x, y = contour[:, 0], contour[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # ccw in (x, y)
    assert np.all(np.abs(x) < PARAMS.width_m / 2) and np.all((y > 0) & (y < PARAMS.depth_m))
    # The contour passes near the true boundary everywhere: |(q - c)ᵀ Q (q - c)| ≈ 1.
    c, (A, B), t = ell.center, ell.semi_axes, ell.angle
    rot = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
    local = (contour - c) @ rot.T
    radius = np.sqrt((local[:, 0] / A) ** 2 + (local[:, 1] / B) ** 2)
    assert np.all(np.abs(radius - 1.0) * B / PARAMS.pixel_size_m < 4.0)  # within a few pixels


def test_water_only_image_raises(field):
    image, _ = image_of(make_pose(None, (0.0, 0.02, 0.05)), field)  # the plane misses the organ
    with pytest.raises(SegmentationLost):
        extract_contour(image, PARAMS)
    with pytest.raises(SegmentationLost):
        extract_contour(np.zeros(PARAMS.shape, np.uint8), PARAMS)


def test_tiny_section_raises(field):
    """A plane grazing the tip of the organ: a section of a few pixels."""
    sMo = make_pose(None, (0.0, 0.02, 0.01645))  # 0.05 mm from the a3 pole
    image, ell = image_of(sMo, field)
    assert ell is not None and ell.area / PARAMS.pixel_size_m**2 < 40
    with pytest.raises(SegmentationLost):
        extract_contour(image, PARAMS)


def test_bad_image_is_a_value_error():
    with pytest.raises(ValueError, match="uint8"):
        extract_contour(np.zeros((10, 10), np.uint8), PARAMS)


def test_tracker_follows_small_motions(field):
    tracker = ContourTracker(PARAMS)
    sMo = make_pose(Rotation.from_rotvec([0.4, 0.3, 0.2]).as_matrix(), (0.0, 0.02, 0.0))
    step = make_pose(Rotation.from_rotvec([0.0, 0.01, 0.005]).as_matrix(), (2e-4, -1e-4, 1e-4))
    for _ in range(4):
        image, ell = image_of(sMo, field)
        c, _, e = errors(tracker.extract(image), ell)
        assert c < 1.0 and abs(e) < 0.05
        sMo = step @ sMo


def test_tracker_detects_a_centroid_jump_and_recovers_after_reset(field):
    tracker = ContourTracker(PARAMS, SegmentParams(max_centroid_jump_px=20.0))
    sMo = make_pose(Rotation.from_rotvec([0.4, 0.3, 0.2]).as_matrix(), (-0.004, 0.02, 0.0))
    first = tracker.extract(image_of(sMo, field)[0])
    jumped = make_pose(None, (0.009, 0.0, 0.0)) @ sMo  # 9 mm = 45 px to the side
    image, ell = image_of(jumped, field)
    with pytest.raises(SegmentationLost, match="jumped"):
        tracker.extract(image)
    np.testing.assert_array_equal(tracker.previous, first)  # the last good contour is kept
    tracker.reset()
    assert errors(tracker.extract(image), ell)[0] < 1.0


def test_tracker_detects_an_area_jump(field):
    """Same centroid, 36% less area: the plane moved along the a3 axis by 0.6·a3."""
    tracker = ContourTracker(PARAMS)
    sMo = make_pose(Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix(), (0.0, 0.02, 0.0))
    tracker.extract(image_of(sMo, field)[0])
    shifted = make_pose(None, (0.0, 0.0, 0.6 * AXES[2])) @ sMo
    with pytest.raises(SegmentationLost, match="area"):
        tracker.extract(image_of(shifted, field)[0])


def test_tracker_measures_the_area_change_against_the_previous_frame(field):
    """A section that shrinks by ≤ 13 % a frame (the plane sliding along a3) is followed over six frames
    although it ends 46 % smaller than the first: the area test compares with the previous frame, not the
    first (a tracker that kept its first contour would raise at the fifth frame); a 36 % jump still raises."""
    tracker = ContourTracker(PARAMS)
    sMo = make_pose(Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix(), (0.0, 0.02, 0.0))
    areas = []
    for z in (0.0, 0.3, 0.45, 0.55, 0.62, 0.68):
        contour = tracker.extract(image_of(make_pose(None, (0.0, 0.0, z * AXES[2])) @ sMo, field)[0])
        areas.append(abs(signed_area(contour)))
    assert areas[-1] < (1.0 - SegmentParams().max_area_change) * areas[0]
    with pytest.raises(SegmentationLost, match="area"):
        tracker.extract(image_of(sMo, field)[0])  # back to z = 0: +86 % from the last frame


def test_organ_cut_by_the_image_border(field):
    """Part of the section outside the image: lost by default, the visible part on request."""
    sMo = make_pose(Rotation.from_rotvec([0.4, 0.3, 0.2]).as_matrix(), (-0.0165, 0.02, 0.0))
    image, _ = image_of(sMo, field)
    with pytest.raises(SegmentationLost, match="border"):
        extract_contour(image, PARAMS)
    contour = extract_contour(image, PARAMS, SegmentParams(reject_border=False))
    assert contour[:, 0].min() >= -PARAMS.width_m / 2 - 1e-12
    assert np.isclose(contour[:, 0].min(), -PARAMS.width_m / 2)  # runs along the left border


def _tissue_image(contour_uv: np.ndarray, contrast_db: float, params: BmodeParams,
                  rng: np.random.Generator, also_bright: tuple[np.ndarray, ...] = ()) -> np.ndarray:
    """Fully developed speckle on both sides of a boundary: circular Gaussian scatterers on the pixel grid,
    the organ's intensity `contrast_db` above the surroundings (exact area fractions of each pixel from a
    4× supersampled fill), the PSF of `params` at the image centre's depth, log-compressed like a scanner.
    also_bright: polygons (pixels) of background as bright as the organ (texture of the medium)."""
    H, W = params.shape
    sub = 4
    fine = np.zeros((H * sub, W * sub), np.uint8)
    for polygon in (contour_uv, *also_bright):
        cv2.fillPoly(fine, [np.round((polygon * sub + (sub - 1) / 2) * 256).astype(np.int32)], 1, shift=8)
    inside = cv2.resize(fine.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
    amplitude = np.sqrt(1.0 + inside * (10.0 ** (contrast_db / 10.0) - 1.0))
    field = (rng.normal(size=(H, W)) + 1j * rng.normal(size=(H, W))) * amplitude / np.sqrt(2.0)
    p = params.pixel_size_m
    sigma = (display_sigma(lateral_sigma_m(params, 0.5 * params.depth_m), p) / p,
             display_sigma(axial_sigma_m(params), p) / p)
    iq = [gaussian_filter(part, sigma[::-1]) for part in (field.real, field.imag)]
    db = 20.0 * np.log10(np.maximum(np.hypot(*iq), 1e-9) / np.sqrt(np.mean(np.hypot(*iq) ** 2)))
    return np.clip((db - 5.0 - (WHITE_DB - params.dynamic_range_db)) * 255.0 / params.dynamic_range_db,
                   0, 255).astype(np.uint8)


def _ellipse_uv(centre, axes, angle, n=400) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = np.cos(angle), np.sin(angle)
    x, y = axes[0] * np.cos(t), axes[1] * np.sin(t)
    return np.stack([centre[0] + c * x - s * y, centre[1] + s * x + c * y], axis=1)


def test_contour_in_tissue_of_a_few_db():
    """Organ 6 dB above a speckled background (speckle both sides): centroid rms under 1 px, area rms under
    4 %, every area within 10 % (a level-crossing rule is pulled towards the side of smaller contrast to the
    level, −7 % here; a region threshold leaks into the background speckle)."""
    rng = np.random.default_rng(1)
    results = []
    for _ in range(6):
        P = _ellipse_uv(rng.uniform([70, 80], [110, 130]), rng.uniform([25, 20], [45, 35]), rng.uniform(0, np.pi))
        image = _tissue_image(P, 6.0, PARAMS, rng)
        truth = pixel_to_probe(P, PARAMS)
        result = segment(image, PARAMS)
        assert result.quality.confidence > 0.8 and not result.quality.self_intersecting
        assert 4.5 < result.quality.contrast_db < 8.0  # the contrast it measured
        c = float(np.hypot(*(centroid(result.contour) - centroid(truth)))) / PARAMS.pixel_size_m
        results.append((c, signed_area(result.contour) / signed_area(truth) - 1.0))
    c, e = np.array(results).T
    assert np.sqrt(np.mean(c**2)) < 1.0 and np.sqrt(np.mean(e**2)) < 0.04 and np.abs(e).max() < 0.10, results


def _bright_neighbour_case(rng: np.random.Generator, contrast_db: float = 4.0, prior_ellipse=((97.0, 97.0),
                           (30.0, 20.0), 0.55)):
    """(image, true ellipse (pixels), prior (pixels)): an organ `contrast_db` above speckled tissue, with a
    disk of tissue as bright as the organ touching its right side (nothing in the image separates them), and
    the contour of another image of it (by default shifted by (12, −8) px, 26 % smaller, turned by 0.15 rad)."""
    P = _ellipse_uv((85.0, 105.0), (34.0, 24.0), 0.4)
    blob = _ellipse_uv((135.0, 125.0), (18.0, 18.0), 0.0)
    prior = _ellipse_uv(*prior_ellipse)
    return _tissue_image(P, contrast_db, PARAMS, rng, also_bright=(blob,)), P, prior


@pytest.mark.parametrize("contrast_db", [4.0, 6.0])
def test_prior_contour_moved_onto_an_organ_beside_texture_as_bright(contrast_db):
    """The coarse region grows into the bright neighbour (area +25 % or more), the snake started from the prior
    without moving it first stays off (−12 … −30 %); the prior moved as a whole onto the organ (align) then
    refined: centroid within 1.5 px, area within 5 %."""
    rng = np.random.default_rng(3)
    image, P, prior = _bright_neighbour_case(rng, contrast_db)
    truth = pixel_to_probe(P, PARAMS)
    coarse = segment(image, PARAMS).contour
    assert signed_area(coarse) / signed_area(truth) - 1.0 > 0.25  # what the image alone gives
    local = segment(image, PARAMS, initial_xy=pixel_to_probe(prior, PARAMS)).contour
    assert signed_area(local) / signed_area(truth) - 1.0 < -0.1
    result = segment(image, PARAMS, initial_xy=pixel_to_probe(prior, PARAMS), align=True)
    check_quality(result.quality, SegmentParams())
    c = float(np.hypot(*(centroid(result.contour) - centroid(truth)))) / PARAMS.pixel_size_m
    assert c < 1.5 and abs(signed_area(result.contour) / signed_area(truth) - 1.0) < 0.05
    assert result.quality.contrast_db > 0.5 * contrast_db


def test_a_prior_with_no_organ_under_it_is_lost():
    rng = np.random.default_rng(4)
    image = _tissue_image(_ellipse_uv((90.0, 105.0), (30.0, 20.0), 0.0), 0.0, PARAMS, rng)  # tissue only
    with pytest.raises(SegmentationLost, match="no organ along the prior"):
        segment(image, PARAMS, initial_xy=pixel_to_probe(_ellipse_uv((90.0, 105.0), (30.0, 20.0), 0.0), PARAMS),
                align=True)


def test_tracker_starts_a_first_frame_from_its_reference_and_keeps_it_on_reset():
    rng = np.random.default_rng(5)
    image, P, prior = _bright_neighbour_case(rng, 6.0, ((92.0, 100.0), (32.0, 22.5), 0.5))
    tracker = ContourTracker(PARAMS, reference=pixel_to_probe(prior, PARAMS))
    truth = pixel_to_probe(P, PARAMS)
    for _ in range(2):  # a first frame, then again after reset
        contour = tracker.extract(image)
        assert abs(signed_area(contour) / signed_area(truth) - 1.0) < 0.05
        tracker.reset()
    assert tracker.reference is not None


def test_tracker_with_a_reference_follows_a_moving_organ_beside_bright_texture():
    """Ten images of the organ moving 1 px right per image beside the bright disk: each image moves the
    reference onto the organ from its last alignment (align_start), within 1.5 px and 5 % every time, and the
    local search from there lands where a search from scratch does (within 0.6 px: the anchored refinement keeps
    a little of where each start lay, up to 0.5 px here; the free snake 0.3 px)."""
    rng = np.random.default_rng(6)
    blob = _ellipse_uv((140.0, 125.0), (18.0, 18.0), 0.0)
    prior = pixel_to_probe(_ellipse_uv((92.0, 100.0), (32.0, 22.5), 0.5), PARAMS)
    tracker = ContourTracker(PARAMS, reference=prior)
    for k in range(10):
        P = _ellipse_uv((85.0 + k, 105.0), (34.0, 24.0), 0.4)
        image = _tissue_image(P, 6.0, PARAMS, rng, also_bright=(blob,))
        start = tracker._theta
        contour = tracker.extract(image)
        truth = pixel_to_probe(P, PARAMS)
        c = float(np.hypot(*(centroid(contour) - centroid(truth)))) / PARAMS.pixel_size_m
        assert c < 1.5 and abs(signed_area(contour) / signed_area(truth) - 1.0) < 0.05, (k, c)
        assert (start is None) == (k == 0)  # from the second image on, the local search from the last one
        if start is not None:
            fresh = segment(image, PARAMS, initial_xy=prior, align=True).contour
            assert float(np.hypot(*(centroid(fresh) - centroid(contour)))) / PARAMS.pixel_size_m < 0.6


def test_tracker_follows_from_the_previous_contour_and_reports_its_confidence():
    """In tissue, the snake starts from the last contour; the tracker keeps the segmentation's confidence."""
    rng = np.random.default_rng(2)
    tracker = ContourTracker(PARAMS)
    for k in range(3):
        P = _ellipse_uv((90 + 0.5 * k, 105), (38, 30), 0.3)
        contour = tracker.extract(_tissue_image(P, 6.0, PARAMS, rng))
        assert abs(signed_area(contour) / signed_area(pixel_to_probe(P, PARAMS)) - 1.0) < 0.08
        assert 0.8 < tracker.quality.confidence <= 1.0
    tracker.reset()
    assert tracker.quality is None and tracker.previous is None


def test_self_intersection_is_flagged_and_zeroes_the_confidence():
    t = np.linspace(0.0, 2.0 * np.pi, 200, endpoint=False) + np.pi / 200  # no vertex at the crossing
    eight = np.stack([np.sin(t), np.sin(t) * np.cos(t)], axis=1)  # a figure eight: crosses itself at 0
    ellipse = np.stack([2.0 * np.cos(t), np.sin(t)], axis=1)
    assert self_intersects(eight) and not self_intersects(ellipse)
    assert not self_intersects(ellipse[:3])
    visible = np.full(200, 5.0)
    assert assess(eight, visible, 1.5).confidence == 0.0
    quality = assess(ellipse, np.where(np.arange(200) < 50, 0.5, 5.0), 1.5)  # a quarter without contrast
    assert quality.confidence == pytest.approx(0.75) and not quality.self_intersecting
    with pytest.raises(SegmentationLost, match="not visible over 25%"):
        check_quality(quality, SegmentParams())
    with pytest.raises(SegmentationLost, match="intersects itself"):
        check_quality(assess(eight, visible, 1.5), SegmentParams())


def _brute_force_self_intersects(P: np.ndarray) -> bool:
    """Reference: every pair of non-adjacent segments, one at a time, the same orientation test."""
    n = len(P)

    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    for i in range(n):
        for j in range(i + 2, n):
            if j - i == n - 1:
                continue
            a, b, c, e = P[i], P[(i + 1) % n], P[j], P[(j + 1) % n]
            if orient(a, b, c) * orient(a, b, e) < 0 and orient(c, e, a) * orient(c, e, b) < 0:
                return True
    return False


def test_self_intersection_sweep_matches_all_pairs():
    rng = np.random.default_rng(3)
    found = []
    for trial in range(300):
        n = int(rng.integers(4, 40))
        if trial % 3 == 0:  # random polygons: mostly crossing
            P = rng.random((n, 2)) * 10.0
        elif trial % 3 == 1:  # star-shaped: simple
            t = np.sort(rng.random(n)) * 2.0 * np.pi
            P = np.stack([np.cos(t), np.sin(t)], axis=1) * (5.0 + rng.random((n, 1)))
        else:  # a pixel lattice: collinear and touching segments, ties of the sweep
            P = np.round(rng.random((n, 2)) * 4.0)
        found.append(self_intersects(P))
        assert found[-1] == _brute_force_self_intersects(P), P
    assert any(found) and not all(found)


def _reference_smooth_path(cost: np.ndarray, stiffness: float) -> np.ndarray:
    """Reference: the closed-contour DP one point and one state at a time (float32 like the fast one)."""
    n, K = cost.shape
    h = n // 2
    tiled = np.concatenate([cost[n - h:], cost, cost[:h]]).astype(np.float32)
    S = PATH_STEP
    total, back = tiled[0].copy(), np.zeros((len(tiled), K), int)
    for i in range(1, len(tiled)):
        new = np.empty(K, np.float32)
        for k in range(K):
            options = [(total[k + s] + np.float32(stiffness * s * s), s) for s in range(-S, S + 1) if 0 <= k + s < K]
            value, back[i, k] = min(options, key=lambda o: o[0])  # the first of equal minima
            new[k] = tiled[i, k] + value
        total = new
    k = [int(np.argmin(total))]
    for i in range(len(tiled) - 1, 0, -1):
        k.append(k[-1] + back[i, k[-1]])
    return np.array(k[::-1][h:h + n])


def test_smooth_path_is_the_optimal_closed_path():
    rng = np.random.default_rng(5)
    for trial in range(6):
        cost = rng.random((int(rng.integers(5, 40)), int(rng.integers(3, 14)))).astype(np.float32) * 4.0
        if trial % 2:
            cost = np.round(cost)  # equal costs: ties broken alike
        path = smooth_path(cost, 0.7)
        assert np.array_equal(path, _reference_smooth_path(cost, 0.7))
        assert np.all(np.abs(np.diff(path)) <= PATH_STEP)


def test_the_compiled_smooth_path_is_the_numpy_one_bit_for_bit():
    """The numba kernel (the loop's path once numba is loaded) and the numpy version the first frames use pick the
    same states, ties included, on costs of the size of a real contour's fit."""
    rng = np.random.default_rng(11)
    compiled = jitted(compiled_bmode.smooth_path)
    steps = np.arange(-PATH_STEP, PATH_STEP + 1, dtype=np.float32)
    for trial in range(8):
        n, K = int(rng.integers(5, 260)), int(rng.integers(3, 26))
        cost = (rng.random((n, K)) * 40.0).astype(np.float32)
        if trial % 2:
            cost = np.round(cost)  # equal costs: ties
        h = n // 2
        tiled = np.concatenate([cost[n - h:], cost, cost[:h]])
        penalty = np.float32(rng.choice([0.5, 1.0, 1.7])) * steps**2
        path = np.empty(len(tiled) - h, np.int64)
        compiled(tiled, penalty, h, path)
        assert np.array_equal(path, smooth_path_numpy(tiled, penalty, h))


def test_an_edge_search_shorter_than_the_psf_step_is_a_lost_contour_not_a_crash():
    """Profiles of 9 samples, a blurred step of 7 (half 3): fewer than three edge candidates fit; the fit says
    the contour is lost (the sensor's target-lost path) instead of failing on an empty candidate array."""
    d = np.arange(-4.0, 5.0)  # (9,) offsets, px
    prof_t = np.zeros((9, 5), np.float32)
    level = np.full(5, 3.0, np.float32)
    with pytest.raises(SegmentationLost, match="no edge candidate"):
        fit_edges(prof_t, d, level, -level, np.zeros((5, 7), np.float32), reach=3.0, stiffness=1.0)


def _spiked_ellipse_uv(centre, axes, height: float, width: float, n: int = 400) -> np.ndarray:
    """An ellipse (pixels) with a pointed spike `height` px out at its +u end, `width` rad wide."""
    t = np.linspace(-np.pi, np.pi, n, endpoint=False)
    bump = height * np.clip(1.0 - np.abs(t) / width, 0.0, None) ** 2
    return np.asarray(centre) + np.stack([(axes[0] + bump) * np.cos(t), axes[1] * np.sin(t)], axis=1)


@pytest.mark.parametrize("align", [False, True])
def test_a_prior_with_a_tip_sharper_than_the_organ_gives_a_simple_contour(align):
    """A prior (another image's contour, a pole sharper than the organ's here) whose spike the snake pulls in:
    its points, moved along converging normals, crossed over in a swallowtail and the whole contour was refused
    as self-intersecting (4 of 20 kidney cuts near the desired pose); the loop is cut off: a simple contour
    within 3 % of the area."""
    rng = np.random.default_rng(0)
    P = _ellipse_uv((95.0, 105.0), (40.0, 25.0), 0.0)
    image = _tissue_image(P, 6.0, PARAMS, rng)
    prior = pixel_to_probe(_spiked_ellipse_uv((95.0, 105.0), (40.0, 25.0), 8.0, 0.1), PARAMS)
    result = segment(image, PARAMS, initial_xy=prior, align=align)
    check_quality(result.quality, SegmentParams())
    assert abs(signed_area(result.contour) / signed_area(pixel_to_probe(P, PARAMS)) - 1.0) < 0.03
