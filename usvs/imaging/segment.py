"""Organ contour extraction from B-mode images (the paper's "robust active snake", section IV), for an organ in
water or inside tissue of a few dB less echo (speckle on both sides).

Pipeline per image (`segment`; `extract_contour` adds the quality check; `ContourTracker` for a sequence):

1. Region (coarse, first images only): at half resolution (`cv2.pyrDown`), a Gaussian blur, Otsu's level,
   then rounds of a level between the organ's median and that of a ring around it (`_level_region`), the
   connected component containing the seed point (the previous centroid) or else the largest one, penalised by
   its distance to the image centre; leaks into bright background cut off through their necks by openings
   that grow while the region still runs along the image border (`_cut_leaks`); its outer boundary (holes
   ignored) resampled every `spacing_px` and smoothed. In a sequence the snake starts from the previous
   contour instead. In tissue, where texture as bright as the organ may touch it and a region grown from the
   image leaks into it, the snake can start from a contour of another image instead (``align``: the desired
   image's contour for images near the desired pose, an operator's rough outline of the first image, the
   `ContourTracker`'s reference): moved as a whole onto the organ by the affine map of largest region
   contrast across it (`usvs.imaging.align`), then refined under a shape prior (`usvs.imaging.region_fit`:
   the contour is the prior up to an affine map plus a penalised deformation, fitted to the edge costs of
   step 2; refinement "anchored") or, for comparison, by `aligned_iterations` rounds of the free snake
   (refinement "snake").
2. Refinement, a region-based active contour (`_refine`, `_edges`): intensity profiles across the boundary
   along each point's normal, read bilinearly from the unblurred log image and averaged tangentially over
   neighbouring points; region statistics (mean log levels) inside and outside; on each profile the edge is
   the least-squares fit of the expected log level of two speckle regions blurred by the scanner's PSF at that
   depth (`usvs.imaging.beam`) — with fully developed speckle the mean log intensity is 10·log10 of the mean
   intensity minus a constant, so the fit is unbiased whatever the contrast, unlike a level crossing
   (`fit_edges`; the profile and edge-model pieces are `usvs.imaging.profiles`'). In tissue the model adds the
   weak specular echo of a wall oblique to the beam, its amplitude estimated along the contour (without it,
   such walls sat 0.4–0.6 px outwards). The fit's costs of every candidate offset of every point go through a
   dynamic programme that picks the optimal smooth closed boundary (`smooth_path`: noise cannot hold a point
   at a local minimum). A specular echo that rises `echo_db` above the organ's level marks the surface instead.
   Offsets
   are filtered along the contour (running median of 5, Gaussian `regularization_px`: the internal energy),
   with widths that grow as the contrast falls (`smoothing_scale`), and applied; from a prior contour, small
   loops (swallowtails, where points moved along converging normals cross over) are cut off (`remove_loops`);
   rounds until the median offset is under 0.25 px. Sub-pixel contour, every `spacing_px`.
3. Failure detection (`SegmentationLost`, with the reason) and confidence (`usvs.imaging.contour_quality`): no
   bright region, a region or contour of fewer than `min_area_px`, a region touching the image border
   (`reject_border`), a self-intersecting contour, a boundary not visible (local contrast under
   `min_contrast_db`) along more than `max_low_contrast` of the contour (lost in noise or shadow, or a region
   that leaked), and in `ContourTracker` a centroid jump over `max_centroid_jump_px` or a relative area
   change over `max_area_change` between frames.

Accuracy: `usvs.analysis.segmentation_accuracy` (benchmarks/segmentation.py) on the realistic images;
tests/test_segment.py against exact ellipse sections in water and in 4–6 dB tissue. Desired features computed
from the desired image through the same pipeline cancel a constant bias.

The contour is returned in metres in the probe frame {s}, counter-clockwise (positive shoelace area
in (x, y)), through `usvs.imaging.bmode.pixel_to_probe`; with reject_border=False, points are kept in the
image rectangle when the organ is cut by the image border.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import cv2
import numpy as np

from usvs.imaging.align import Alignment, align_contour
from usvs.imaging.bmode import BmodeParams, pixel_to_probe, probe_to_pixel
from usvs.imaging.contour_quality import ContourQuality, assess
from usvs.imaging.profiles import (
    BAND_GAP_PX,
    BAND_WIDTH_PX,
    BORDER_PX,
    CONVERGED_PX,
    ECHO_SMOOTHING_PX,
    PROFILE_STEP_PX,
    SegmentationLost,
    band_means,
    blurred_step,
    boundary_echo,
    circular_smooth,
    contour_normals,
    echo_peaks,
    fit_edges,
    median5,
    profile_offsets,
    psf_sigma_px,
    read_profiles,
    remove_loops,
    resample_closed,
    smoothing_scale,
)
from usvs.vision.moments import centroid, signed_area


@dataclass(frozen=True)
class SegmentParams:
    """Contour-extraction parameters (pixels unless the name says otherwise).

    Attributes:
        smoothing_px: speckle-reducing blur of the region step: a Gaussian of σ = smoothing_px half-resolution
            pixels (after pyrDown).
        region_drop_db: in water, the region is trimmed to within a few pixels of the blurred image above this
            many dB below the organ's median level (when that is above Otsu's level).
        reject_border: a region running along the image border (more than a few pixels) raises
            `SegmentationLost` (the section is not wholly in view, or the region leaked into noise);
            False keeps the visible part.
        min_area_px: smallest accepted region and contour area, in pixels.
        min_contrast_db: smallest organ − background contrast (local region statistics across the edge, dB)
            at which a contour point counts as visible (`usvs.imaging.contour_quality`).
        max_low_contrast: largest accepted fraction of the contour with contrast below
            min_contrast_db (a boundary lost in noise, or a region that leaked into it).
        spacing_px: contour point spacing.
        profile_px: how far the edge is looked for on each side of the coarse region's contour.
        track_px: the same from the previous image's contour (`ContourTracker`).
        tangential_px: σ (arc length) of the tangential averaging of profiles.
        regularization_px: σ (arc length) of the Gaussian smoothing of the normal offsets.
        echo_db: an echo peak that rises this much above the organ's level is taken as the edge.
        stiffness: cost of a step of the edge offset between neighbouring contour points (the optimal smooth
            boundary, `smooth_path`), in units of the fit's noise-normalised squared residual per grid step².
        iterations: most refinement rounds; refinement stops once the median offset is under 0.25 px.
        aligned_iterations: most rounds of the free snake (refinement "snake") after a prior contour was moved
            onto the organ (`segment`'s align): it has the organ's shape already; more rounds let the snake drift
            into texture as bright as the organ (tissue).
        refinement: after a prior contour was moved onto the organ (`segment`'s align): "anchored", the
            refinement held to the prior's shape up to an affine map (`usvs.imaging.region_fit`), or "snake",
            `aligned_iterations` rounds of the free snake (the earlier method, kept for comparison).
        shape_prior: κ of the anchored refinement from a contour extracted from another image: the cost of a
            deformation from the affine-mapped prior, per px², in the edge fit's noise-normalised units (`edge_sse`).
        outline_prior: the same from an operator's rough outline (`segment`'s prior_is_outline): loose.
        outline_reach_px: how far the anchored refinement looks for the edge per round from such an outline.
        max_centroid_jump_px: largest accepted centroid motion between frames (tracking).
        max_area_change: largest accepted relative area change between frames (tracking).
    """

    smoothing_px: float = 2.0
    region_drop_db: float = 6.0
    reject_border: bool = True
    min_area_px: int = 80
    min_contrast_db: float = 1.5
    max_low_contrast: float = 0.2
    spacing_px: float = 1.5
    profile_px: float = 6.0
    track_px: float = 3.0
    tangential_px: float = 4.0
    regularization_px: float = 2.0
    echo_db: float = 3.0
    iterations: int = 3
    aligned_iterations: int = 1
    refinement: Literal["anchored", "snake"] = "anchored"
    shape_prior: float = 1.0
    outline_prior: float = 0.2
    outline_reach_px: float = 5.0
    stiffness: float = 1.0
    max_centroid_jump_px: float = 20.0
    max_area_change: float = 0.3

    def __post_init__(self) -> None:
        if self.refinement not in REFINEMENTS:
            raise ValueError(f"SegmentParams.refinement must be one of {', '.join(REFINEMENTS)}, "
                             f"got {self.refinement!r}")


#: The refinements after a prior contour was moved onto the organ (`SegmentParams.refinement`).
REFINEMENTS = ("anchored", "snake")
#: Half-resolution pixels by which Otsu's region may extend beyond the raised-level core.
_CORE_REACH = 3
#: A region may touch the image border along this many half-resolution pixels (blur of a nearby organ).
_BORDER_TOUCH = 4
_DISK3 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
_CORE_DISK = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * _CORE_REACH + 1,) * 2)
#: The organ's surroundings: a ring this wide (half-resolution pixels) around Otsu's region.
_RING_DISK = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * 8 + 1,) * 2)
#: Rounds of the region level after Otsu's (which a small organ pulls towards the background): the organ's median
#: less _LEVEL_SHARE of its contrast to its surroundings (under ½: bright texture of the medium stays out; the
#: active contour then moves the boundary out to the edge).
_MIDPOINT_ROUNDS = 3
_LEVEL_SHARE = 0.5
#: Openings that cut leaks into bright background (texture, neighbours) off the region through their necks: disks
#: of these shares of the region's equivalent radius, at least _LEAK_MIN_PX half-resolution pixels (`_cut_leaks`).
_LEAK_SHARES = (0.15, 0.3, 0.45)
_LEAK_MIN_PX = 3
#: σ (arc length, pixels) of the smoothing of the coarse, half-resolution contour.
_COARSE_SMOOTHING_PX = 3.0
#: The region statistics are smoothed along the contour over this many times the tangential σ.
_REGION_SMOOTHING = 8.0


def _component(blur: np.ndarray, level: float, params: SegmentParams,
               seed_uv: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Mask (uint8) and centroid (2,) (half-resolution pixels) of the bright component at `level`."""
    _, binary = cv2.threshold(blur, level, 1, cv2.THRESH_BINARY)
    binary = cv2.morphologyEx(cv2.morphologyEx(binary, cv2.MORPH_OPEN, _DISK3), cv2.MORPH_CLOSE, _DISK3)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n < 2:
        raise SegmentationLost("no bright region in the image (water only?)")
    label = 0
    if seed_uv is not None:
        iu, iv = int(round(seed_uv[0])), int(round(seed_uv[1]))
        if 0 <= iv < labels.shape[0] and 0 <= iu < labels.shape[1]:
            label = int(labels[iv, iu])
    if label == 0:  # the largest region, penalised by its distance to the image centre
        h, w = labels.shape
        dist = np.hypot(centroids[1:, 0] - 0.5 * (w - 1), centroids[1:, 1] - 0.5 * (h - 1))
        label = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA] / (1.0 + (dist / (0.5 * max(h, w))) ** 2)))
    area = 4 * int(stats[label, cv2.CC_STAT_AREA])
    if area < params.min_area_px:
        raise SegmentationLost(f"the organ region has about {area} px, fewer than "
                               f"min_area_px={params.min_area_px}")
    return (labels == label).astype(np.uint8), centroids[label]


