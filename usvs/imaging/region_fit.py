"""The refinement of a prior contour moved onto the organ, held to the prior's shape: the snake's step when it
starts from a contour of another image (`usvs.imaging.segment.segment` with ``align``) in tissue, where the
boundary may be a few dB and the medium's texture as bright as the organ next to it.

A snake left free creeps into bright texture of the medium (a patch next to the organ looks like organ to a
local edge model): its fixed point is not the boundary. Here the contour is the prior mapped by an affine map
plus a deformation along its normals that costs κ·(offset from the mapped prior)² px² (a shape prior invariant
to a group of transformations, as in the level-set shape priors reviewed by Cremers, Rousson & Deriche, IJCV 2007)
on a localised region model (Lankton & Tannenbaum's localised region competition, IEEE TIP 2008, in 1D along the
normals):

    E(t, A) = Σ_i cost_i(t_i) + stiffness·Σ_i (t_i − t_{i−1})² + κ·Σ_i (t_i − a_i(A))²

t_i the boundary offset along the normal at contour point i, cost_i the edge fit of the profile across it over its
noise level (`usvs.imaging.profiles.edge_sse`: the expected log level of two speckle regions of local mean levels
c_in, c_out blurred by the PSF; with fully developed speckle, the mean log level is that of the mean intensity less
a constant; in tissue with the specular echo of walls oblique to the beam), a_i(A) the normal offset of the
affine-mapped prior. Minimised alternately: over t by dynamic programming (`smooth_path`: the optimal smooth closed
path), over A by weighted least squares of the point-to-plane residuals (weights: the curvature of each point's
cost at its optimum, its Fisher information: a stretch without contrast, where the medium is as bright as the
organ, neither moves the contour nor the map; from an operator's outline, alike: measured better there). Where the
data is clear, the contour follows it; where it is not, it keeps the prior's shape. The region statistics are read
close along the contour (smoothed over about the speckle texture's scale, not beyond: a bright patch of the medium
then shows as a stretch without contrast, not as organ), again about each round's boundary; rounds re-read the
profiles about the moved contour until the median move is under `usvs.imaging.profiles.CONVERGED_PX` (the free
snake's criterion).

A prior drawn by an operator (a rough outline of a dozen clicks, a few pixels off on some sides) holds its
shape loosely (κ = `SegmentParams.outline_prior`, a wider search `outline_reach_px`, more rounds); a contour
extracted from another image (the desired image's) firmly (κ = `SegmentParams.shape_prior`). The caller says
which (`usvs.imaging.segment.segment`'s prior_is_outline).
"""

from __future__ import annotations

import numpy as np

from usvs.imaging.bmode import BmodeParams
from usvs.imaging.profiles import (
    BAND_GAP_PX,
    BAND_WIDTH_PX,
    BORDER_PX,
    CONVERGED_PX,
    ECHO_SMOOTHING_PX,
    PROFILE_STEP_PX,
    band_means,
    blurred_step,
    boundary_echo,
    circular_smooth,
    contour_normals,
    echo_peaks,
    edge_sse,
    median5,
    profile_offsets,
    psf_sigma_px,
    read_profiles,
    remove_loops,
    resample_closed,
    smooth_path,
    smoothing_scale,
    subsample_offsets,
)
from usvs.imaging.segment import SegmentParams

#: The region statistics are smoothed along the contour over this many times the tangential σ (σ of about 8–24 px
#: of arc: under the soft-tissue texture's 6 mm scale; the free snake's 8× averages a bright patch of the medium
#: away, and the patch then looks like organ).
_LOCAL_SMOOTHING = 2.0
#: Rounds of (profiles, statistics, costs) about the moved contour, and alternations of the path and the map in
#: each; a rough outline needs more rounds to reach the boundary.
_ROUNDS = 4
_OUTLINE_ROUNDS = 8
_ALTERNATIONS = 2


def affine_to(prior: np.ndarray, target: np.ndarray, normals: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The prior's points (n, 2) mapped by the affine map x ↦ c + M(x − c) + t (c the prior's mean point) that
    minimises Σ w_i ((A(prior_i) − target_i)·n_i)² (point-to-plane, normals (n, 2), weights (n,) ≥ 0): (n, 2)."""
    c = prior.mean(axis=0)
    r = prior - c
    n = normals
    G = np.stack([n[:, 0], n[:, 1], n[:, 0] * r[:, 0], n[:, 0] * r[:, 1], n[:, 1] * r[:, 0], n[:, 1] * r[:, 1]],
                 axis=1)
    rhs = np.sum((target - c) * n, axis=1)
    root = np.sqrt(weights)
    x, *_ = np.linalg.lstsq(G * root[:, None], rhs * root, rcond=None)
    return c + r @ np.array([[x[2], x[3]], [x[4], x[5]]]).T + x[:2]


def _information(cost: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each point's cost curvature (n,) at its chosen candidate path (n,) (cost (n, J)), at least 1e-3."""
    k = np.clip(path, 1, cost.shape[1] - 2)
    rows = np.arange(len(k))
    return np.maximum(cost[rows, k - 1] - 2.0 * cost[rows, k] + cost[rows, k + 1], 1e-3)


