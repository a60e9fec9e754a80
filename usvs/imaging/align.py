"""A prior contour moved as a whole onto the organ in a B-mode image: the global stage of the snake when it
starts from a contour of another image (the desired image's, an operator's outline of the first image).

Near the pose where the prior was drawn, the section of a smooth organ changes about affinely (exactly, for an
ellipsoid), while the image around it may hold texture as bright as the organ next to it: a region grown from
the image alone leaks into such texture, a contour whose shape is held cannot. `align_contour` looks for the
affine map x' = c + (I + B)(x − c) + t of the prior (c its centroid; t, B: 6 parameters) that maximises the
region contrast across it: the mean of the locally averaged log image in a band inside the contour minus that
in a band outside it (the Chan–Vese two-region model restricted to the bands, with the speckle averaged out by
a blur: the mean log level of fully developed speckle is the log of the mean intensity less a constant). First
a grid of translations and scales (one `cv2.remap` for all of them), then Nelder–Mead over the six
parameters from its best few, with a wide band, then a narrow one. Works at half resolution (`cv2.pyrDown`).
The local active contour (`usvs.imaging.segment`) then moves each point to the edge.

The contrast at the optimum is returned with the contour: a prior that finds no organ (contrast under the
segmentation's `min_contrast_db`) is refused by the caller.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
from scipy.optimize import minimize

#: σ (half-resolution pixels) of the blur that averages the speckle before the bands are read.
_BLUR_PX = 1.5
#: Spacing of the prior's points (half-resolution pixels).
_SPACING_PX = 2.0
#: Gap (half-resolution pixels) left on each side of the contour before the bands (the boundary echo).
_GAP_PX = 1.0
#: Band widths (half-resolution pixels) of the stages: the translation grid and the first affine search, then
#: the final one.
_WIDE_PX = 6.0
_NARROW_PX = 3.0
#: The translation grid: ±_SEARCH_PX (half-resolution pixels) in steps of _GRID_STEP_PX.
_SEARCH_PX = 16.0
_GRID_STEP_PX = 2.0
#: The scales of the grid (about the prior's centroid): a section near the pose may be much smaller or larger.
_GRID_SCALES = (0.7, 0.8, 0.9, 1.0, 1.1, 1.2)
#: Starts of the wide-band search (the best of the grid, then the next best distinct ones), and how far apart
#: (in some parameter, half-resolution pixels) they must be.
_STARTS = 3
_DISTINCT_PX = 4.0
#: Largest Nelder–Mead evaluations per stage.
_MAX_EVALUATIONS = 150


class Alignment(NamedTuple):
    """contour (n, 2) full-resolution pixels (u, v), counter-clockwise; contrast_db: inside − outside band
    mean at the optimum, dB; shift_px: the centroid's motion, full-resolution pixels."""

    contour: np.ndarray
    contrast_db: float
    shift_px: float


def _outward_normals(Q: np.ndarray) -> np.ndarray:
    """Unit outward normals (..., n, 2) of the ccw closed polylines Q (..., n, 2) (central differences)."""
    t = np.roll(Q, -1, axis=-2) - np.roll(Q, 1, axis=-2)
    t /= np.maximum(np.hypot(t[..., 0], t[..., 1]), 1e-9)[..., None]
    return np.stack([t[..., 1], -t[..., 0]], axis=-1)


def _band_offsets(width: float) -> np.ndarray:
    """Offsets (2k,) along the normal: k inside (negative), then k outside, 1 px apart."""
    k = max(1, int(round(width)))
    out = _GAP_PX + 0.5 + np.arange(k, dtype=np.float32)
    return np.concatenate([-out, out])