def _touching(mask: np.ndarray) -> int:
    """Pixels of the mask (uint8) on the image border."""
    return int(mask[0].sum() + mask[-1].sum() + mask[1:-1, 0].sum() + mask[1:-1, -1].sum())


def _level_region(blur: np.ndarray, params: SegmentParams, seed: np.ndarray | None,
                  otsu: float) -> tuple[np.ndarray, np.ndarray]:
    """Mask and centroid of the organ in the blurred half-resolution image: Otsu's level `otsu`, then rounds of the
    organ's median less _LEVEL_SHARE of its contrast to a ring around it (a small organ pulls Otsu's level
    towards the background; a speckled medium's ring gives the medium's level)."""
    mask, centroid = _component(blur, otsu, params, seed)
    for _ in range(_MIDPOINT_ROUNDS):
        ring = cv2.dilate(mask, _RING_DISK) & (1 - mask)
        if not ring.any():
            break
        organ, around = float(np.median(blur[mask > 0])), float(np.median(blur[ring > 0]))
        mask, centroid = _component(blur, organ - _LEVEL_SHARE * (organ - around), params, centroid)
    return mask, centroid


def _cut_leaks(mask: np.ndarray, centroid: np.ndarray, params: SegmentParams) -> tuple[np.ndarray, np.ndarray]:
    """The region without its leaks into bright background (texture, neighbours): opened by a disk of
    _LEAK_SHARES of its equivalent radius (at least _LEAK_MIN_PX), larger in turn while the opened region
    still runs along the image border (a leak reaching it; an organ cut by the border stays on it)."""
    r_eq = np.sqrt(mask.sum() / np.pi)
    for share in _LEAK_SHARES:
        radius = max(_LEAK_MIN_PX, int(round(share * r_eq)))
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
        opened, middle = _component(cv2.morphologyEx(mask, cv2.MORPH_OPEN, disk), 0.5, params, centroid)
        if _touching(opened) <= _BORDER_TOUCH:
            break
    return opened, middle


