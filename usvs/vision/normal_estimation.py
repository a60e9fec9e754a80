"""Model-free online estimation of the organ's surface normals along the section contour.

The boundary form of the interaction matrix (docs/design.md, `usvs.vision.interaction.boundary_interaction`) needs,
on each contour segment, only the slope factor k = nz / sqrt(nx² + ny²) of the unit outward surface
normal n = (nx, ny, nz) in {s}: the in-plane direction of n is the contour's outward normal ν, so
ρ = 1/sqrt(1 + k²) and n = (ρ·ν, k·ρ). This module learns k from successive contours and the probe's
measured motion: no shape model, no organ pose, only the relative motion of the probe between images.

Measurement: one linear equation in k per contour vertex and frame. Between two images dt apart the
probe body twist v (relative to the organ, in {s}) moves organ points as p' = T·p, T = exp(−v·dt)
(docs/design.md). An old contour vertex p = (x, y, 0) goes to p' = (q, h): q its rigidly moved image point,
h = (T·p)_z = −vpz·dt + O(dt²) its height above the new plane (vpz = vz + y·ωx − x·ωy, paper eq 10).
Sliding down the surface from p' to the new plane z = 0 along the moved in-plane normal ν' = R·ν moves
the point by τ = ∫₀^h k(z) dz, so the new contour crosses the line q + τ·ν' at τ = k·h (+ c·h²/2 with the
trend c = dk/dz below). τ is measured exactly: the line is intersected with the new polygon (a
vectorised ray–segment test on the 2w + 1 segments around the one matched by normalised arc length).
The rigid in-plane part of the motion is thus removed exactly; τ is the out-of-plane part, the
−k·vpz·dt of the contour's normal speed.

Estimator: k is a function on the contour, represented by its values at `n_bins` bin centres of a
contour parametrisation u ∈ [0, 1), linearly interpolated (hat functions). Per bin, the parameters
(k, c) of k(z) = k + c·z, z the height above the current plane, are the regularised least-squares
solution of the forgetting-weighted measurements (recursive least squares in information form):

    minimise  W·(k − k0)² + W·ℓ²·c² + Σ λ^age·w·(τ − k·h − c·h²/2)²,

w the measurement's hat weight in the bin, W the prior weight (m²), ℓ the `trend_length`. The data part is
kept as the normal equations I·(k, c) = g (I a 2×2 matrix, g a 2-vector per bin), updated each frame by:

1. prediction through the measured rotation: the normal of each bin turns with the probe, n' = R·n,
   so to first order k' = k + (1 + k²)·(θx·νy − θy·νx) (θ = −ω·dt, ν the bin's in-plane normal): the
   data estimate is shifted by that (g += I·(δk, 0)). Exact where the plane turns about a line of the
   contour (there h = 0 and the measurement says nothing, yet k changes);
2. prediction of the trend: the old plane is at z = h̄ (the bin's mean h) above the new one, so
   k_new = k_old − c·h̄ (I ← S⁻ᵀ·I·S⁻¹, g ← S⁻ᵀ·g, S = [[1, −h̄], [0, 1]]). The trend is what lets the
   memory be long while the plane sweeps the organ: k drifts as the section moves, c models the drift;
3. information-gated forgetting: I, g ← λ_b·(I, g) with λ_b = 1 − (1 − λ)·e_b/(e_b + W), e_b the new
   excitation Σ w·h² of the bin. A bin forgets only as fast as new information arrives: the estimate does
   not decay when the probe stops (as near convergence of the servo) and the information never winds up;
4. the new measurements: I += Σ w·φφᵀ, g += Σ w·φ·τ with φ = (h, h²/2).

k comes from the 2×2 solve with the prior added (each bin also borrows `neighbour_weight` × the
information of its two neighbours, so that bins the contour barely visits take their neighbours' value
rather than the prior). The confidence of a bin is 1 − (posterior variance of k)/(prior variance)
∈ [0, 1); its excitation I00 = Σ λ^age·w·h² (m²) is the forgetting-weighted Σ (vpz·dt)² it has seen.
The prior is fixed (not rotated): k0 = 0 (a surface perpendicular to the image plane) by default, a
constant or per-bin guess, or one seeded from any normals on a contour with `set_prior` (e.g. an
ellipsoid model's at the first frame).

Parametrisation (the bin coordinate u of a contour point). It must follow the organ, not the image,
when the probe moves in its plane: u is taken relative to a reference direction φ that turns with the
measured in-plane rotation of T at every update, so a rigid in-plane motion leaves every bin on the
same organ points. Two choices:

- "normal" (default): u = (ψ − φ)/2π, ψ the direction of the contour's outward normal. On a convex
  section ψ is monotone and k is a smooth function of it (the Gauss map of a convex surface), with bins
  concentrated where the contour turns fast, which is where k changes fast (the tips of an elongated
  section). Exact under in-plane motion, needs no anchor. Best for ellipsoids and eggs.
- "arclength": the normalised counter-clockwise arc length from the anchor where the ray from the area
  centroid in direction φ leaves the contour (its outermost crossing). Defined for any simple contour:
  use it for non-convex sections (the heart, user meshes), where ψ is not a coordinate.

Noise: contour noise σ puts a bias of about −κ·σ²/2 on every distance to a convex curve of curvature κ
(tangential noise moves points off the curve), i.e. about κσ²/(2·|vpz|·dt) on k. `smoothing` = s measures
on the circular moving average of 2s + 1 vertices of both contours, dividing that bias and the noise
variance by 2s + 1; the shrinkage of the average is the same on both contours and cancels in τ.

Noisy contours (B-mode: a snake's contour with ~0.3 mm jitter) need more (all opt-in, off by default):
the fixed prior weight W stands for 50 µm of noise, so one frame of motion makes every bin "confident"
whatever its noise, and the gated forgetting forgets at the full rate on measurements that are mostly
noise: at λ = 0.07 the probe moves a few µm a frame, τ = k·h is 1–2 % of the contour noise, and k wanders
by more than 1 (heart_bmode: median |k̂ − k| 1.6, L̂ 63 % from the exact L; `usvs.analysis.noisy_normals`).
`prior_sd` makes W follow the measured residual noise (W = σ̂_τ²/σ_k²: the confidence and the forgetting then
count information above the noise), `outlier_sigma` rejects measurements whose residual is far out of the
robust spread, `min_motion` learns from key contours far enough apart for h to stand out of the noise, and
`update(..., weight)` lets the segmentation's confidence scale what a pair of contours teaches.

Excitation: with no out-of-plane motion (h = 0 everywhere) nothing is learnt and k stays exactly at the
prior. vz alone excites every point equally (h = −vz·dt); ωx, ωy only away from their axes. With the
default prior k0 = 0 the out-of-plane columns of L̂ are zero, so a servo using it alone would never move
out of plane and never learn: seed the prior from a model (`set_prior`) or add the small vz dither of
`probing_twist` until the confidence is up.

Cost: ≈ 10² numpy calls per `update`, on arrays of the contour's size (at most `max_points` measurement
vertices): see `benchmarks/normal_estimation.py`.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import numpy as np

from usvs.geometry import twist_exp
from usvs.vision.interaction import MIN_INPLANE_NORMAL

#: Largest |k| the estimator returns: the clamp of `boundary_interaction` (|k| ≤ 1/MIN_INPLANE_NORMAL).
MAX_SLOPE = 1.0 / MIN_INPLANE_NORMAL

Parametrisation = Literal["normal", "arclength"]


class NormalEstimationError(ValueError):
    """Inputs the normal estimator cannot use (bad shapes, non-finite values, degenerate contours)."""


class NormalEstimate(NamedTuple):
    """Estimated surface normals on the segments of one contour (segment k: contour[k] → contour[k+1]).

    normals: (N, 3) unit outward surface normals in {s}: (ρ·ν, k·ρ), ν the segment's outward normal.
    k: (N,) slope factors nz / sqrt(nx² + ny²), dimensionless, |k| ≤ `MAX_SLOPE`.
    excitation: (N,) forgetting-weighted Σ w·h² seen near the segment (interpolated from the bins), m².
    confidence: (N,) 1 − (posterior variance of k) / (prior variance) ∈ [0, 1): 0 = the prior alone.
    """

    normals: np.ndarray
    k: np.ndarray
    excitation: np.ndarray
    confidence: np.ndarray


class _Contour(NamedTuple):
    """A contour prepared once per frame: a counter-clockwise working copy and its geometry, points
    as complex numbers x + iy (m in {s})."""

    source: np.ndarray  # (N, 2) copy of the caller's points, for the cache check
    P: np.ndarray  # (N, 2) counter-clockwise points, contiguous
    z: np.ndarray  # (N,) the same as complex numbers (a view of P)
    e: np.ndarray  # (N,) segment vectors z[i + 1] − z[i]
    length: np.ndarray  # (N,) segment lengths
    cum: np.ndarray  # (N,) arc length of each vertex from z[0]
    perimeter: float
    centroid: complex  # area centroid
    nu_vertex: np.ndarray  # (N,) unit outward normals at the vertices (chord z[i − span] → z[i + span])
    nu_segment: np.ndarray  # (N,) unit outward normals of the segments
    order: np.ndarray | None  # the caller's segment k is segment order[k] here (None: the same order)


_INV_2PI = 0.5 / math.pi


def _check_contour(contour: np.ndarray, what: str) -> np.ndarray:
    P = np.asarray(contour, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3:
        raise NormalEstimationError(
            f"{what} must be an (N ≥ 3, 2) array of points in metres, got shape {P.shape}")
    if not np.isfinite(P).all():
        raise NormalEstimationError(f"{what} has non-finite points")
    return P


def _prepare(contour: np.ndarray, span: int, smoothing: int = 0, what: str = "contour") -> _Contour:
    """The geometry of a contour that does not depend on the reference direction φ.

    With smoothing s > 0 the measurement geometry (points, segments, arc length, vertex normals) is that of
    the circular moving average of 2s + 1 vertices; the segment normals stay those of the raw segments.
    """
    source = np.array(_check_contour(contour, what), dtype=float, order="C")
    n = len(source)
    P = source
    z = P.view(np.complex128).ravel()
    zn = np.concatenate([z[1:], z[:1]])
    cross = (z.conj() * zn).imag  # twice the signed area of each triangle (0, z_i, z_i+1)
    a2 = float(cross.sum())
    if not abs(a2) > 0.0:
        raise NormalEstimationError(f"degenerate {what}: zero area")
    order = None
    if a2 < 0.0:  # work counter-clockwise
        P = np.ascontiguousarray(source[::-1])
        z = P.view(np.complex128).ravel()
        zn = np.concatenate([z[1:], z[:1]])
        cross = (z.conj() * zn).imag
        a2 = -a2
        order = (n - 2 - np.arange(n)) % n
    centroid = complex(((z + zn) * cross).sum()) / (3.0 * a2)
    e_raw = e = zn - z
    smoothing = min(smoothing, (n - 1) // 2)
    if smoothing > 0:
        w = 2 * smoothing
        cs = np.cumsum(np.concatenate([z[-smoothing:], z, z[:smoothing]]))
        z = (cs[w:] - np.concatenate([[0.0], cs[: n - 1]])) * (1.0 / (w + 1))
        P = z.view(np.float64).reshape(n, 2)
        e = np.concatenate([z[1:], z[:1]]) - z
    length = np.abs(e)
    cum = np.cumsum(length)
    perimeter = float(cum[-1])
    cum -= length
    span = min(span, (n - 1) // 2)
    if span == 1:
        chord = e + np.concatenate([e[-1:], e[:-1]])
    else:
        chord = np.concatenate([z[span:], z[:span]]) - np.concatenate([z[-span:], z[:-span]])
    nu_vertex = chord / np.abs(chord) * -1j  # (ex, ey) → (ey, −ex): outward for counter-clockwise
    raw_length = np.abs(e_raw) if smoothing > 0 else length
    if raw_length.all():
        nu_segment = e_raw / raw_length * -1j
    else:  # a zero-length segment takes the normal of its start vertex
        nu_segment = np.where(raw_length > 0.0, e_raw / np.maximum(raw_length, 1e-300) * -1j, nu_vertex)
    return _Contour(source, P, z, e, length, cum, perimeter, centroid, nu_vertex, nu_segment, order)


def _hat(u: np.ndarray, wrap: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation on the periodic grid of n bin centres (b + ½)/n: (i0, i1, f), the value at
    u ∈ [0, 1] being (1 − f)·v[i0] + f·v[i1]; wrap = (0, 1, …, n − 1, 0, 1, …, n − 1, 0), length 2n + 1."""
    n = len(wrap) // 2
    s = u * n + (n - 0.5)
    i = s.astype(np.intp)  # s > 0: truncation is floor
    return wrap[i], wrap[i + 1], s - i


