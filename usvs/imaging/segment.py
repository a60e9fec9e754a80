"""Organ contour extraction from B-mode images (the paper's "robust active snake", section IV).

Pipeline per image (`extract_contour`; `ContourTracker` for a sequence):

1. Region (speckle-robust, coarse): at half resolution (`cv2.pyrDown`), two box blurs, Otsu
   threshold, morphological opening and closing, then the connected component containing the seed
   point (the previous centroid) or else the largest one, penalised by its distance to the image
   centre; its outer boundary (holes ignored) is resampled every `spacing_px` and smoothed.
2. Refinement, an edge-based active contour: every contour point moves along its normal to the
   edge found on the intensity profile across the boundary, read bilinearly from the unblurred
   image. Profiles are averaged tangentially over neighbouring points (the snake's smoothing acts
   along the contour, so the edge is not widened across it). On a profile the edge is where the
   mean log level falls `edge_drop_db` = 3.01 dB below the tissue plateau, read 2.5–6 px inside
   the edge: with fully developed speckle the expected log intensity is 10·log10 of the expected
   intensity minus a constant, and at a boundary blurred by any symmetric PSF the expected
   intensity is half the tissue's, so that level marks the boundary without knowing the PSF.
   Where a specular echo rises more than `echo_db` above the plateau, its peak (sub-sample,
   parabolic) is the edge instead: the echo is centred on the surface. The offsets are filtered
   along the contour (running median of 5, Gaussian `regularization_px`: the internal energy) and
   applied. One round suffices from the coarse contour; more rounds run (up to `iterations`) only
   while offsets reach half the profile length. Sub-pixel contour, every `spacing_px`.
3. Failure detection (`SegmentationLost`, with the reason): no bright region, a region or contour
   of fewer than `min_area_px`, organ/background contrast under `min_contrast_db` along more than
   `max_low_contrast` of the contour, a region touching the image border (`reject_border`), and in
   `ContourTracker` a centroid jump over `max_centroid_jump_px` or a relative area change over
   `max_area_change` between frames.

Measured against exact ellipse sections (benchmarks/bmode_speed.py, default parameters): centroid
≈ 0.25 px rms, α ≈ 0.7° rms (A/B ≥ 1.3), area bias ≈ −0.2 % with ≈ 0.9 % spread. The edge rule is
slightly inward-biased where there is no echo (≈ 0.5 px: dark speckle next to the boundary pulls the
level crossing inwards; area −3.5 % with boundary_echo = 0); desired features computed from the
desired image through the same pipeline cancel such bias.

The contour is returned in metres in the probe frame {s}, counter-clockwise (positive shoelace area
in (x, y)), through `usvs.imaging.bmode.pixel_to_probe`; with reject_border=False, points are clipped to the
image rectangle when the organ is cut by the image border.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from usvs.imaging.bmode import BmodeParams, pixel_to_probe, probe_to_pixel
from usvs.vision.moments import centroid, signed_area


class SegmentationLost(RuntimeError):
    """The organ contour could not be extracted from the image (or jumped between frames)."""


@dataclass(frozen=True)
class SegmentParams:
    """Contour-extraction parameters (pixels unless the name says otherwise).

    Attributes:
        smoothing_px: speckle-reducing blur of the region step: two box filters of 2r − 1 half-resolution
            pixels, r = round(smoothing_px) (with pyrDown, σ ≈ 2.5 px at the default 2).
        region_drop_db: the region is the blurred image above the larger of Otsu's level and this
            many dB below the organ's median level.
        reject_border: a region running along the image border (more than a few pixels) raises
            `SegmentationLost` (the section is not wholly in view, or the region leaked into noise);
            False keeps the visible part.
        min_area_px: smallest accepted region and contour area, in pixels.
        min_contrast_db: smallest accepted difference between the tissue plateau and the background
            level just outside the edge, along each profile, in dB.
        max_low_contrast: largest accepted fraction of the contour with contrast below
            min_contrast_db (a boundary lost in noise, or a region that leaked into it).
        spacing_px: contour point spacing.
        profile_px: half-length of the normal profiles.
        tangential_px: σ (arc length) of the tangential averaging of profiles.
        regularization_px: σ (arc length) of the Gaussian smoothing of the normal offsets.
        edge_drop_db: level below the tissue plateau that marks the edge (3.01 dB: half intensity).
        echo_db: an echo peak that rises this much above the plateau is taken as the edge.
        iterations: most refinement rounds; refinement stops once 90% of the offsets are under
            half the profile length (one round from the usual coarse contour).
        max_centroid_jump_px: largest accepted centroid motion between frames (tracking).
        max_area_change: largest accepted relative area change between frames (tracking).
    """

    smoothing_px: float = 2.0
    region_drop_db: float = 6.0
    reject_border: bool = True
    min_area_px: int = 80
    min_contrast_db: float = 10.0
    max_low_contrast: float = 0.2
    spacing_px: float = 1.5
    profile_px: float = 6.0
    tangential_px: float = 4.0
    regularization_px: float = 2.0
    edge_drop_db: float = 3.01
    echo_db: float = 3.0
    iterations: int = 3
    max_centroid_jump_px: float = 20.0
    max_area_change: float = 0.3


#: Half-resolution pixels by which Otsu's region may extend beyond the raised-level core.
_CORE_REACH = 3
#: A region may touch the image border along this many half-resolution pixels (blur of a nearby organ).
_BORDER_TOUCH = 4
_DISK3 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
_CORE_DISK = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * _CORE_REACH + 1,) * 2)
#: σ (arc length, pixels) of the smoothing of the coarse, half-resolution contour.
_COARSE_SMOOTHING_PX = 3.0
#: Tissue plateau window, pixels inside the edge.
_PLATEAU_PX = (2.5, 6.0)


def _resample_closed(P: np.ndarray, spacing: float) -> np.ndarray:
    """Points every `spacing` of arc length along the closed polyline P (n, 2) (at least 16)."""
    Q = np.vstack([P, P[:1]])
    seg = np.hypot(*np.diff(Q, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(16, int(round(s[-1] / spacing)))
    t = np.arange(n) * (s[-1] / n)
    return np.stack([np.interp(t, s, Q[:, 0]), np.interp(t, s, Q[:, 1])], axis=1)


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


def _region(image: np.ndarray, params: SegmentParams, seed_uv: np.ndarray | None,
            db_per_gray: float) -> np.ndarray:
    """Coarse contour (n, 2) in pixel coordinates (u, v) of the organ region, counter-clockwise.

    Works at half resolution (`cv2.pyrDown`, itself a Gaussian low-pass), box-blurred twice. Otsu's
    level finds the organ; a core above `region_drop_db` below the organ's median then trims from
    Otsu's region what lies farther than _CORE_REACH from it, so that noise amplified by TGC next to
    the organ does not join the region while the boundary stays Otsu's."""
    small = cv2.pyrDown(image)
    r = max(1, int(round(params.smoothing_px)))
    blur = cv2.blur(cv2.blur(small, (2 * r - 1, 2 * r - 1)), (2 * r - 1, 2 * r - 1))
    otsu, _ = cv2.threshold(blur, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    seed = None if seed_uv is None else 0.5 * (np.asarray(seed_uv) - 0.5)
    mask, centroid = _component(blur, otsu, params, seed)
    tissue = float(np.median(blur[mask > 0]))
    level = tissue - params.region_drop_db / db_per_gray
    if level > otsu:  # keep Otsu's boundary, but only near the core above the raised level
        core, _ = _component(blur, level, params, centroid)
        near = cv2.dilate(core, _CORE_DISK)
        mask, _ = _component(mask & near, 0.5, params, centroid)
    touching = int(mask[0].sum() + mask[-1].sum() + mask[1:-1, 0].sum() + mask[1:-1, -1].sum())
    if params.reject_border and touching > _BORDER_TOUCH:
        raise SegmentationLost("the organ region reaches the image border: the organ is not wholly in "
                               "view, or its region leaked into noise (reject_border=True)")
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    C = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(float)
    C = 2.0 * C + 0.5  # half-resolution pixel centres → full resolution
    return C[::-1] if signed_area(C) < 0 else C


@lru_cache(maxsize=32)
def _gauss_column(sigma: float) -> np.ndarray:
    r = int(np.ceil(3.0 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return (k / k.sum()).astype(np.float32)[:, None]


def _circular_smooth(a: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing (σ in samples) along axis 0 of a (n,) or (n, m) array, wrapping; float32."""
    if sigma <= 0.0:
        return a
    k = _gauss_column(float(sigma))
    r = len(k) // 2
    a2 = a.reshape(len(a), -1).astype(np.float32)
    if r <= len(a):
        padded = np.concatenate([a2[len(a) - r:], a2, a2[:r]])
    else:
        reps = -(-r // len(a))
        padded = np.concatenate([a2] * (2 * reps + 1))[len(a) * reps - r:len(a) * (reps + 1) + r]
    out = cv2.filter2D(padded, -1, k, borderType=cv2.BORDER_CONSTANT)[r:r + len(a)]
    return out.reshape(a.shape)


class _Edges(NamedTuple):
    offset: np.ndarray  # (n,) edge position along each normal, pixels
    contrast_db: np.ndarray  # (n,) tissue plateau − level outside the edge, dB


def _edges(image_f: np.ndarray, P: np.ndarray, normals: np.ndarray, params: SegmentParams,
           db_per_gray: float) -> _Edges:
    """Edge offsets along the normals of the ccw contour P (n, 2), pixel coordinates.

    The tissue plateau is read 2.5 … 6 px inside a first edge estimate, so that the result does not
    depend on where the initial contour lies within the profile."""
    n = len(P)
    step = 0.5
    d = np.arange(-params.profile_px - _PLATEAU_PX[1], params.profile_px + 0.5 * step, step, dtype=np.float32)
    maps = P[:, None, :].astype(np.float32) + d[None, :, None] * normals[:, None, :].astype(np.float32)
    prof = cv2.remap(image_f, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    sigma_pts = params.tangential_px / params.spacing_px
    prof = _circular_smooth(prof * np.float32(db_per_gray), sigma_pts)
    rows = np.arange(n)
    edge = np.zeros(n, np.float32)  # first estimate: the initial contour
    for _ in range(2):
        near = (d[None, :] >= edge[:, None] - _PLATEAU_PX[1]) & (d[None, :] <= edge[:, None] - _PLATEAU_PX[0])
        plateau = _circular_smooth((prof * near).sum(axis=1) / np.maximum(near.sum(axis=1), 1), 3.0 * sigma_pts)
        level = plateau - np.float32(params.edge_drop_db)
        # The outermost sample above the level, then the linear crossing just outside it.
        m = len(d)
        j = np.minimum(m - 1 - np.argmax((prof >= level[:, None])[:, ::-1], axis=1), m - 2)
        a, b = prof[rows, j], prof[rows, j + 1]
        offset = d[j] + np.clip((a - level) / np.maximum(a - b, 1e-6), 0.0, 1.0) * step
        # A strong echo is centred on the surface: there its peak (parabolic fit) is the edge.
        win = np.abs(d[None, :] - offset[:, None]) <= 3.0
        k = np.clip(np.argmax(np.where(win, prof, -np.inf), axis=1), 1, m - 2)
        y0, y1, y2 = prof[rows, k - 1], prof[rows, k], prof[rows, k + 1]
        den = y0 - 2.0 * y1 + y2
        dk = np.clip(0.5 * (y0 - y2) / np.where(den < -1e-6, den, -1e-6), -0.5, 0.5)
        offset = np.where(y1 - plateau > params.echo_db, d[k] + dk * step, offset)
        edge = _circular_smooth(_median5(offset), sigma_pts)
    outside = d[None, :] >= edge[:, None] + 3.0
    background = _circular_smooth((prof * outside).sum(axis=1) / np.maximum(outside.sum(axis=1), 1),
                                  3.0 * sigma_pts)
    return _Edges(offset, plateau - background)


def _normals(P: np.ndarray) -> np.ndarray:
    """Unit outward normals (n, 2) of the ccw closed polyline P (n, 2), from central differences."""
    Q = np.concatenate([P[-1:], P, P[:1]])
    t = Q[2:] - Q[:-2]
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-9)[:, None]
    return np.stack([t[:, 1], -t[:, 0]], axis=1)


def _median5(a: np.ndarray) -> np.ndarray:
    """Running median of 5 along a closed sequence (n,)."""
    n = len(a)
    p = np.concatenate([a[-2:], a, a[:2]])
    return np.sort(np.stack([p[0:n], p[1:n + 1], p[2:n + 2], p[3:n + 3], p[4:n + 4]], axis=1), axis=1)[:, 2]


def extract_contour(image: np.ndarray, bmode: BmodeParams, params: SegmentParams = SegmentParams(),
                    seed_xy: np.ndarray | None = None) -> np.ndarray:
    """The organ contour (N, 2) in metres in {s}, counter-clockwise, from a B-mode image.

    Args:
        image: (H, W) uint8 B-mode image with the pixel convention of `usvs.imaging.bmode`.
        bmode: the imaging parameters (pixel size, dynamic range).
        params: extraction parameters.
        seed_xy: (2,) a point in {s} (metres) inside the organ, e.g. the previous centroid; None
            picks the largest region nearest the image centre.

    Raises:
        SegmentationLost: no organ region, or one too small or without contrast.
    """
    image = np.asarray(image)
    if image.shape != bmode.shape or image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 of shape {bmode.shape}, got {image.dtype} {image.shape}")
    seed_uv = None if seed_xy is None else probe_to_pixel(np.asarray(seed_xy, float), bmode)
    db_per_gray = bmode.dynamic_range_db / 255.0
    P = _resample_closed(_region(image, params, seed_uv, db_per_gray), params.spacing_px)
    P = _circular_smooth(P, _COARSE_SMOOTHING_PX / params.spacing_px).astype(float)  # pixel staircase
    image_f = image.astype(np.float32)
    for it in range(params.iterations):
        nrm = _normals(P)
        edges = _edges(image_f, P, nrm, params, db_per_gray)
        if it == 0:
            low = float(np.mean(edges.contrast_db < params.min_contrast_db))
            if low > params.max_low_contrast:
                raise SegmentationLost(
                    f"the organ boundary is not visible over {100 * low:.0f}% of the contour (contrast "
                    f"below min_contrast_db={params.min_contrast_db}; max_low_contrast={params.max_low_contrast})")
        offset = _circular_smooth(_median5(edges.offset), params.regularization_px / params.spacing_px)
        P = _resample_closed(P + offset[:, None] * nrm, params.spacing_px)
        if np.sort(np.abs(offset))[int(0.9 * (len(offset) - 1))] < 0.5 * params.profile_px:
            break  # the edge was well inside the profiles: another round would only add noise
    area = signed_area(P)
    if area < params.min_area_px:
        raise SegmentationLost(f"the organ contour encloses {max(area, 0.0):.0f} px, fewer than "
                               f"min_area_px={params.min_area_px}")
    H, W = bmode.shape  # an organ cut by the image border: keep the visible part
    P = np.clip(P, -0.5, [W - 0.5, H - 0.5])
    return pixel_to_probe(P, bmode)


class ContourTracker:
    """Contour extraction over an image sequence, with frame-to-frame failure detection.

    Keeps the previous contour: its centroid seeds the region choice, and a centroid jump larger
    than `max_centroid_jump_px` or a relative area change larger than `max_area_change` raises
    `SegmentationLost` (the previous contour is then kept; call `reset` to start afresh).
    """

    def __init__(self, bmode: BmodeParams, params: SegmentParams = SegmentParams()) -> None:
        self.bmode = bmode
        self.params = params
        self.previous: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous contour (the next image is treated as a first frame)."""
        self.previous = None

    def extract(self, image: np.ndarray) -> np.ndarray:
        """The contour (N, 2) in metres in {s}, counter-clockwise, of the organ in `image`."""
        seed = None if self.previous is None else centroid(self.previous)
        contour = extract_contour(image, self.bmode, self.params, seed)
        if self.previous is not None:
            p = self.bmode.pixel_size_m
            jump = float(np.hypot(*(centroid(contour) - seed))) / p
            if jump > self.params.max_centroid_jump_px:
                raise SegmentationLost(f"contour centroid jumped {jump:.1f} px between frames "
                                       f"(max_centroid_jump_px={self.params.max_centroid_jump_px})")
            a0, a1 = signed_area(self.previous), signed_area(contour)
            change = abs(a1 - a0) / a0
            if change > self.params.max_area_change:
                raise SegmentationLost(f"contour area changed by {100 * change:.0f}% between frames "
                                       f"(max_area_change={self.params.max_area_change})")
        self.previous = contour
        return contour