def _region(image: np.ndarray, params: SegmentParams, seed_uv: np.ndarray | None,
            db_per_gray: float) -> np.ndarray:
    """Coarse contour (n, 2) in pixel coordinates (u, v) of the organ region, counter-clockwise.

    Works at half resolution (`cv2.pyrDown`, itself a Gaussian low-pass), Gaussian-blurred (σ = smoothing_px):
    the region at a level between the organ and its surroundings (`_level_region`), leaks cut off
    (`_cut_leaks`); in water, a core above `region_drop_db` below the organ's median then trims from the region
    what lies farther than _CORE_REACH from it, so that noise amplified by TGC next to the organ does not join
    the region."""
    small = cv2.pyrDown(image)
    blur = cv2.GaussianBlur(small, (0, 0), params.smoothing_px)
    seed = None if seed_uv is None else 0.5 * np.asarray(seed_uv)  # pyrDown: full-resolution pixel 2i ↔ i
    otsu, _ = cv2.threshold(blur, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)  # once: the same image twice
    mask, centroid = _cut_leaks(*_level_region(blur, params, seed, otsu), params)
    level = float(np.median(blur[mask > 0])) - params.region_drop_db / db_per_gray
    if level > otsu:
        core, _ = _component(blur, level, params, centroid)  # keep the boundary near the raised-level core
        mask, _ = _component(mask & cv2.dilate(core, _CORE_DISK), 0.5, params, centroid)
    if params.reject_border and _touching(mask) > _BORDER_TOUCH:
        raise SegmentationLost("the organ region reaches the image border: the organ is not wholly in "
                               "view, or its region leaked into noise (reject_border=True)")
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    C = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(float)
    C = 2.0 * C  # half-resolution pixel centres → full resolution (cv2.pyrDown: pixel i is centred on 2i)
    return C[::-1] if signed_area(C) < 0 else C


