"""Intensity profiles across a contour and the edge model on them: the pieces the free snake
(`usvs.imaging.segment`) and the anchored refinement (`usvs.imaging.region_fit`) share.

- Contour geometry: `resample_closed` (evenly spaced closed polyline), `contour_normals`, `circular_smooth`
  and `median5` (filters along a closed contour), `remove_loops` (swallowtails cut off), `smoothing_scale`
  (smoothing widths from the contrast).
- Profiles: `profile_offsets`, `read_profiles` (the dB image read bilinearly along the normals).
- Region statistics: `band_means` (mean levels inside and outside a candidate edge).
- Edge model: `psf_sigma_px` (the scanner's PSF along each normal, `usvs.imaging.beam`), `blurred_step`,
  `edge_sse` (the least-squares cost of every candidate edge offset against two speckle regions blurred by the
  PSF), `fit_edges`, `subsample_offsets`, `echo_peaks` (a specular echo marks the surface).
- The optimal smooth closed boundary through the costs: `smooth_path` (dynamic programming; compiled by
  `usvs.imaging.compiled_bmode` once numba is loaded, else `smooth_path_numpy`).

Pixels (u, v) of the B-mode image (`usvs.imaging.bmode`); contours (n, 2) counter-clockwise, normals outward.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from scipy.special import ndtr

from usvs.imaging import compiled_bmode
from usvs.imaging.beam import axial_sigma_m, display_sigma, lateral_sigma_m
from usvs.imaging.bmode import BmodeParams
from usvs.imaging.contour_quality import crossings

#: The region statistics of a profile are read from `BAND_GAP_PX` to `BAND_GAP_PX + BAND_WIDTH_PX` on each
#: side of the edge, pixels (clear of the PSF's blur of the boundary).
BAND_GAP_PX = 2.5
BAND_WIDTH_PX = 4.0
#: Samples of a profile along the normal are this far apart, pixels.
PROFILE_STEP_PX = 0.5
#: Largest factor on the smoothing widths (`smoothing_scale`).
_MAX_SCALE = 3.0
#: The active contour has converged once its median offset is under this, pixels.
CONVERGED_PX = 0.25
#: Contrast (dB) from which the contour's smoothing widths are the parameters' (more below: `smoothing_scale`).
_SHARP_DB = 12.0
#: Contour points this close to the image border (pixels) follow the border, not the organ's boundary.
BORDER_PX = 0.5
#: Largest step (grid steps of PROFILE_STEP_PX) of the edge offset between neighbouring contour points.
PATH_STEP = 2
#: Samples of a profile (0.5 px apart) per independent speckle sample, for the fit's noise level.
CORRELATED_SAMPLES = 4.0
#: The edge fit models the blurred step within this many PSF σ of the candidate edge (flat beyond).
_FIT_HALF_WIDTH = 3.0
#: The specular echo of a wall oblique to the beam (`edge_sse`'s echo term): its amplitude is estimated along the
#: contour over a Gaussian of this σ of arc length, pixels (it varies slowly with the wall's angle to the beam;
#: one profile's estimate would be speckle).
ECHO_SMOOTHING_PX = 15.0
#: Rounds of that estimate; their over-relaxation (the excess level read about an edge that the echo still pulls
#: outwards underestimates the echo); the excess is read where the echo is above _ECHO_CORE of its peak (±1 σ).
_ECHO_ROUNDS = 3
_ECHO_RELAXATION = 1.6
_ECHO_CORE = 0.6
#: Sines of the wall's angle to the beam axis below which it gets no echo term, and from which the full one
#: (`boundary_echo`).
_ECHO_SIDE = (float(np.sin(np.radians(5.0))), float(np.sin(np.radians(15.0))))
#: The echo term is for tissue: none where the organ is more than this many dB above its surroundings (water,
#: whose dark side is the receiver's noise down to the display's black, and whose walls' echoes `echo_peaks` marks).
_ECHO_MAX_CONTRAST_DB = 15.0
_ECHO_MAX_GAIN = 10.0 ** (_ECHO_MAX_CONTRAST_DB / 10.0) - 1.0
#: A loop of the contour of at most this share of its points is cut off (`remove_loops`); a larger one is kept
#: (a contour crossed over a large part: the quality check refuses it).
_LOOP_SHARE = 0.1


class SegmentationLost(RuntimeError):
    """The organ contour could not be extracted from the image (or jumped between frames)."""


def resample_closed(P: np.ndarray, spacing: float) -> np.ndarray:
    """Points every `spacing` of arc length along the closed polyline P (n, 2) (at least 16)."""
    Q = np.vstack([P, P[:1]])
    seg = np.hypot(*np.diff(Q, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(16, int(round(s[-1] / spacing)))
    t = np.arange(n) * (s[-1] / n)
    return np.stack([np.interp(t, s, Q[:, 0]), np.interp(t, s, Q[:, 1])], axis=1)


@lru_cache(maxsize=32)
def _gauss_column(sigma: float) -> np.ndarray:
    r = int(np.ceil(3.0 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return (k / k.sum()).astype(np.float32)[:, None]


def circular_smooth(a: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing (σ in samples) along axis 0 of a (n,) or (n, m) array, wrapping; float32. One or two
    columns compiled (`usvs.imaging.compiled_bmode.column_filter`) once numba is loaded, for kernels shorter than
    OpenCV's DFT threshold (`_DFT_TAPS`): OpenCV's floats either way."""
    if sigma <= 0.0:
        return a
    k = _gauss_column(float(sigma))
    r = len(k) // 2
    a2 = a.reshape(len(a), -1).astype(np.float32, copy=False)  # only read: the padding copies it
    if r <= len(a):
        padded = np.concatenate([a2[len(a) - r:], a2, a2[:r]])
    else:
        reps = -(-r // len(a))
        padded = np.concatenate([a2] * (2 * reps + 1))[len(a) * reps - r:len(a) * (reps + 1) + r]
    narrow = (compiled_bmode.kernel(compiled_bmode.column_filter)
              if a2.shape[1] <= _NARROW_COLUMNS and len(k) < _DFT_TAPS else None)
    if narrow is not None:  # compiled: cv2.filter2D's scalar sums, bit for bit
        out = np.empty(a2.shape, np.float32)
        narrow(padded, k[:, 0], out)
    else:
        out = cv2.filter2D(padded, -1, k, borderType=cv2.BORDER_CONSTANT)[r:r + len(a)]
    return out.reshape(a.shape)


#: Most columns `circular_smooth` filters compiled (`usvs.imaging.compiled_bmode.column_filter`): below OpenCV's
#: SIMD width its filter2D takes the scalar loop that kernel repeats; wider arrays take its vector path (fused
#: multiply-adds), which stays OpenCV's.
_NARROW_COLUMNS = 2
_DFT_TAPS = 130 if cv2.checkHardwareSupport(3) else 50  # 3: CV_CPU_SSE3 (not exported by cv2)
"""Kernel length from which OpenCV's float32 filter2D filters by DFT (its dftFilter2D's threshold on the kernel's
area), whose floats the compiled direct sums do not repeat: such kernels stay OpenCV's."""


def band_means(prof: np.ndarray, d: np.ndarray, edge: np.ndarray, gap: float, width: float,
                sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Local region statistics: the mean profile level (n,) `gap` … `gap + width` inside and outside `edge`
    (n,) (offsets d (m,) along the normals), smoothed along the contour (σ in points). Compiled
    (`usvs.imaging.compiled_bmode.band_sums`) once numba is loaded, for C-contiguous float32 profiles of at most
    PAIRWISE_BLOCK samples and band limits exact in float32: the same floats."""
    bounds = np.array([-gap - width, -gap, gap, gap + width])
    compiled = compiled_bmode.kernel(compiled_bmode.band_sums) if prof.shape[1] <= compiled_bmode.PAIRWISE_BLOCK \
        else None
    if (compiled is not None and prof.dtype == d.dtype == edge.dtype == np.float32 and prof.flags.c_contiguous
            and np.array_equal(bounds.astype(np.float32), bounds)):  # numpy's row sums are then pairwise
        both = np.empty((len(prof), 2))
        compiled(prof, d, edge, bounds.astype(np.float32), both)
        both = circular_smooth(both, sigma)
        return both[:, 0], both[:, 1]
    rel = d[None, :] - edge[:, None]
    inner = (rel >= -gap - width) & (rel <= -gap)
    outer = (rel >= gap) & (rel <= gap + width)
    c_in = (prof * inner).sum(axis=1) / np.maximum(inner.sum(axis=1), 1)
    c_out = (prof * outer).sum(axis=1) / np.maximum(outer.sum(axis=1), 1)
    both = circular_smooth(np.stack([c_in, c_out], axis=1), sigma)  # one filter call, the same per column
    return both[:, 0], both[:, 1]


def smooth_path(cost: np.ndarray, stiffness: float) -> np.ndarray:
    """The grid index (n,) per contour point minimising Σ cost[i, k_i] + stiffness·Σ (k_i − k_{i−1})² over
    the closed contour, |k_i − k_{i−1}| ≤ PATH_STEP (dynamic programming: the optimal smooth boundary through
    the fit's cost (n, K), so that noise cannot hold the contour at a local minimum). Closed by running the
    recursion from half a turn before the first point to half a turn after the last and keeping the middle.
    Compiled (`usvs.imaging.compiled_bmode.smooth_path`) once numba is loaded, else `smooth_path_numpy`: the
    same float32 sums and minima, the same path (tests/test_segment.py)."""
    n, K = cost.shape
    h = n // 2
    tiled = np.concatenate([cost[n - h:], cost, cost[:h]]).astype(np.float32)
    steps = np.arange(-PATH_STEP, PATH_STEP + 1, dtype=np.float32)
    penalty = np.float32(stiffness) * steps**2  # (2S+1,)
    compiled = compiled_bmode.kernel(compiled_bmode.smooth_path)
    if compiled is None:
        return smooth_path_numpy(tiled, penalty, h)[:n]
    path = np.empty(len(tiled) - h, np.int64)
    compiled(tiled, penalty, h, path)
    return path[:n].astype(np.intp)


def smooth_path_numpy(tiled: np.ndarray, penalty: np.ndarray, start: int) -> np.ndarray:
    """`usvs.imaging.compiled_bmode.smooth_path` vectorised over the states (tiled (L, K), penalty (2S+1,)
    float32): three in-place float32 ufunc calls per row (the Python loop over rows is the cost), the
    predecessors recovered afterwards by one argmin over the stored options (the first of equal minima, as a
    per-state loop would pick). Returns the states (L − start,) of rows start … L − 1."""
    K = tiled.shape[1]
    S = (len(penalty) - 1) // 2
    penalty = np.repeat(penalty[:, None], K, axis=1)  # (2S+1, K), not broadcast: faster
    padded = np.full(K + 2 * S, np.inf, np.float32)
    shifted = np.lib.stride_tricks.sliding_window_view(padded, K)  # (2S+1, K): row s is total[k − S + s]
    options = np.empty((len(tiled), 2 * S + 1, K), np.float32)
    best = np.empty(K, np.float32)
    total = padded[S:S + K]  # the running optimum, written in place into the padded row
    total[:] = tiled[0]
    add, least = np.add, np.minimum.reduce  # positional out: the loop is per-call overhead
    for row, cost_row in zip(options[1:], tiled[1:], strict=True):
        add(shifted, penalty, row)
        least(row, 0, None, best)
        add(cost_row, best, total)
    back = (options[start + 1:].argmin(axis=1) - S).tolist()  # predecessor k + back, from row start on
    k = int(np.argmin(total))
    path = [k]
    for step in reversed(back):
        k += step[k]
        path.append(k)
    return np.array(path[::-1], np.intp)


def _model_samples(sigma: np.ndarray, step: float) -> np.ndarray:
    """The model's samples o = −half … half (ints) about a candidate edge, half the samples within _FIT_HALF_WIDTH
    PSF σ (n,) pixels of it (profile samples `step` px apart): the columns of `blurred_step` and `boundary_echo`."""
    half = int(np.ceil(_FIT_HALF_WIDTH * float(sigma.max()) / step))
    return np.arange(-half, half + 1)


def blurred_step(sigma: np.ndarray, step: float) -> np.ndarray:
    """Φ(−o·step/σ) (n, 2·half + 1), float32, for the samples o = −half … half about a candidate edge, half the
    samples within _FIT_HALF_WIDTH PSF σ (n,) pixels of it (profile samples `step` px apart): the PSF's blur of
    a step, fraction of the inside level (`fit_edges`)."""
    o = _model_samples(sigma, step)
    return ndtr((-o * step).astype(np.float32)[None, :] / sigma[:, None])


def boundary_echo(sigma: np.ndarray, step: float, normals: np.ndarray) -> np.ndarray:
    """exp(−(o·step)²/2σ²) (n, 2·half + 1), float32, for the samples o of `blurred_step`: the mean intensity of a
    wall's specular echo across it, fraction of its peak (a line reflector blurred by the intensity PSF of σ (n,)
    pixels along the normal), times how much the wall faces the beam: 0 where the contour's own unit normal
    (n, 2) is within _ECHO_SIDE[0] (sine) of across the beam (a specular wall along the beam sends nothing back to
    the probe), 1 from _ECHO_SIDE[1], linear between. A wall along the beam then gets no echo term, which speckle
    alone would otherwise fit (an estimated echo there pulls the edge inwards)."""
    o = (_model_samples(sigma, step) * step).astype(np.float32)
    facing = np.clip((np.abs(normals[:, 1]) - _ECHO_SIDE[0]) / (_ECHO_SIDE[1] - _ECHO_SIDE[0]), 0.0, 1.0)
    return np.exp(np.float32(-0.5) * np.square(o[None, :] / sigma[:, None])) * facing.astype(np.float32)[:, None]


def near_edge_sse(base_t: np.ndarray, prof_t: np.ndarray, model: np.ndarray, bound2: np.ndarray,
                   first: int) -> np.ndarray:
    """base_t (J, n) plus, for each candidate edge j at profile sample first + half + j, the clipped squared
    residuals min((prof − model)², bound2) of the 2·half + 1 samples about it (prof_t (m, n) the profiles
    transposed, model (n, 2·half + 1), bound2 (n, 1)), added in the order of the offsets; float32 (n, J).
    Computed sample-major (every array contiguous), each element's arithmetic as in a loop over the offsets;
    compiled (`usvs.imaging.compiled_bmode.near_edge_sums`) once numba is loaded: the same floats."""
    J, n = base_t.shape
    width = model.shape[1]
    compiled = compiled_bmode.kernel(compiled_bmode.near_edge_sums)
    if compiled is not None and all(a.dtype == np.float32 for a in (base_t, prof_t, model, bound2)):
        total = np.empty((J, n), np.float32)
        compiled(base_t, prof_t, model, bound2, int(first), total)
        return total.T
    prof_t = np.ascontiguousarray(prof_t)  # (the strided view below reads it as C-ordered)
    item = prof_t.itemsize
    near = np.lib.stride_tricks.as_strided(prof_t[first:], (width, J, n), (n * item, n * item, item), writeable=False)
    squares = np.empty((width, J, n), np.float32)
    np.subtract(near, np.ascontiguousarray(model.T)[:, None, :], out=squares)
    np.square(squares, out=squares)
    np.minimum(squares, bound2.T[None], out=squares)
    total = base_t.copy()
    for square in squares:
        total += square
    return total.T


def edge_sse(prof_t: np.ndarray, d: np.ndarray, c_in: np.ndarray, c_out: np.ndarray, blur: np.ndarray,
              reach: float, echo: np.ndarray | None = None, echo_sigma: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cost sse (n, J) float32 of each candidate boundary offset along each profile, each profile's noise
    level (n, 1) (its least cost over the independent samples: sse / noise is the noise-normalised cost), and the
    candidates t (J,) pixels:
    least squares of the profile (prof_t (m, n): the profiles transposed) dB at offsets d (m,) (a regular grid)
    against the expected log level of two speckle regions of mean levels c_in, c_out (n,) dB blurred by the PSF,
    c_out + 10·log10(1 + (10^((c_in − c_out)/10) − 1)·Φ((t − d)/σ)), σ the PSF's intensity σ along each normal,
    pixels (blur (n, 2·half + 1): Φ near t, `blurred_step`). With fully developed speckle the mean log level is
    10·log10 of the mean intensity plus a constant, so the fit is unbiased for any contrast, and the two regions
    weigh alike (a level-crossing or change-point rule is pulled towards the region of smaller contrast to the
    level). Residuals are clipped to ±(|c_in − c_out| + 2 dB) (other structures in the profile). Candidates t on
    the profile grid within ±reach; the costs: far from t the model is flat (cumulative sums), near it the
    blurred step. echo (n, 2·half + 1) (`boundary_echo`): the model adds the specular echo of the wall, of an
    amplitude estimated along the contour (`_with_echo`, σ echo_sigma contour points); None: no echo term."""
    m, n = prof_t.shape
    bound = (np.abs(c_in - c_out) + np.float32(2.0))[:, None]
    bound2 = bound**2  # clip(r, −b, b)² = min(r², b²), bit for bit (rounding is monotonic)
    half = blur.shape[1] // 2
    js = np.flatnonzero(np.abs(d) <= reach + 1e-6)  # candidate t = d[j], consecutive
    js = js[(js - half >= 1) & (js + half <= m - 2)]
    if len(js) < 3:  # the PSF's blurred step does not fit inside the profile: no edge can be placed
        raise SegmentationLost(f"the edge search (±{reach:.2g} px) is shorter than the PSF's step "
                               f"({2 * half + 1} samples): no edge candidate")
    gain = (np.float32(10.0) ** ((c_in - c_out) / np.float32(10.0)) - np.float32(1.0))[:, None]
    base = _flat_costs(prof_t, c_in, c_out, bound2, js - half - 1, js + half + 1)
    model = c_out[:, None] + np.float32(10.0) * np.log10(np.maximum(1.0 + gain * blur, 1e-6))  # (n, 2·half + 1)
    sse = near_edge_sse(base, prof_t, model, bound2, js[0] - half)
    if echo is not None:
        sse = _with_echo(sse, base, prof_t, c_out, gain, blur, echo, bound2, js, echo_sigma, model)
    noise = np.maximum(sse.min(axis=1, keepdims=True), 1e-6) / (m / CORRELATED_SAMPLES)
    return sse, noise, d[js]


def _flat_costs(prof_t: np.ndarray, c_in: np.ndarray, c_out: np.ndarray, bound2: np.ndarray, below: np.ndarray,
                above: np.ndarray) -> np.ndarray:
    """`edge_sse`'s flat costs (J, n) float32: the clipped squared residuals of the profiles (prof_t (m, n)) against
    c_in (n,) summed from the first sample to rows below (J,), plus against c_out from rows above (J,) to the last
    (bound2 (n, 1) the squared clip), below and above ascending (the caller's consecutive candidates). Compiled
    (`usvs.imaging.compiled_bmode.flat_costs`) once numba is loaded: np.cumsum's float32 sums, the same floats."""
    compiled = compiled_bmode.kernel(compiled_bmode.flat_costs)
    if compiled is not None and len(below) and all(a.dtype == np.float32 for a in (prof_t, c_in, c_out, bound2)):
        # (the kernel sums up to below's last and from above's first row: no rows, nothing to read)
        base = np.empty((len(below), prof_t.shape[1]), np.float32)
        compiled(prof_t, c_in, c_out, bound2, below.astype(np.int64), above.astype(np.int64), base)
        return base
    inside = np.cumsum(np.minimum(np.square(prof_t - c_in[None, :]), bound2.T), axis=0)  # (m, n)
    outside = np.cumsum(np.minimum(np.square(prof_t - c_out[None, :]), bound2.T)[::-1], axis=0)[::-1]
    return inside[below] + outside[above]


def _with_echo(sse: np.ndarray, base: np.ndarray, prof_t: np.ndarray, c_out: np.ndarray, gain: np.ndarray,
               blur: np.ndarray, echo: np.ndarray, bound2: np.ndarray, js: np.ndarray, sigma: float,
               model: np.ndarray) -> np.ndarray:
    """`edge_sse`'s costs (n, J) with the wall's specular echo in the model, c_out + 10·log10(1 + g·Φ + β·(1 + g)·e)
    (e = echo (n, 2·half + 1), β ≥ 0 its peak intensity over the inside level): a wall oblique to the beam echoes
    too weakly for `echo_peaks` (under echo_db) but enough to pull a step-only fit outwards (a symmetric bump at
    the edge brightens the dark side more, in dB; +0.4 … 0.6 px at 20–40° from the beam axis, the kidney's
    images). β per point from the mean excess of the profile over the model within ±1 σ of each point's best
    candidate, smoothed along the contour (σ `sigma` points: the echo varies with the wall's angle, slowly),
    accumulated over _ECHO_ROUNDS rounds. sse, base (J, n): the step-only costs and their flat part; model
    (n, 2·half + 1): the step-only model of those costs."""
    half = blur.shape[1] // 2
    facing = np.where(gain[:, 0] < _ECHO_MAX_GAIN, echo.max(axis=1), 0.0)  # (n,) the echo term's weight
    core = echo > _ECHO_CORE * facing[:, None]
    in_core = np.maximum(core.sum(axis=1), 1)
    share = (echo * core).sum(axis=1) / in_core  # mean of e over the core (n,)
    scale = np.where(facing > 0.0, _ECHO_RELAXATION * (1.0 + 0.5 * gain[:, 0]) * facing
                     / ((1.0 + gain[:, 0]) * np.maximum(share, 1e-6)), 0.0).astype(np.float32)
    beta = np.zeros(len(c_out), np.float32)
    step, inside = 1.0 + gain * blur, 1.0 + gain  # the model's terms the rounds share
    for _ in range(_ECHO_ROUNDS):
        excess = circular_smooth(_echo_excess(sse, js, prof_t, model, core, in_core), sigma)
        beta = np.maximum(beta + (np.float32(10.0) ** (excess / np.float32(10.0)) - 1.0) * scale, 0.0)
        model = c_out[:, None] + np.float32(10.0) * np.log10(np.maximum(step + (beta[:, None] * inside) * echo, 1e-6))
        sse = near_edge_sse(base, prof_t, model, bound2, js[0] - half)
    return sse


def _echo_excess(sse: np.ndarray, js: np.ndarray, prof_t: np.ndarray, model: np.ndarray, core: np.ndarray,
                 in_core: np.ndarray) -> np.ndarray:
    """`_with_echo`'s excess (n,) float32 of the profiles over the model (n, 2·half + 1) where core (n, 2·half + 1),
    about each point's best candidate of the costs sse (n, J) (candidate j at profile sample js[j]), per point in
    core (in_core (n,)). Compiled (`usvs.imaging.compiled_bmode.echo_excess`) once numba is loaded: the same
    floats."""
    half = model.shape[1] // 2
    compiled = compiled_bmode.kernel(compiled_bmode.echo_excess) if model.shape[1] <= compiled_bmode.PAIRWISE_BLOCK \
        else None
    if compiled is not None and prof_t.dtype == model.dtype == sse.dtype == np.float32:
        out = np.empty(len(model), np.float32)
        compiled(np.ascontiguousarray(sse.T), js.astype(np.int64), prof_t, model, core, in_core.astype(np.int64), out)
        return out
    rows = np.arange(len(model))
    window = prof_t[js[np.argmin(sse, axis=1)][:, None] + np.arange(-half, half + 1)[None, :], rows[:, None]]
    return (np.where(core, window - model, 0.0).sum(axis=1) / in_core).astype(np.float32)


def fit_edges(prof_t: np.ndarray, d: np.ndarray, c_in: np.ndarray, c_out: np.ndarray, blur: np.ndarray,
              reach: float, stiffness: float, echo: np.ndarray | None = None, echo_sigma: float = 0.0) -> np.ndarray:
    """The boundary offset t (n,) pixels along each profile: the noise-normalised costs of `edge_sse` through
    `smooth_path` (stiffness 0: each profile's own least raw cost), then a parabola through the raw cost at the
    chosen candidate and its neighbours (`subsample_offsets`). echo, echo_sigma: `edge_sse`'s echo term."""
    sse, noise, candidates = edge_sse(prof_t, d, c_in, c_out, blur, reach, echo, echo_sigma)
    path = smooth_path(sse / noise, stiffness) if stiffness > 0 else np.argmin(sse, axis=1)
    return subsample_offsets(sse, candidates, path, float(d[1] - d[0]))


def subsample_offsets(cost: np.ndarray, candidates: np.ndarray, path: np.ndarray, step: float) -> np.ndarray:
    """The offsets (n,) of the chosen candidates path (n,) (indices into candidates (J,), a regular grid `step`
    pixels apart), refined by a parabola through the cost (n, J) at the candidate and its neighbours (at most half
    a step; a curvature under 1e-6 in the cost's units counts as 1e-6)."""
    n, J = cost.shape
    k = np.clip(path, 1, J - 2)
    rows = np.arange(n)
    y0, y1, y2 = cost[rows, k - 1], cost[rows, k], cost[rows, k + 1]
    den = y0 - 2.0 * y1 + y2
    dk = np.clip(0.5 * (y0 - y2) / np.where(den > 1e-6, den, 1e-6), -0.5, 0.5)
    return candidates[k] + dk * step


def echo_peaks(prof: np.ndarray, d: np.ndarray, offset: np.ndarray, plateau: np.ndarray,
                echo_db: float) -> np.ndarray:
    """Where a specular echo rises more than echo_db above the organ plateau within 3 px of the offset, its
    peak (parabolic, sub-sample) is the edge (the echo is centred on the surface); elsewhere the offset."""
    m = len(d)
    rows = np.arange(len(prof))
    win = np.abs(d[None, :] - offset[:, None]) <= 3.0
    k = np.clip(np.argmax(np.where(win, prof, -np.inf), axis=1), 1, m - 2)
    y0, y1, y2 = prof[rows, k - 1], prof[rows, k], prof[rows, k + 1]
    den = y0 - 2.0 * y1 + y2
    dk = np.clip(0.5 * (y0 - y2) / np.where(den < -1e-6, den, -1e-6), -0.5, 0.5)
    return np.where(y1 - plateau > echo_db, d[k] + dk * float(d[1] - d[0]), offset)


def psf_sigma_px(P: np.ndarray, normals: np.ndarray, bmode: BmodeParams) -> np.ndarray:
    """σ (n,) pixels of the intensity PSF (the amplitude PSF's σ/√2) along each unit normal (n, 2) at the
    contour points P (n, 2) (pixels), from the scanner's PSF at their depth as displayed (`usvs.imaging.beam`:
    the scanner's own settings, not the scene); at least 0.3 px (the interpolation of the profiles)."""
    p = bmode.pixel_size_m
    lateral = display_sigma(lateral_sigma_m(bmode, (P[:, 1] + 0.5) * p), p) / p
    axial = display_sigma(axial_sigma_m(bmode), p) / p
    s2 = 0.5 * ((normals[:, 0] * lateral) ** 2 + (normals[:, 1] * axial) ** 2)
    return np.sqrt(np.maximum(s2, 0.09)).astype(np.float32)


def profile_offsets(reach: float) -> np.ndarray:
    """The offsets d (m,) float32 pixels along a normal at which a profile is read: every PROFILE_STEP_PX over
    the edge search ±reach and the region statistics' bands beyond it (`BAND_GAP_PX`, `BAND_WIDTH_PX`)."""
    far = reach + BAND_GAP_PX + BAND_WIDTH_PX
    return np.arange(-far, far + 0.5 * PROFILE_STEP_PX, PROFILE_STEP_PX, dtype=np.float32)


def read_profiles(image_db: np.ndarray, X: np.ndarray, N: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The dB image read bilinearly at offsets d (m,) along the unit normals N (n, 2) of the points X (n, 2)
    (pixels): (n, m) float32."""
    X, N = X.astype(np.float32), N.astype(np.float32)
    u, v = (X[:, c, None] + d[None, :] * N[:, c, None] for c in (0, 1))  # (n, m) each: float32 products, then sums
    return cv2.remap(image_db, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def contour_normals(P: np.ndarray) -> np.ndarray:
    """Unit outward normals (n, 2) of the ccw closed polyline P (n, 2), from central differences."""
    Q = np.concatenate([P[-1:], P, P[:1]])
    t = Q[2:] - Q[:-2]
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-9)[:, None]
    return np.stack([t[:, 1], -t[:, 0]], axis=1)


def median5(a: np.ndarray) -> np.ndarray:
    """Running median of 5 along a closed sequence (n,)."""
    n = len(a)
    p = np.concatenate([a[-2:], a, a[:2]])
    return np.sort(np.stack([p[0:n], p[1:n + 1], p[2:n + 2], p[3:n + 3], p[4:n + 4]], axis=1), axis=1)[:, 2]


def remove_loops(P: np.ndarray) -> np.ndarray:
    """The closed polyline P (n, 2) with its small loops cut off: where two segments P[i] → P[i+1] and
    P[j] → P[j+1] cross and the arc between them has at most _LOOP_SHARE of the points, that arc is replaced by
    the crossing point. Points moved along converging normals (inwards at a tip sharper than the offset, or
    outwards into a notch) cross over in such a swallowtail, which no boundary has; without this the quality
    check refuses the whole contour (4 of 20 cuts of the kidney near its desired pose, at its pole)."""
    for _ in range(8):
        first, last = crossings(P)
        n = len(P)
        arcs = np.minimum(last - first, n - (last - first))
        if not len(arcs) or arcs.min() > _LOOP_SHARE * n:
            return P
        k = int(np.argmin(arcs))
        i, j = int(first[k]), int(last[k])
        a, b, c, e = P[i], P[(i + 1) % n], P[j], P[(j + 1) % n]
        r, s = b - a, e - c
        t = ((c[0] - a[0]) * s[1] - (c[1] - a[1]) * s[0]) / (r[0] * s[1] - r[1] * s[0])
        cross = (a + t * r)[None]
        inner = j - i <= n // 2  # the loop is the arc i+1 … j, else the rest
        P = np.concatenate([P[:i + 1], cross, P[j + 1:]] if inner else [cross, P[i + 1:j + 1]])
    return P


def smoothing_scale(contrast_db: float) -> float:
    """Factor (1 … 3) on the tangential and regularisation widths: 1 from _SHARP_DB of contrast, growing as
    _SHARP_DB / contrast below (the speckle's 5.6 dB of log-intensity spread must be averaged along the edge)."""
    return float(np.clip(_SHARP_DB / max(abs(contrast_db), 1e-3), 1.0, _MAX_SCALE))
