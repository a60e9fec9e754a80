"""A prior contour moved as a whole onto the organ in a B-mode image: the global stage of the snake when it
starts from a contour of another image (the desired image's, an operator's outline of the first image).

Near the pose where the prior was drawn, the section of a smooth organ changes about affinely (exactly, for an
ellipsoid), while the image around it may hold texture as bright as the organ next to it: a region grown from
the image alone leaks into such texture, a contour whose shape is held cannot. `align_contour` looks for the
affine map x' = c + (I + B)(x − c) + t of the prior (c its centroid; t, B: 6 parameters) that maximises the
region contrast across it: the mean of the locally averaged log image in a band inside the contour minus that
in a band outside it (the Chan–Vese two-region model restricted to the bands, with the speckle averaged out by
a blur: the mean log level of fully developed speckle is the log of the mean intensity less a constant). First
a grid of translations, scales and small turns (one `cv2.remap` for all of them; without the turns, a kidney
cut 21 px and a few degrees off its desired pose was moved 16 px off, onto texture), then Nelder–Mead over the six
parameters from its best few, with a wide band, then a narrow one. Works at half resolution (`cv2.pyrDown`).
The local active contour (`usvs.imaging.segment`) then moves each point to the edge.

The band contrast at the optimum is returned with the contour: a prior that finds no organ (contrast under
the segmentation's `min_contrast_db`) is refused by the caller (`usvs.imaging.segment`). The boundary echo of
the organ's wall also counts (the score adds its level on the contour over the bands' mean): the bands alone
pull the contour out until the echo lies in the inner band.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from scipy.optimize import minimize

#: σ (half-resolution pixels) of the blur that averages the speckle before the bands are read.
_BLUR_PX = 1.5
#: The boundary echo (a specular wall marks the surface where the beam meets it square): read within half a
#: pixel of the contour in the half-resolution image blurred by σ = _RIDGE_BLUR_PX, weighted _RIDGE_WEIGHT
#: against the band contrast (without it, the bands pull the contour out until the echo lies in the inner band).
_RIDGE_BLUR_PX = 0.7
_RIDGE_WEIGHT = 1.0
_ON_CONTOUR = np.array([-0.5, 0.0, 0.5], np.float32)
#: Spacing of the prior's points used (half-resolution pixels, about).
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
#: The turns of the grid (rad, about the centroid): a cut a few degrees off turns a large section visibly.
_GRID_TURNS_RAD = (-0.06, 0.0, 0.06)
#: The grid scores every this many points of the prior (a long contour: the grid is the alignment's cost).
_GRID_POINT_STEP = 2
#: Starts of the wide-band search (the best of the grid, then the next best distinct ones), and how far apart
#: (in some parameter, half-resolution pixels) they must be.
_STARTS = 3
_DISTINCT_PX = 4.0
#: The motion prior: a motion of _SEARCH_PX (in θ's units, half-resolution pixels) costs this many dB of score.
_MOTION_DB = 1.0
#: Largest Nelder–Mead evaluations per stage.
_MAX_EVALUATIONS = 150


class Alignment(NamedTuple):
    """contour (n, 2) full-resolution pixels (u, v), counter-clockwise (the prior's points, moved);
    contrast_db: inside − outside (narrow) band mean at the optimum, dB; shift_px: the translation, full-resolution
    pixels; theta (6,): the map's parameters (`align_contour`'s ``start`` for the next image of a sequence)."""

    contour: np.ndarray
    contrast_db: float
    shift_px: float
    theta: np.ndarray


def _outward_normals(Q: np.ndarray) -> np.ndarray:
    """Unit outward normals (..., n, 2) of the ccw closed polylines Q (..., n, 2) (central differences)."""
    n = Q.shape[-2]
    t = np.take(Q, _successors(n), axis=-2) - np.take(Q, _predecessors(n), axis=-2)  # np.roll's values, faster
    t /= np.maximum(np.hypot(t[..., 0], t[..., 1]), 1e-9)[..., None]
    return np.stack([t[..., 1], -t[..., 0]], axis=-1)


@lru_cache(maxsize=64)
def _successors(n: int) -> np.ndarray:
    """(n,) k + 1 mod n (read-only)."""
    out = np.roll(np.arange(n), -1)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=64)
def _predecessors(n: int) -> np.ndarray:
    """(n,) k − 1 mod n (read-only)."""
    out = np.roll(np.arange(n), 1)
    out.flags.writeable = False
    return out


def _band_offsets(width: float) -> np.ndarray:
    """Offsets (2k,) along the normal: k inside (negative), then k outside, 1 px apart."""
    k = max(1, int(round(width)))
    out = _GAP_PX + 0.5 + np.arange(k, dtype=np.float32)
    return np.concatenate([-out, out])


def _sample(image: np.ndarray, Q: np.ndarray, N: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The image (bilinear) at offsets (k,) along the unit normals N (..., n, 2) of the contours Q (..., n, 2):
    (..., n, k)."""
    maps = (Q[..., None, :] + offsets[:, None] * N[..., None, :]).astype(np.float32)  # (..., n, k, 2)
    flat = maps.reshape(-1, Q.shape[-2] * len(offsets), 2)  # one row per contour (rows and columns < 2¹⁵)
    values = cv2.remap(image, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return values.reshape(*Q.shape[:-1], len(offsets))


class _Problem(NamedTuple):
    """The images (blurred, sharp: half-resolution dB) and the prior Q (n, 2) half-resolution pixels, with its
    centroid (2,) and rms radius, pixels."""

    images: tuple[np.ndarray, np.ndarray]
    Q: np.ndarray
    centre: np.ndarray
    radius: float

    def affine(self, theta: np.ndarray) -> np.ndarray:
        """c + (I + B)(Q − c) + t for θ = (t_u, t_v, B × radius): a unit of each moves the contour ~1 px."""
        B = np.eye(2) + np.asarray(theta[2:], float).reshape(2, 2) / self.radius
        return self.centre + (self.Q - self.centre) @ B.T + np.asarray(theta[:2], float)


def _bands(blur: np.ndarray, Q: np.ndarray, N: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, ...]:
    """(inside, outside, on the contour): the mean (..., n) dB at each point of the contours Q (..., n, 2)
    (unit normals N) of the inside and the outside band, and the blurred image on the contour."""
    values = _sample(blur, Q, N, np.append(offsets, np.float32(0.0)))
    k = len(offsets) // 2
    return values[..., :k].mean(axis=-1), values[..., k:2 * k].mean(axis=-1), values[..., -1]


def _score(images: tuple[np.ndarray, np.ndarray], Q: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The alignment score (...,) dB of the contours Q (..., n, 2): inside − outside band mean in the blurred
    image, plus _RIDGE_WEIGHT × the boundary echo (how far the sharp image's largest value within half a pixel
    of each point rises above both the blurred image there and the inside band, when it does: a thin line
    brighter than the organ; a contour just inside the organ gains nothing from it). images: (blurred, sharp)
    half-resolution dB images."""
    N = _outward_normals(Q)
    inside, outside, on = _bands(images[0], Q, N, offsets)
    sharp = _sample(images[1], Q, N, _ON_CONTOUR).max(axis=-1)
    echo = np.maximum(sharp - np.maximum(on, inside), 0.0)
    return (inside - outside + _RIDGE_WEIGHT * echo).mean(axis=-1)


def _motion_penalty(theta: np.ndarray) -> np.ndarray:
    """_MOTION_DB × (|θ| / _SEARCH_PX)² (...,) for θ (..., 6): a prior on the motion since the prior contour, so
    that another region as bright far off does not win by a fraction of a dB."""
    return _MOTION_DB * np.sum(np.square(theta), axis=-1) / _SEARCH_PX**2


def _grid_starts(problem: _Problem) -> list[np.ndarray]:
    """θ (6,) of the _STARTS contours of the grid of translations × scales × turns (about the centroid) of largest
    wide-band score, each more than _DISTINCT_PX from the others in some parameter."""
    steps = np.arange(-_SEARCH_PX, _SEARCH_PX + 1e-9, _GRID_STEP_PX)
    shifts = np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1).reshape(-1, 2)
    turns = np.asarray(_GRID_TURNS_RAD)
    scale, turn = (a.ravel() for a in np.meshgrid(np.asarray(_GRID_SCALES), turns, indexing="ij"))
    c, s = np.cos(turn), np.sin(turn)
    maps = scale[:, None, None] * np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], axis=1)  # (S, 2, 2)
    Q = problem.Q[::_GRID_POINT_STEP] if len(problem.Q) > 32 * _GRID_POINT_STEP else problem.Q
    mapped = problem.centre + np.einsum("sij,nj->sni", maps, Q - problem.centre)  # (S, n, 2)
    scores = _score(problem.images, mapped[:, None] + shifts[None, :, None, :], _band_offsets(_WIDE_PX))
    b = ((maps - np.eye(2)) * problem.radius).reshape(-1, 4)  # (S, 4)
    thetas = np.concatenate([np.broadcast_to(shifts, (len(b), *shifts.shape)),
                             np.repeat(b[:, None, :], len(shifts), 1)], axis=-1)  # (S, T, 6)
    scores = scores - _motion_penalty(thetas)
    starts: list[np.ndarray] = []
    for flat in np.argsort(scores, axis=None)[::-1]:  # the best, then the next ones far enough from those kept
        theta = thetas[np.unravel_index(int(flat), scores.shape)]
        if all(np.abs(theta - t).max() > _DISTINCT_PX for t in starts):
            starts.append(theta.copy())
        if len(starts) == _STARTS:
            break
    return starts


def _search(problem: _Problem, start: np.ndarray, width: float):
    """Nelder–Mead from θ = start (6,) (initial steps of 2 px) on minus the score with bands `width` wide
    (scipy's OptimizeResult: x, fun)."""
    offsets = _band_offsets(width)

    def cost(theta):
        return float(_motion_penalty(theta)) - float(_score(problem.images, problem.affine(theta), offsets))

    simplex = start + np.vstack([np.zeros(6), 2.0 * np.eye(6)])
    return minimize(cost, start, method="Nelder-Mead", options={
        "initial_simplex": simplex, "xatol": 0.1, "fatol": 2e-3, "maxfev": _MAX_EVALUATIONS})


def align_contour(image_db: np.ndarray, prior_uv: np.ndarray, start: np.ndarray | None = None) -> Alignment:
    """The prior contour prior_uv (n, 2) (full-resolution pixels (u, v), ccw, points about evenly spaced: the
    caller resamples) moved by the affine map that maximises the score in the dB image image_db (H, W)
    (module docstring). start: θ (6,) of this prior's alignment in the previous image of a sequence (the organ
    moved little since): only the narrow-band search from it, without the grid (about 10× faster)."""
    half = cv2.pyrDown(np.asarray(image_db, np.float32))
    images = (cv2.GaussianBlur(half, (0, 0), _BLUR_PX), cv2.GaussianBlur(half, (0, 0), _RIDGE_BLUR_PX))
    prior = 0.5 * np.asarray(prior_uv, float)  # full → half resolution (pyrDown: pixel i is centred on 2i)
    spacing = float(np.mean(np.hypot(*np.diff(prior, axis=0).T)))
    Q = prior[::max(1, int(round(_SPACING_PX / max(spacing, 1e-9))))]
    centre = Q.mean(axis=0)
    problem = _Problem(images, Q, centre, max(float(np.sqrt(np.mean(np.sum((Q - centre) ** 2, axis=1)))), 1.0))
    if start is None:
        start = min((_search(problem, s, _WIDE_PX) for s in _grid_starts(problem)), key=lambda r: r.fun).x
    theta = _search(problem, np.asarray(start, float), _NARROW_PX).x
    best = problem.affine(theta)
    inside, outside, _ = _bands(images[0], best, _outward_normals(best), _band_offsets(_NARROW_PX))
    moved = 2.0 * problem._replace(Q=prior).affine(theta)
    return Alignment(moved, float(np.mean(inside - outside)), float(2.0 * np.hypot(*theta[:2])), theta)