class _Edges(NamedTuple):
    offset: np.ndarray  # (n,) edge position along each normal, pixels
    contrast_db: np.ndarray  # (n,) organ − background level across the edge (local region statistics), dB


def _edges(image_db: np.ndarray, P: np.ndarray, normals: np.ndarray, params: SegmentParams,
           bmode: BmodeParams, scale: float = 1.0, reach: float | None = None) -> _Edges:
    """Edge offsets along the normals of the ccw contour P (n, 2), pixel coordinates, in a dB image.

    Region statistics, then the boundary between them: the mean levels inside and outside (`band_means`), and
    the least-squares edge of their step blurred by the PSF (`fit_edges`); a strong echo overrides it
    (`echo_peaks`). Two passes: the statistics are read again about the first pass's edges. reach: how far the
    edge is looked for on each side, pixels (default profile_px)."""
    step = PROFILE_STEP_PX
    reach = params.profile_px if reach is None else reach
    gap, width = BAND_GAP_PX, BAND_WIDTH_PX
    d = profile_offsets(reach)
    prof = read_profiles(image_db, P, normals, d)
    sigma_pts = scale * params.tangential_px / params.spacing_px
    prof = circular_smooth(prof, sigma_pts)
    sigma = psf_sigma_px(P, normals, bmode)
    blur, echo = blurred_step(sigma, step), boundary_echo(sigma, step, normals)
    prof_t = np.ascontiguousarray(prof.T)  # (m, n) for the fit
    edge = np.zeros(len(P), np.float32)
    for smooth in (False, True):  # a first estimate for the statistics, then the optimal smooth boundary
        c_in, c_out = band_means(prof, d, edge, gap, width, _REGION_SMOOTHING * sigma_pts)
        offset = fit_edges(prof_t, d, c_in, c_out, blur, reach, params.stiffness if smooth else 0.0, echo,
                           ECHO_SMOOTHING_PX / params.spacing_px)
        offset = echo_peaks(prof, d, offset, c_in, params.echo_db)
        edge = circular_smooth(median5(offset), sigma_pts)
    c_in, c_out = band_means(prof, d, edge, gap, width, _REGION_SMOOTHING * sigma_pts)
    return _Edges(offset, c_in - c_out)