def probing_twist(t: float, amplitude_m_s: float = 1e-3, frequency_hz: float = 1.0) -> np.ndarray:
    """A small out-of-plane dither (6,) to add to the servo's twist while the estimate lacks excitation.

    vz = amplitude·sin(2π·f·t), everything else zero: vz moves every contour point off the plane by
    the same h = −vz·dt, so it excites every bin equally (ωx, ωy leave their axes unexcited). At 25 Hz,
    1 mm/s gives |h| ≤ 40 µm per frame; the section moves by about k·amplitude/(2π·f) (0.16 mm·k at
    the defaults). Scale it by (1 − min confidence) to switch it off once learnt.

    Args:
        t: time in seconds.
        amplitude_m_s: peak vz in m/s.
        frequency_hz: dither frequency in Hz.
    """
    v = np.zeros(6)
    v[2] = amplitude_m_s * math.sin(2.0 * math.pi * frequency_hz * t)
    return v


def _check_options(n_bins: int, forgetting: float, prior_weight: float, trend_length: float | None,
                   parametrisation: str, search_window: int, normal_span: int, smoothing: int, max_points: int,
                   max_displacement: float, neighbour_weight: float, min_motion: float = 0.0,
                   outlier_sigma: float | None = None, prior_sd: float | None = None) -> None:
    """Raise `NormalEstimationError` for an option of `NormalEstimator` out of its range (its docstring)."""
    if int(n_bins) != n_bins or n_bins < 4:
        raise NormalEstimationError(f"n_bins must be an integer ≥ 4, got {n_bins!r}")
    if not 0.0 < forgetting <= 1.0:
        raise NormalEstimationError(f"forgetting must be in (0, 1], got {forgetting!r}")
    if not prior_weight > 0.0:
        raise NormalEstimationError(f"prior_weight must be > 0 (m²), got {prior_weight!r}")
    if trend_length is not None and not trend_length > 0.0:
        raise NormalEstimationError(f"trend_length must be > 0 (m) or None, got {trend_length!r}")
    if parametrisation not in ("normal", "arclength"):
        raise NormalEstimationError(
            f"parametrisation must be 'normal' or 'arclength', got {parametrisation!r}")
    for name, value, least in (("search_window", search_window, 1), ("normal_span", normal_span, 1),
                               ("smoothing", smoothing, 0), ("max_points", max_points, 8)):
        if int(value) != value or value < least:
            raise NormalEstimationError(f"{name} must be an integer ≥ {least}, got {value!r}")
    if not max_displacement > 0.0:
        raise NormalEstimationError(f"max_displacement must be > 0 (m), got {max_displacement!r}")
    if not neighbour_weight >= 0.0:
        raise NormalEstimationError(f"neighbour_weight must be ≥ 0, got {neighbour_weight!r}")
    if not 0.0 <= min_motion < max_displacement:
        raise NormalEstimationError(f"min_motion must be in [0, max_displacement) (m), got {min_motion!r}")
    if prior_sd is not None and not prior_sd > 0.0:
        raise NormalEstimationError(f"prior_sd must be > 0 or None, got {prior_sd!r}")
    if outlier_sigma is not None and not outlier_sigma > 0.0:
        raise NormalEstimationError(f"outlier_sigma must be > 0 or None, got {outlier_sigma!r}")