def _contrast(blur: np.ndarray, Q: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Inside − outside band mean (...,) dB of the contours Q (..., n, 2) in the blurred image."""
    N = _outward_normals(Q)
    maps = (Q[..., None, :] + offsets[:, None] * N[..., None, :]).astype(np.float32)  # (..., n, 2k, 2)
    flat = maps.reshape(-1, Q.shape[-2] * len(offsets), 2)  # one row per contour (rows and columns < 2¹⁵)
    values = cv2.remap(blur, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    values = values.reshape(*Q.shape[:-1], len(offsets))
    k = len(offsets) // 2
    return values[..., :k].mean(axis=(-1, -2)) - values[..., k:].mean(axis=(-1, -2))


def _affine(Q: np.ndarray, centre: np.ndarray, radius: float, theta: np.ndarray) -> np.ndarray:
    """c + (I + B)(Q − c) + t for θ = (t_u, t_v, B scaled by the radius: a unit moves the contour ~1 px)."""
    B = np.eye(2) + np.asarray(theta[2:], float).reshape(2, 2) / radius
    return centre + (Q - centre) @ B.T + np.asarray(theta[:2], float)


def _grid_starts(blur: np.ndarray, Q: np.ndarray, centre: np.ndarray, radius: float) -> list[np.ndarray]:
    """θ (6,) of the _STARTS contours of the grid of translations × scales (about the centroid) of largest
    wide-band contrast, each more than _DISTINCT_PX from the others in some parameter."""
    steps = np.arange(-_SEARCH_PX, _SEARCH_PX + 1e-9, _GRID_STEP_PX)
    shifts = np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1).reshape(-1, 2)
    scales = np.asarray(_GRID_SCALES)
    scaled = centre + scales[:, None, None] * (Q - centre)[None]  # (S, n, 2)
    contours = scaled[:, None] + shifts[None, :, None, :]  # (S, T, n, 2)
    scores = _contrast(blur, contours, _band_offsets(_WIDE_PX))
    starts = []
    for flat in np.argsort(scores, axis=None)[::-1]:  # the best, then the next ones far enough from those kept
        i, j = np.unravel_index(int(flat), scores.shape)
        b = (scales[i] - 1.0) * radius
        theta = np.array([shifts[j, 0], shifts[j, 1], b, 0.0, 0.0, b])
        if all(np.abs(theta - t).max() > _DISTINCT_PX for t in starts):
            starts.append(theta)
        if len(starts) == _STARTS:
            break
    return starts


def _search(blur: np.ndarray, Q: np.ndarray, centre: np.ndarray, radius: float, start: np.ndarray,
            width: float):
    """Nelder–Mead from θ = start (6,) (steps of 2 px) on minus the band contrast of band width `width`
    (scipy's OptimizeResult: x, fun)."""
    offsets = _band_offsets(width)

    def cost(theta):
        return -float(_contrast(blur, _affine(Q, centre, radius, theta), offsets))

    simplex = start + np.vstack([np.zeros(6), 2.0 * np.eye(6)])
    return minimize(cost, start, method="Nelder-Mead", options={
        "initial_simplex": simplex, "xatol": 0.05, "fatol": 1e-3, "maxfev": _MAX_EVALUATIONS})


def _resampled(P: np.ndarray, spacing: float) -> np.ndarray:
    """Points every `spacing` of arc length (at least 16) along the closed polyline P (n, 2)."""
    Q = np.vstack([P, P[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(Q, axis=0).T))])
    t = np.arange(max(16, int(round(s[-1] / spacing)))) * (s[-1] / max(16, int(round(s[-1] / spacing))))
    return np.stack([np.interp(t, s, Q[:, 0]), np.interp(t, s, Q[:, 1])], axis=1)


def align_contour(image_db: np.ndarray, prior_uv: np.ndarray) -> Alignment:
    """The prior contour prior_uv (n, 2) (full-resolution pixels (u, v), ccw) moved by the affine map that
    maximises the band contrast in the dB image image_db (H, W) float32 (module docstring)."""
    small = cv2.GaussianBlur(cv2.pyrDown(np.asarray(image_db, np.float32)), (0, 0), _BLUR_PX)
    Q = 0.5 * (np.asarray(prior_uv, float) - 0.5)  # full-resolution pixel centres → half resolution
    Q = _resampled(Q, _SPACING_PX)
    centre = Q.mean(axis=0)
    radius = max(float(np.sqrt(np.mean(np.sum((Q - centre) ** 2, axis=1)))), 1.0)
    found = [_search(small, Q, centre, radius, _search(small, Q, centre, radius, start, _WIDE_PX).x, _NARROW_PX)
             for start in _grid_starts(small, Q, centre, radius)]
    theta = min(found, key=lambda r: r.fun).x
    best = _affine(Q, centre, radius, theta)
    contrast = float(_contrast(small, best, _band_offsets(_NARROW_PX)))
    full = 2.0 * _affine(0.5 * (np.asarray(prior_uv, float) - 0.5), centre, radius, theta) + 0.5
    return Alignment(full, contrast, float(2.0 * np.hypot(*theta[:2])))