class Segmentation(NamedTuple):
    """One extracted contour: contour (N, 2) m in {s}, counter-clockwise; quality: the segmentation's own
    confidence in it (`usvs.imaging.contour_quality.ContourQuality`); theta: with ``align``, the parameters (6,)
    of the map that moved the prior (`usvs.imaging.align.Alignment.theta`), else None."""

    contour: np.ndarray
    quality: ContourQuality
    theta: np.ndarray | None = None


def _refine(image_db: np.ndarray, P: np.ndarray, params: SegmentParams, bmode: BmodeParams,
            coarse: bool) -> tuple[np.ndarray, np.ndarray]:
    """The active contour: P (n, 2) pixels moved along its normals to the edges (`_edges`), offsets filtered
    along the contour (running median of 5, Gaussian: the internal energy), until the median offset is under
    CONVERGED_PX or after `iterations` rounds. The smoothing widths grow as the contrast falls
    (`smoothing_scale`): a boundary of a few dB needs more averaging along it. The edge is looked for within
    profile_px of a coarse region (coarse), within track_px of the previous image's contour (the organ moves
    little between images; a wider search drifts into the texture of the surroundings); from a prior contour,
    small loops are cut off after each round (`remove_loops`; from a coarse region a crossing marks a ragged,
    leaking region, which the quality check refuses: the liver and the kidney with structures of the
    gallery). Points are kept inside
    the image (an organ cut by its border: the visible part). Returns (P, the last round's contrast (dB) at the
    points off the image border, whose boundary is the organ's)."""
    scale = 1.0
    far = np.array(image_db.shape[::-1], float) - 0.5
    reach = params.profile_px if coarse else params.track_px
    for it in range(params.iterations):
        nrm = contour_normals(P)
        edges = _edges(image_db, P, nrm, params, bmode, scale, reach)
        inside = np.all((P > -0.5 + BORDER_PX) & (P < far - BORDER_PX), axis=1)
        if it == 0:
            scale = smoothing_scale(float(np.median(edges.contrast_db)))
        offset = circular_smooth(median5(edges.offset), scale * params.regularization_px / params.spacing_px)
        P = np.clip(P + offset[:, None] * nrm, -0.5, far)
        P = resample_closed(P if coarse else remove_loops(P), params.spacing_px)
        if np.median(np.abs(offset)) < CONVERGED_PX:
            break
    return P, edges.contrast_db[inside]


def _aligned(image_db: np.ndarray, P: np.ndarray, params: SegmentParams, start: np.ndarray | None) -> Alignment:
    """The prior contour P (n, 2) pixels moved as a whole onto the organ (`usvs.imaging.align`, from θ = start
    when given); a prior that finds no organ (band contrast under min_contrast_db) raises `SegmentationLost`."""
    alignment = align_contour(image_db, P, start)
    if alignment.contrast_db < params.min_contrast_db:
        raise SegmentationLost(f"no organ along the prior contour moved onto the image (contrast "
                               f"{alignment.contrast_db:.1f} dB < min_contrast_db={params.min_contrast_db})")
    return alignment