class NormalEstimator:
    """Online, model-free estimate of the surface normals along the section contour (module docstring).

    Args:
        n_bins: number of bins of the contour parametrisation (k is interpolated linearly between them).
        forgetting: forgetting factor λ ∈ (0, 1] per frame of full excitation (memory ≈ 1/(1 − λ) frames).
        prior_k: the prior slope factor k0: a scalar, or (n_bins,) values at the bin centres.
        prior_weight: W, the weight of the prior in m² of excitation Σ w·h²: W = (σ_τ/σ_k)² for a
            displacement noise σ_τ (m) and a prior standard deviation σ_k of k. The default, 1e-10 m², is
            50 µm of contour noise with σ_k = 5: a weak prior, which the data outweigh within a few frames
            of motion (a strong one biases k towards k0 by the fraction 1 − confidence).
        trend_length: ℓ (m) of the prior on the trend c = dk/dz (zero mean, standard deviation σ_k/ℓ);
            None: no trend (k constant over the memory window).
        parametrisation: "normal" (the direction of the contour's normal, for convex sections) or
            "arclength" (any simple contour) (module docstring).
        search_window: candidate segments of the new contour tested on each side of the one matched by
            arc length; the contour may slide by about this many segments between frames.
        normal_span: the outward normal at vertex i is taken from the chord P[i − span] → P[i + span].
        smoothing: s, measure on the circular moving average of 2s + 1 vertices of both contours (0 for
            exact contours; 2–3 for noisy ones). It divides the noise variance by 2s + 1 and, above all,
            the bias −κ·σ²/2 that tangential noise σ puts on distances to a convex curve of curvature κ;
            the shrinkage of the average is the same on both contours and cancels in τ.
        max_points: at most this many vertices of the previous contour are used as measurement points
            (every stride-th one), which bounds the cost for dense contours.
        max_displacement: measurements with |τ| above this (m) are discarded as mismatches.
        gated_forgetting: forget in proportion to the new information (module docstring); False for plain
            exponential forgetting at every update.
        neighbour_weight: fraction of each neighbour bin's information a bin borrows when solved (≥ 0):
            bins the contour barely visits take their neighbours' value instead of the prior.
        min_motion: for noisy contours (m, 0: learn from every pair of successive frames). `observe` keeps a
            key contour and composes the measured motion since it, and learns only once some vertex of the key
            contour is min_motion or more off the current plane: τ = k·h then compares contours far enough
            apart for h to stand out of the contour noise (at λ = 0.07 the probe moves by a few µm a frame).
        outlier_sigma: residual-based rejection (None: off): a measurement whose residual τ − k̂·h to the
            current estimate exceeds outlier_sigma × the robust spread (1.4826 × median |residual|) of the
            update is discarded (snake jumps, mismatched segments).
        prior_sd: noise-aware prior (None: off): σ_k, the prior standard deviation of k; the prior weight then
            follows the measured noise, W = max(prior_weight, σ̂_τ²/σ_k²), σ̂_τ² the forgetting-averaged robust
            variance (1.4826 × median |residual|)² of the displacement residuals τ − k̂·h. With noisy contours
            the fixed W (50 µm of noise) makes every bin "confident" after a frame of motion whatever its
            noise; the noise-aware W keeps the confidence (and the dither it gates) honest, and the gated
            forgetting then forgets only as fast as information above the noise arrives.
    """

    def __init__(
        self,
        n_bins: int = 64,
        forgetting: float = 0.98,
        prior_k: float | np.ndarray = 0.0,
        prior_weight: float = 1e-10,
        *,
        trend_length: float | None = 3e-3,
        parametrisation: Parametrisation = "normal",
        search_window: int = 3,
        normal_span: int = 1,
        smoothing: int = 0,
        max_points: int = 160,
        max_displacement: float = 3e-3,
        gated_forgetting: bool = True,
        neighbour_weight: float = 0.05,
        min_motion: float = 0.0,
        outlier_sigma: float | None = None,
        prior_sd: float | None = None,
    ) -> None:
        _check_options(n_bins, forgetting, prior_weight, trend_length, parametrisation, search_window, normal_span,
                       smoothing, max_points, max_displacement, neighbour_weight, min_motion, outlier_sigma,
                       prior_sd)
        self.prior_sd = None if prior_sd is None else float(prior_sd)
        self.min_motion = float(min_motion)
        self.outlier_sigma = None if outlier_sigma is None else float(outlier_sigma)
        self.n_bins = int(n_bins)
        self.neighbour_weight = float(neighbour_weight)
        self.forgetting = float(forgetting)
        self.prior_weight = float(prior_weight)
        self.trend_length = None if trend_length is None else float(trend_length)
        self.parametrisation: Parametrisation = parametrisation
        self.search_window = int(search_window)
        self.normal_span = int(normal_span)
        self.smoothing = int(smoothing)
        self.max_points = int(max_points)
        self.max_displacement = float(max_displacement)
        self.gated_forgetting = bool(gated_forgetting)
        self._offsets = np.arange(-self.search_window, self.search_window + 1) - 1
        # S rows: Σw, Σw·h, then I00 = Σw·h², I01 = Σw·h³/2, I11 = Σw·h⁴/4, g0 = Σw·h·τ, g1 = Σw·h²·τ/2
        trend = 1.0 if trend_length is not None else 0.0
        self._scales = np.array([1.0, 1.0, 1.0, 0.5 * trend, 0.25 * trend, 1.0, 0.5 * trend])[:, None]
        nb = self.n_bins
        self._wrap = np.concatenate([np.arange(nb), np.arange(nb), [0]])
        psi = (np.arange(nb) + 0.5) * (2.0 * math.pi / nb)  # bin centres of the "normal" parametrisation
        self._cos_psi, self._sin_psi = np.cos(psi), np.sin(psi)
        # X ↦ X @ _smooth adds neighbour_weight × the information of both neighbours to each bin
        eye = np.eye(nb)
        self._smooth = eye + self.neighbour_weight * (np.roll(eye, 1, axis=0) + np.roll(eye, -1, axis=0))
        self._initial_prior = self._prior_array(prior_k)
        self.reset()

    # ------------------------------------------------------------------ state
    def _prior_array(self, prior_k: float | np.ndarray) -> np.ndarray:
        try:
            k0 = np.broadcast_to(np.asarray(prior_k, dtype=float), (self.n_bins,)).copy()
        except ValueError:
            raise NormalEstimationError(f"prior_k must be a scalar or {self.n_bins} values") from None
        if not np.isfinite(k0).all():
            raise NormalEstimationError("prior_k must be finite")
        return np.clip(k0, -MAX_SLOPE, MAX_SLOPE)

    def reset(self) -> None:
        """Forget everything: k back to the initial prior, zero excitation, reference direction φ = 0."""
        self.prior_k = self._initial_prior.copy()
        # data information of (k, c) per bin, rows (I00, I01, I11, g0, g1): the normal equations
        # [[I00, I01], [I01, I11]]·(k, c) = (g0, g1) of the forgetting-weighted measurements
        self._X = np.zeros((5, self.n_bins))
        self._solved: tuple[np.ndarray, np.ndarray] | None = None
        self.phi = 0.0  # reference direction of the parametrisation, rad in the image
        self.updates = 0
        self._cache: tuple[_Contour, np.ndarray, float] | None = None  # (contour, vertex parameters, φ)
        # min_motion > 0: the key contour, its vertex parameters and φ, and the motion T (4, 4) since it
        self._key: tuple[_Contour, np.ndarray, float] | None = None
        self._T_key = np.eye(4)
        self._key_weight = 1.0
        self.rejected = 0  # measurements discarded by outlier_sigma so far
        self.noise_var = 0.0  # prior_sd: the forgetting-averaged robust variance of the residuals τ − k̂·h, m²

    def _solve(self) -> tuple[np.ndarray, np.ndarray]:
        """(k, confidence) at the bin centres: the regularised least-squares solution of each bin (cached
        until the state changes)."""
        if self._solved is None:
            self._solved = self._solve_now()
        return self._solved

    def _solve_now(self) -> tuple[np.ndarray, np.ndarray]:
        W = self.effective_prior_weight
        I00, I01, I11, g0, g1 = self._X @ self._smooth if self.neighbour_weight > 0.0 else self._X
        ell = self.trend_length
        M00, M11 = I00 + W, I11 + (W * ell * ell if ell is not None else 1.0)
        inv_det = 1.0 / (M00 * M11 - I01 * I01)
        k = (M11 * (g0 + W * self.prior_k) - I01 * g1) * inv_det
        return np.maximum(np.minimum(k, MAX_SLOPE), -MAX_SLOPE), 1.0 - W * M11 * inv_det

    @property
    def effective_prior_weight(self) -> float:
        """W (m²): `prior_weight`, or with `prior_sd` the larger of it and σ̂_τ²/σ_k² (the measured noise)."""
        if self.prior_sd is None:
            return self.prior_weight
        return max(self.prior_weight, self.noise_var / (self.prior_sd * self.prior_sd))

    @property
    def k_bins(self) -> np.ndarray:
        """(n_bins,) current slope estimates at the bin centres."""
        return self._solve()[0]

    @property
    def excitation_bins(self) -> np.ndarray:
        """(n_bins,) forgetting-weighted excitation Σ w·h² per bin, m² (h ≈ −vpz·dt)."""
        return self._X[0].copy()

    @property
    def confidence_bins(self) -> np.ndarray:
        """(n_bins,) confidence ∈ [0, 1) per bin."""
        return self._solve()[1]

    # ------------------------------------------------------------------ parametrisation
    def _parameters(self, c: _Contour, phi: float) -> tuple[np.ndarray, np.ndarray]:
        """Bin coordinates u ∈ [0, 1] (1 ≡ 0) of the vertices and the segment midpoints of a contour."""
        if self.parametrisation == "normal":
            # u = ((ψ − φ) mod 2π)/2π = angle(−exp(i(ψ − φ)))/2π + ½ ∈ (0, 1]
            nv = c.nu_vertex * complex(-math.cos(phi), math.sin(phi))
            u_v = np.angle(nv) * _INV_2PI + 0.5
            u_m = np.angle(nv + np.concatenate([nv[1:], nv[:1]])) * _INV_2PI + 0.5  # mean of the two ends
            return u_v, u_m
        turn = complex(math.cos(phi), -math.sin(phi))  # multiplying by it turns by −φ
        # anchor: the outermost crossing of the ray centroid + r·exp(iφ), r > 0, with the polygon
        r = (c.z - c.centroid) * turn  # in a frame turned by −φ: the ray is the positive real axis
        e = c.e * turn
        with np.errstate(divide="ignore", invalid="ignore"):
            w = -r.imag / e.imag  # where the segment crosses the real axis
            t = r.real + w * e.real
        t = np.where((w >= 0.0) & (w < 1.0), t, -np.inf)
        j = int(np.argmax(t))
        if not t[j] > 0.0:
            raise NormalEstimationError("the reference ray from the centroid does not cross the contour")
        s0 = c.cum[j] + w[j] * c.length[j]
        u_v = (c.cum - s0) / c.perimeter % 1.0
        u_m = (u_v + 0.5 * c.length / c.perimeter) % 1.0
        return u_v, u_m

    # ------------------------------------------------------------------ prior
    def set_prior(self, contour: np.ndarray, prior: np.ndarray, weight: float | None = None) -> None:
        """Set the prior k0 of the bins from a guess on a contour (e.g. a shape model's normals).

        Each bin's prior becomes the hat-weighted mean of the guess over the contour's segments; bins the
        contour does not reach keep their prior. Bins are taken with the current reference direction φ:
        call it on the first contour, before the first `update`.

        Args:
            contour: (N, 2) contour in {s}, metres.
            prior: (N, 3) unit surface normals in {s} on its segments, or (N,) slope factors k.
            weight: optionally a new prior weight W in m².
        """
        c = _prepare(contour, self.normal_span, self.smoothing)
        n = len(c.z)
        g = np.asarray(prior, dtype=float)
        if g.shape == (n, 3):
            g = g[:, 2] / np.maximum(np.hypot(g[:, 0], g[:, 1]), MIN_INPLANE_NORMAL)
        elif g.shape != (n,):
            raise NormalEstimationError(
                f"prior must be (N, 3) normals or (N,) slopes for N = {n}, got {g.shape}")
        if not np.isfinite(g).all():
            raise NormalEstimationError("prior has non-finite values")
        if c.order is not None:  # the caller's segment k is segment order[k] of the working copy
            g = g[np.argsort(c.order)]
        i0, i1, f = _hat(self._parameters(c, self.phi)[1], self._wrap)
        nb = self.n_bins
        wsum = np.bincount(i0, 1.0 - f, nb) + np.bincount(i1, f, nb)
        ksum = np.bincount(i0, (1.0 - f) * g, nb) + np.bincount(i1, f * g, nb)
        seen = wsum > 1e-9
        if weight is not None and not weight > 0.0:
            raise NormalEstimationError(f"prior weight must be > 0 (m²), got {weight!r}")
        self.prior_k[seen] = np.clip(ksum[seen] / wsum[seen], -MAX_SLOPE, MAX_SLOPE)
        if weight is not None:
            self.prior_weight = float(weight)
        self._solved = None

    # ------------------------------------------------------------------ estimation
    def update(
        self, contour_prev: np.ndarray, contour: np.ndarray, twist: np.ndarray, dt: float, weight: float = 1.0
    ) -> NormalEstimate:
        """Learn from one image period and return the estimate on the new contour.

        Args:
            contour_prev: (N, 2) the previous frame's contour in {s} (metres), either winding. When it has
                the values of the previous call's `contour`, that call's preparation is reused.
            contour: (M, 2) the current frame's contour in {s}, either winding.
            twist: (6,) probe body twist relative to the organ, in {s} (m/s, rad/s), held over the period:
                the one that carries the previous probe pose to the current one (for a static organ
                `usvs.sim.robot.measured_twist(wMs_prev, wMs, dt)`).
            dt: the period between the two images, s.
            weight: ∈ [0, 1], the weight of this update's measurements (e.g. the segmentation's confidence in
                the contours: 0 learns nothing, 1 is the plain update).

        Returns:
            The `NormalEstimate` on the segments of `contour`.
        """
        v = self._check_step(twist, dt, weight)
        cache = self._cache
        if (cache is not None and cache[2] == self.phi and np.shape(contour_prev) == cache[0].source.shape
                and np.array_equal(contour_prev, cache[0].source)):
            old, u_old = cache[0], cache[1]
        else:
            old = _prepare(contour_prev, self.normal_span, self.smoothing, "contour_prev")
            u_old = self._parameters(old, self.phi)[0]
        new = _prepare(contour, self.normal_span, self.smoothing)
        T = twist_exp(-v * dt)  # p_new = T·p_old for organ points, {s} coordinates (docs/design.md)
        if T[2, 0] != 0.0 or T[2, 1] != 0.0 or T[2, 3] != 0.0:  # some out-of-plane motion
            self._learn(old, u_old, new, T, -v[3:] * dt, weight)
        elif not self.gated_forgetting:  # plain forgetting happens at every update
            self._X *= self.forgetting
            self._solved = None
        self.phi = math.remainder(self.phi + math.atan2(T[1, 0], T[0, 0]), 2.0 * math.pi)
        self.updates += 1
        return self._remember(new)

    @staticmethod
    def _check_step(twist: np.ndarray, dt: float, weight: float) -> np.ndarray:
        v = np.asarray(twist, dtype=float)
        if v.shape != (6,) or not np.isfinite(v).all():
            raise NormalEstimationError(f"twist must be 6 finite numbers (m/s, rad/s), got {twist!r}")
        if not dt > 0.0:
            raise NormalEstimationError(f"dt must be > 0 s, got {dt!r}")
        if not 0.0 <= weight <= 1.0:
            raise NormalEstimationError(f"weight must be in [0, 1], got {weight!r}")
        return v

    def observe(
        self, contour: np.ndarray, twist: np.ndarray | None = None, dt: float | None = None, weight: float = 1.0
    ) -> NormalEstimate:
        """`update` from the contour of the previous call to `contour`; the first call (or twist None)
        only returns the current estimate on `contour` and remembers it. With `min_motion` > 0 it learns
        from the key contour instead, once the motion since it is large enough (`_observe_key`)."""
        if self._cache is None or twist is None or dt is None:
            estimate = self._remember(_prepare(contour, self.normal_span, self.smoothing))
            if self.min_motion > 0.0:
                self._key, self._T_key = self._cache, np.eye(4)
            return estimate
        if self.min_motion > 0.0:
            return self._observe_key(contour, twist, dt, weight)
        return self.update(self._cache[0].source, contour, twist, dt, weight)

    def _observe_key(self, contour: np.ndarray, twist: np.ndarray, dt: float, weight: float) -> NormalEstimate:
        """One frame with a key contour: compose the frame's motion into T (key → now); learn τ = k·h from
        the key contour to `contour` once max |h| of the key's vertices ≥ `min_motion`, then make `contour`
        the key. The weight of that update is the least of the frames' weights since the key."""
        v = self._check_step(twist, dt, weight)
        T_step = twist_exp(-v * dt)
        self._T_key = T_step @ self._T_key
        self._key_weight = min(weight, self._key_weight)
        self.phi = math.remainder(self.phi + math.atan2(T_step[1, 0], T_step[0, 0]), 2.0 * math.pi)
        self.updates += 1
        new = _prepare(contour, self.normal_span, self.smoothing)
        key, u_key, phi_key = self._key
        T = self._T_key
        h = key.P @ T[2, :2] + T[2, 3]
        if float(np.abs(h).max()) < self.min_motion:
            return self._evaluate(new, self._parameters(new, self.phi)[1])
        phi_now, self.phi = self.phi, phi_key  # the bins are those of the key frame while learning
        R = T[:3, :3]
        theta = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # small rotation
        self._learn(key, u_key, new, T, theta, self._key_weight)
        self.phi = phi_now
        estimate = self._remember(new)
        self._key, self._T_key, self._key_weight = self._cache, np.eye(4), 1.0
        return estimate

    def _remember(self, c: _Contour) -> NormalEstimate:
        u_v, u_m = self._parameters(c, self.phi)
        self._cache = (c, u_v, self.phi)
        return self._evaluate(c, u_m)

    def _learn(
        self, old: _Contour, u_old: np.ndarray, new: _Contour, T: np.ndarray, theta: np.ndarray,
        weight: float = 1.0,
    ) -> None:
        """The measurements τ = k·h (module docstring) of the move T: old → new, and the per-bin update.

        theta: (3,) rotation vector of T (−ω·dt); weight: ∈ [0, 1] scales the new information.
        """
        u, nu, hm, ht = self._measure(old, u_old, new, T)
        S, hat = self._bin_sums(u, hm, ht)
        delta = self._rotation_shift(theta, nu, hat)
        # prediction 2 (trend): refer k to the new plane, k' = k − c·h̄ (the old plane is at z = h̄):
        # I ← S⁻ᵀ·I·S⁻¹, g ← S⁻ᵀ·g with S = [[1, −h̄], [0, 1]]; both predictions together:
        I00, I01, I11, g0, g1 = self._X
        if self.trend_length is not None:
            hbar = S[1] / np.maximum(S[0], 1e-12)
            I01n = I01 + hbar * I00
            I11n, g1n = I11 + hbar * (I01 + I01n), g1 + hbar * g0 + delta * I01n
            X = np.array([I00, I01n, I11n, g0 + delta * I00, g1n])
        else:
            X = np.array([I00, I01, I11, g0 + delta * I00, g1])
        # forgetting, gated by the new information, then the new measurements
        e = S[2] * weight
        lam = 1.0 - (1.0 - self.forgetting) * (e / (e + self.effective_prior_weight) if self.gated_forgetting else 1.0)
        X *= lam
        X += S[2:] if weight == 1.0 else weight * S[2:]
        self._X = X
        self._solved = None

    def _measure(
        self, old: _Contour, u_old: np.ndarray, new: _Contour, T: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The measurements of the move T on (at most `max_points`) vertices of the old contour.

        Returns (u, ν, h, h·τ), each (n,): the vertices' bin coordinates, their outward normals (complex),
        their heights h above the new plane (m) and h·τ (m²), τ the displacement along the moved normal to
        the new contour; both zero for a rejected measurement (no crossing within `max_displacement`).
        """
        P, nu, cum = old.P, old.nu_vertex, old.cum
        stride = -(-len(P) // self.max_points)
        if stride > 1:
            P, nu, cum, u_old = P[::stride], nu[::stride], cum[::stride], u_old[::stride]
        n = len(P)
        q = (P @ T[:2, :2].T + T[:2, 3]).view(np.complex128).ravel()  # moved vertices in the new image
        h = P @ T[2, :2] + T[2, 3]  # their heights above the new plane, ≈ −vpz·dt
        # ray directions: the moved normals R·ν (the in-plane block of R is a rotation up to O(θ²))
        d = nu * complex(T[0, 0] + T[1, 1], T[1, 0] - T[0, 1]) * 0.5

        # candidate segments of the new contour: proportional arc length from its vertex nearest q[0]
        j0 = int(np.argmin(np.abs(new.z - q[0])))
        target = cum * (new.perimeter / old.perimeter) + new.cum[j0]
        target -= new.perimeter * (target >= new.perimeter)
        cand = np.searchsorted(new.cum, target, side="right")[:, None] + self._offsets
        Ec = np.take(new.e, cand, mode="wrap")
        rc = (np.take(new.z, cand, mode="wrap") - q[:, None]).conj()
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (d.conj()[:, None] * Ec).imag
            tau = (rc * Ec).imag * inv  # q + τ·d = z_j + w·e_j
            w = (rc * d[:, None]).imag * inv
        absT = np.where(np.abs(w - 0.5) <= 0.5, np.abs(tau), np.inf)
        best = np.argmin(absT, axis=1)
        rows = np.arange(n)
        ok = absT[rows, best] <= self.max_displacement  # no crossing in the window: inf, rejected
        tau = np.where(ok, tau[rows, best], 0.0)
        if self.outlier_sigma is not None or self.prior_sd is not None:
            ok &= self._screen(u_old, h, tau, ok)
        hm = h * ok  # rejected measurements (and their h for h̄) count as zero
        return u_old, nu, hm, hm * tau

    def _screen(self, u: np.ndarray, h: np.ndarray, tau: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """The residuals r = τ − k̂(u)·h (m) of the accepted measurements `ok` (n,) to the current estimate:
        with `prior_sd` they update the noise variance σ̂_τ² (robust: (1.4826 × median |r|)²); with
        `outlier_sigma` the measurements beyond outlier_sigma × 1.4826 × median |r| are rejected. Returns the
        (n,) bool of the kept ones."""
        if np.count_nonzero(ok) < 8:
            return ok
        kb = self._solve()[0]
        i0, i1, f = _hat(u, self._wrap)
        r = np.abs(tau - (kb[i0] + f * (kb[i1] - kb[i0])) * h)
        spread = 1.4826 * float(np.median(r[ok]))
        if self.prior_sd is not None:
            a = self.forgetting if self.noise_var > 0.0 else 0.0
            self.noise_var = a * self.noise_var + (1.0 - a) * spread * spread
            self._solved = None
        if self.outlier_sigma is None:
            return ok
        keep = r <= self.outlier_sigma * spread
        self.rejected += int(np.count_nonzero(ok & ~keep))
        return ok & keep

    def _bin_sums(
        self, u: np.ndarray, hm: np.ndarray, ht: np.ndarray
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Hat-weighted per-bin sums S (7, n_bins) of the measurements (h, h·τ) (n,) at bin coordinates u:
        rows Σw, Σw·h, then the new information I00, I01, I11, g0, g1 (`_scales`); and the hat (i0, i1, f)."""
        nb, n = self.n_bins, len(u)
        i0, i1, f = _hat(u, self._wrap)
        rows = np.arange(n)
        H = np.zeros(nb * n)
        H[i0 * n + rows] = 1.0 - f
        H[i1 * n + rows] = f
        # per vertex (1, h, h², h³/2, h⁴/4, h·τ, h²·τ/2): the regressor (h, h²/2) of τ = ∫₀^h (k + c·z) dz
        h2 = hm * hm
        Q = np.array([np.ones(n), hm, h2, h2 * hm, h2 * h2, ht, ht * hm])
        return Q @ H.reshape(nb, n).T * self._scales, (i0, i1, f)

    def _rotation_shift(
        self, theta: np.ndarray, nu: np.ndarray, hat: tuple[np.ndarray, np.ndarray, np.ndarray]
    ) -> np.ndarray:
        """Prediction 1, δk (n_bins,): each bin's normal turns with the probe, n' = R·n; to first order in θ,
        k' = k + (1 + k²)·(θx·νy − θy·νx), ν the bin's in-plane normal direction (the data get g += I·(δ, 0)).

        theta: (3,) rotation vector −ω·dt; nu (n,) and hat: the measurement vertices' normals and hat weights.
        """
        nb = self.n_bins
        k_hat = self._solve()[0]
        if self.parametrisation == "normal":  # ν_b = exp(i·(ψ_b + φ))
            c, s = math.cos(self.phi), math.sin(self.phi)
            tx, ty = float(theta[0]), float(theta[1])
            cross = (tx * s - ty * c) * self._cos_psi + (tx * c + ty * s) * self._sin_psi
        else:
            i0, i1, f = hat
            nbx = np.bincount(i0, (1.0 - f) * nu.real, nb) + np.bincount(i1, f * nu.real, nb)
            nby = np.bincount(i0, (1.0 - f) * nu.imag, nb) + np.bincount(i1, f * nu.imag, nb)
            cross = (theta[0] * nby - theta[1] * nbx) / np.maximum(np.hypot(nbx, nby), 1e-12)
        return (1.0 + k_hat * k_hat) * cross

    def _evaluate(self, c: _Contour, u_mid: np.ndarray) -> NormalEstimate:
        i0, i1, f = _hat(u_mid, self._wrap)
        kb, cb = self._solve()
        Db = self._X[0]
        k = kb[i0] + f * (kb[i1] - kb[i0])
        D = Db[i0] + f * (Db[i1] - Db[i0])
        conf = cb[i0] + f * (cb[i1] - cb[i0])
        rho = 1.0 / np.sqrt(1.0 + k * k)
        nu = c.nu_segment * rho
        normals = np.stack([nu.real, nu.imag, k * rho], axis=1)
        if c.order is not None:
            return NormalEstimate(normals[c.order], k[c.order], D[c.order], conf[c.order])
        return NormalEstimate(normals, k, D, conf)

    def estimate(self, contour: np.ndarray) -> NormalEstimate:
        """The current estimate on the segments of `contour` (any contour in {s} near the last one seen,
        e.g. the current or the desired section), with the current reference direction φ.

        Args:
            contour: (N, 2) contour in {s}, metres, either winding.
        """
        c = _prepare(contour, self.normal_span, self.smoothing)
        return self._evaluate(c, self._parameters(c, self.phi)[1])

    def normals(self, contour: np.ndarray) -> np.ndarray:
        """(N, 3) estimated unit outward surface normals in {s} on the segments of `contour`."""
        return self.estimate(contour).normals

    def confidence(self, contour: np.ndarray) -> np.ndarray:
        """(N,) confidence ∈ [0, 1) of the estimate on the segments of `contour` (0: prior only)."""
        return self.estimate(contour).confidence