class _Round:
    """One round's profiles about the contour X (n, 2) pixels and their edge costs (module docstring)."""

    def __init__(self, image_db: np.ndarray, X: np.ndarray, params: SegmentParams, bmode: BmodeParams,
                 reach: float, scale: float | None) -> None:
        self.d = profile_offsets(reach)
        self.N = contour_normals(X)
        first = scale is None
        self.sigma_pts = (1.0 if first else scale) * params.tangential_px / params.spacing_px
        self.prof = circular_smooth(read_profiles(image_db, X, self.N, self.d), self.sigma_pts)
        self.c_in, c_out = self.band_means(np.zeros(len(X), np.float32))
        self.scale = smoothing_scale(float(np.median(self.c_in - c_out))) if first else scale
        sigma = psf_sigma_px(X, self.N, bmode)
        blur, echo = blurred_step(sigma, PROFILE_STEP_PX), boundary_echo(sigma, PROFILE_STEP_PX, self.N)
        sse, noise, self.candidates = edge_sse(np.ascontiguousarray(self.prof.T), self.d, self.c_in, c_out, blur,
                                                reach, echo, ECHO_SMOOTHING_PX / params.spacing_px)
        self.cost = sse / noise  # (n, J), noise-normalised
        self.step = float(self.candidates[1] - self.candidates[0])  # the grid's step as sampled, pixels

    def band_means(self, edge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local inside and outside mean levels (n,) dB about the offsets edge (n,)."""
        return band_means(self.prof, self.d, edge, BAND_GAP_PX, BAND_WIDTH_PX, _LOCAL_SMOOTHING * self.sigma_pts)


def _fit_round(one: _Round, X: np.ndarray, prior: np.ndarray, anchored: np.ndarray, kappa: float,
               params: SegmentParams, weighted: bool) -> tuple[np.ndarray, np.ndarray]:
    """The alternating minimisation of E over the offsets and the map in one round: (offsets (n,) pixels along
    one.N from X (n, 2), the mapped prior (n, 2) anchoring them). weighted: the map's least squares weighs the
    points by their information (`_information`), else alike."""
    for _ in range(_ALTERNATIONS):
        anchor = np.sum((anchored - X) * one.N, axis=1).astype(np.float32)
        total = one.cost + np.float32(kappa) * np.square(one.candidates[None, :] - anchor[:, None])
        path = smooth_path(total, params.stiffness)
        offset = echo_peaks(one.prof, one.d, subsample_offsets(total, one.candidates, path, one.step), one.c_in,
                             params.echo_db)
        weights = (circular_smooth(_information(one.cost, path), one.sigma_pts).astype(float) if weighted
                   else np.ones(len(X)))
        anchored = affine_to(prior, X + offset[:, None] * one.N, one.N, weights)
    return offset, anchored


def anchored_fit(image_db: np.ndarray, P: np.ndarray, params: SegmentParams, bmode: BmodeParams,
                 outline: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The contour of the organ near the prior P (n, 2) pixels (u, v), ccw, about evenly spaced: a prior contour
    already moved onto the organ as a whole (`usvs.imaging.align`), refined under the shape prior (module
    docstring; outline: P comes from an operator's rough outline, a loose prior). image_db: (H, W) float32 dB.

    Returns (contour (N, 2) pixels, ccw, every spacing_px, inside the image; the last round's contrast c_in − c_out
    (dB) at the points off the image border, for `usvs.imaging.contour_quality.assess`)."""
    kappa = params.outline_prior if outline else params.shape_prior
    reach = params.outline_reach_px if outline else params.track_px
    far = np.array(image_db.shape[::-1], float) - 0.5
    prior = np.asarray(P, float)
    X, anchored, scale = prior.copy(), prior.copy(), None
    for _ in range(_OUTLINE_ROUNDS if outline else _ROUNDS):
        one = _Round(image_db, X, params, bmode, reach, scale)
        scale = one.scale
        offset, anchored = _fit_round(one, X, prior, anchored, kappa, params, weighted=not outline)
        move = circular_smooth(median5(offset), scale * params.regularization_px / params.spacing_px)
        X = np.clip(X + move[:, None] * one.N, -0.5, far)
        if np.median(np.abs(move)) < CONVERGED_PX:
            break
    c_in, c_out = one.band_means(offset.astype(np.float32))
    inside = np.all((X > -0.5 + BORDER_PX) & (X < far - BORDER_PX), axis=1)
    return resample_closed(remove_loops(X), params.spacing_px), (c_in - c_out)[inside]