def segment(image: np.ndarray, bmode: BmodeParams, params: SegmentParams = SegmentParams(),
            seed_xy: np.ndarray | None = None, initial_xy: np.ndarray | None = None,
            align: bool = False, align_start: np.ndarray | None = None,
            prior_is_outline: bool = False) -> Segmentation:
    """The organ contour and the segmentation's confidence in it, from a B-mode image (module docstring).

    Args:
        image: (H, W) uint8 B-mode image with the pixel convention of `usvs.imaging.bmode`.
        bmode: the imaging parameters (pixel size, dynamic range, PSF widths).
        params: extraction parameters.
        seed_xy: (2,) a point in {s} (metres) inside the organ, e.g. the previous centroid; None
            picks the largest region nearest the image centre.
        initial_xy: (M, 2) a contour in {s} (metres) to start the active contour from (the previous image's:
            the snake follows the organ); None starts from the coarse region.
        align: first move initial_xy as a whole onto the organ (`usvs.imaging.align`: for a contour of another
            image, e.g. the desired image's or an operator's rough outline of the first image), then refine it
            as `SegmentParams.refinement` says: "anchored", held to its shape (`usvs.imaging.region_fit`), or
            "snake", `aligned_iterations` rounds of the free snake.
        align_start: θ (6,) of the same initial_xy's alignment in the previous image (`Segmentation.theta`):
            only a local search from it (a sequence).
        prior_is_outline: with align, initial_xy is an operator's rough outline (a loose shape prior:
            `SegmentParams.outline_prior`, `outline_reach_px`), not a contour extracted from another image
            (`SegmentParams.shape_prior`). The caller knows which; ignored without align.

    Raises:
        SegmentationLost: no organ region, or one too small; with align, no organ along the moved prior.
    """
    image = np.asarray(image)
    if image.shape != bmode.shape or image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 of shape {bmode.shape}, got {image.dtype} {image.shape}")
    db_per_gray = bmode.dynamic_range_db / 255.0
    if initial_xy is None:
        seed_uv = None if seed_xy is None else probe_to_pixel(np.asarray(seed_xy, float), bmode)
        P = resample_closed(_region(image, params, seed_uv, db_per_gray), params.spacing_px)
        P = circular_smooth(P, _COARSE_SMOOTHING_PX / params.spacing_px).astype(float)  # pixel staircase
    image_db = image.astype(np.float32) * np.float32(db_per_gray)
    theta = None
    if initial_xy is not None:
        P = probe_to_pixel(np.asarray(initial_xy, float), bmode)
        P = resample_closed(P[::-1] if signed_area(P) < 0 else P, params.spacing_px)
        if align:
            alignment = _aligned(image_db, P, params, align_start)
            P, theta = resample_closed(alignment.contour, params.spacing_px), alignment.theta
            params = replace(params, iterations=params.aligned_iterations)
    if align and initial_xy is not None and params.refinement == "anchored":
        from usvs.imaging import region_fit  # it builds on this module's profiles and edge costs

        P, contrast_db = region_fit.anchored_fit(image_db, P, params, bmode, prior_is_outline)
    else:
        P, contrast_db = _refine(image_db, P, params, bmode, coarse=initial_xy is None)
    area = signed_area(P)
    if area < params.min_area_px:
        raise SegmentationLost(f"the organ contour encloses {max(area, 0.0):.0f} px, fewer than "
                               f"min_area_px={params.min_area_px}")
    quality = assess(P, contrast_db, params.min_contrast_db)
    return Segmentation(pixel_to_probe(P, bmode), quality, theta)


def check_quality(quality: ContourQuality, params: SegmentParams) -> None:
    """Raise `SegmentationLost` for a contour the segmentation does not trust: self-intersecting, or with its
    boundary not visible (contrast under min_contrast_db) along more than max_low_contrast of it (a boundary
    lost in noise or shadow, or a region that leaked into the background)."""
    if quality.self_intersecting:
        raise SegmentationLost("the extracted contour intersects itself")
    low = 1.0 - quality.visible_fraction
    if low > params.max_low_contrast:
        raise SegmentationLost(
            f"the organ boundary is not visible over {100 * low:.0f}% of the contour (contrast below "
            f"min_contrast_db={params.min_contrast_db}; max_low_contrast={params.max_low_contrast})")


def extract_contour(image: np.ndarray, bmode: BmodeParams, params: SegmentParams = SegmentParams(),
                    seed_xy: np.ndarray | None = None) -> np.ndarray:
    """The organ contour (N, 2) in metres in {s}, counter-clockwise, from a B-mode image (`segment`), or
    `SegmentationLost` when there is none or the segmentation does not trust it (`check_quality`)."""
    result = segment(image, bmode, params, seed_xy)
    check_quality(result.quality, params)
    return result.contour


class ContourTracker:
    """Contour extraction over an image sequence (the paper's snake following the organ), with frame-to-frame
    failure detection.

    Without a `reference`, each image starts the active contour from the previous contour (`segment` with
    ``initial_xy``); when the segmentation does not trust that result (`check_quality`), it tries that contour
    moved as a whole onto the organ first (``align``), then the coarse region seeded by the previous centroid.
    With a reference (the desired image's contour, an operator's outline of the first image: a shape the
    segmentation trusts), each image moves the reference onto the organ instead, searching from where it lay
    in the last image (``align_start``), then from scratch, before the starts above: in tissue a snake
    carried from image to image creeps into texture as bright as the organ (its area grew by 39 % over 100
    images from the initial to the desired pose of heart_bmode in soft tissue; 3 % from the reference).
    reference_is_outline: the reference is an operator's rough outline (a loose shape prior, `segment`'s
    prior_is_outline; the caller knows: the scene's ``imaging.outline_m``), not an extracted contour.
    A centroid jump larger than `max_centroid_jump_px` or a relative area change larger than
    `max_area_change` from the previous contour raises `SegmentationLost` (the previous contour is then kept;
    call `reset` to start afresh). `quality` is the last accepted contour's `ContourQuality`.
    """

    def __init__(self, bmode: BmodeParams, params: SegmentParams = SegmentParams(),
                 reference: np.ndarray | None = None, reference_is_outline: bool = False) -> None:
        self.bmode = bmode
        self.params = params
        self.previous: np.ndarray | None = None
        self.quality: ContourQuality | None = None
        self.reference = reference  # (M, 2) m in {s}: where a first frame's snake starts, kept by reset
        self.reference_is_outline = reference_is_outline  # the reference is an operator's rough outline
        self._theta: np.ndarray | None = None  # the reference's alignment in the last accepted image

    def reset(self) -> None:
        """Forget the previous contour (the next image is treated as a first frame; the reference stays)."""
        self.previous = None
        self.quality = None
        self._theta = None

    def extract(self, image: np.ndarray) -> np.ndarray:
        """The contour (N, 2) in metres in {s}, counter-clockwise, of the organ in `image`."""
        result, theta = self._segment(image)
        if self.previous is not None:
            p = self.bmode.pixel_size_m
            jump = float(np.hypot(*(centroid(result.contour) - centroid(self.previous)))) / p
            if jump > self.params.max_centroid_jump_px:
                raise SegmentationLost(f"contour centroid jumped {jump:.1f} px between frames "
                                       f"(max_centroid_jump_px={self.params.max_centroid_jump_px})")
            a0, a1 = signed_area(self.previous), signed_area(result.contour)
            change = abs(a1 - a0) / a0
            if change > self.params.max_area_change:
                raise SegmentationLost(f"contour area changed by {100 * change:.0f}% between frames "
                                       f"(max_area_change={self.params.max_area_change})")
        self.previous, self.quality, self._theta = result.contour, result.quality, theta
        return result.contour

    def _starts(self) -> list[tuple[np.ndarray, bool, np.ndarray | None]]:
        """(contour in {s}, align, θ to align from) to try in turn: with a reference, the reference moved
        from its alignment in the last image (when the last contour came from it), then from scratch; then
        the snake from the previous contour, and that contour moved as a whole first."""
        starts: list[tuple[np.ndarray, bool, np.ndarray | None]] = []
        if self.reference is not None:
            if self._theta is not None:
                starts.append((self.reference, True, self._theta))
            starts.append((self.reference, True, None))
        if self.previous is not None:
            starts += [(self.previous, False, None), (self.previous, True, None)]
        return starts

    def _segment(self, image: np.ndarray) -> tuple[Segmentation, np.ndarray | None]:
        """The first trusted result of `_starts`, else the coarse region seeded by the previous centroid; with
        the alignment θ of the reference when the result came from it (else None)."""
        for start, align, theta in self._starts():
            try:
                outline = self.reference_is_outline and start is self.reference
                result = segment(image, self.bmode, self.params, initial_xy=start, align=align, align_start=theta,
                                 prior_is_outline=outline)
                check_quality(result.quality, self.params)
                return result, (result.theta if start is self.reference else None)
            except SegmentationLost:
                pass
        seed = None if self.previous is None else centroid(self.previous)
        result = segment(image, self.bmode, self.params, seed)
        check_quality(result.quality, self.params)
        return result, None

