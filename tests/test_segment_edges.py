"""The free snake's edge fit (`usvs.imaging.profiles.fit_edges`) gives the floats of its implementation before the
anchored refinement split `_edge_sse` and `subsample_offsets` out of it (commit 5156de7): the reference below is
that former code, copied verbatim (only renamed), run on random profiles; equality is exact."""

from __future__ import annotations

import numpy as np
import pytest

from usvs.imaging.profiles import (
    BAND_GAP_PX,
    BAND_WIDTH_PX,
    CORRELATED_SAMPLES,
    SegmentationLost,
    blurred_step,
    fit_edges,
    near_edge_sse,
    smooth_path,
)


def _former_fit_edges(prof_t: np.ndarray, d: np.ndarray, c_in: np.ndarray, c_out: np.ndarray, blur: np.ndarray,
                      reach: float, stiffness: float) -> np.ndarray:
    """`fit_edges` as of `git show 5156de7^:usvs/imaging/segment.py` (docstring left out)."""
    m, n = prof_t.shape
    step = float(d[1] - d[0])
    bound = (np.abs(c_in - c_out) + np.float32(2.0))[:, None]
    bound2 = bound**2  # clip(r, −b, b)² = min(r², b²), bit for bit (rounding is monotonic)
    inside = np.cumsum(np.minimum(np.square(prof_t - c_in[None, :]), bound2.T), axis=0)  # (m, n)
    outside = np.cumsum(np.minimum(np.square(prof_t - c_out[None, :]), bound2.T)[::-1], axis=0)[::-1]
    half = blur.shape[1] // 2
    js = np.flatnonzero(np.abs(d) <= reach + 1e-6)  # candidate t = d[j], consecutive
    js = js[(js - half >= 1) & (js + half <= m - 2)]
    if len(js) < 3:  # the PSF's blurred step does not fit inside the profile: no edge can be placed
        raise SegmentationLost(f"the edge search (±{reach:.2g} px) is shorter than the PSF's step "
                               f"({2 * half + 1} samples): no edge candidate")
    gain = (np.float32(10.0) ** ((c_in - c_out) / np.float32(10.0)) - np.float32(1.0))[:, None]
    model = c_out[:, None] + np.float32(10.0) * np.log10(np.maximum(1.0 + gain * blur, 1e-6))  # (n, 2·half + 1)
    sse = near_edge_sse(inside[js - half - 1] + outside[js + half + 1], prof_t, model, bound2, js[0] - half)
    noise = np.maximum(sse.min(axis=1, keepdims=True), 1e-6) / (m / CORRELATED_SAMPLES)
    path = smooth_path(sse / noise, stiffness) if stiffness > 0 else np.argmin(sse, axis=1)
    k = np.clip(path, 1, len(js) - 2)
    rows = np.arange(n)
    y0, y1, y2 = sse[rows, k - 1], sse[rows, k], sse[rows, k + 1]
    den = y0 - 2.0 * y1 + y2
    dk = np.clip(0.5 * (y0 - y2) / np.where(den > 1e-6, den, 1e-6), -0.5, 0.5)
    return d[js[k]] + dk * step


def _random_profiles(rng: np.random.Generator, reach: float, n: int):
    """n profiles (prof_t (m, n) float32 dB) across a blurred step at a random offset within ±reach, speckle-like
    noise (σ 5.6 dB, smoothed over a few samples) and the odd bright echo, on `_edges`' grid d (m,) (0.5 px), with
    region levels c_in, c_out (n,) a little off the true ones and the PSF's step `blur` (`blurred_step`)."""
    step = 0.5
    d = np.arange(-reach - BAND_GAP_PX - BAND_WIDTH_PX, reach + BAND_GAP_PX + BAND_WIDTH_PX + 0.5 * step, step,
                  dtype=np.float32)
    sigma = rng.uniform(0.5, 2.5, n).astype(np.float32)
    contrast = rng.uniform(0.5, 15.0, n) * rng.choice([-1.0, 1.0], n)
    edge = rng.uniform(-reach, reach, n)
    level = np.where(d[None, :] < edge[:, None], contrast[:, None], 0.0)
    noise = rng.normal(0.0, 5.6, (n, len(d) + 3))
    noise = (noise[:, :-3] + noise[:, 1:-2] + noise[:, 2:-1] + noise[:, 3:]) / 2.0
    echo = (rng.random((n, len(d))) < 0.01) * rng.uniform(5.0, 25.0, (n, len(d)))
    prof = (level + noise + echo).astype(np.float32)
    c_in = (contrast + rng.normal(0.0, 1.0, n)).astype(np.float32)
    c_out = rng.normal(0.0, 1.0, n).astype(np.float32)
    return np.ascontiguousarray(prof.T), d, c_in, c_out, blurred_step(sigma, step)


@pytest.mark.parametrize("stiffness", [0.0, 1.0, 2.5])
@pytest.mark.parametrize("reach", [3.0, 12.0])
def test_the_edge_fit_gives_the_former_floats_on_random_profiles(stiffness, reach):
    """6 × 8,000 random profiles (the stiffness 0 first pass and the smooth pass of `_edges`, the tracking and the
    profile reach): every offset equals the former implementation's bit for bit."""
    rng = np.random.default_rng(int(10 * stiffness + reach))
    for _ in range(20):
        prof_t, d, c_in, c_out, blur = _random_profiles(rng, reach, 400)
        offset = fit_edges(prof_t, d, c_in, c_out, blur, reach, stiffness)
        former = _former_fit_edges(prof_t, d, c_in, c_out, blur, reach, stiffness)
        assert offset.dtype == former.dtype
        np.testing.assert_array_equal(offset, former)


def test_profiles_are_read_at_the_former_maps_bit_for_bit():
    """`read_profiles` builds its remap coordinates per axis ((n, m) each, ~4× faster than one (n, m, 2) broadcast):
    the same float32 products and sums, so the same profiles as the former broadcast maps, bit for bit."""
    import cv2

    from usvs.imaging.profiles import contour_normals, profile_offsets, read_profiles

    rng = np.random.default_rng(2)
    image_db = (50.0 * rng.random((120, 100))).astype(np.float32)
    theta = np.linspace(0.0, 2.0 * np.pi, 150, endpoint=False)
    X = np.stack([50.0 + 30.0 * np.cos(theta), 60.0 + 40.0 * np.sin(theta)], axis=1) + rng.normal(0, 0.3, (150, 2))
    N = contour_normals(X)
    for reach in (3.0, 20.0):
        d = profile_offsets(reach)
        maps = X[:, None, :].astype(np.float32) + d[None, :, None] * N[:, None, :].astype(np.float32)  # former
        former = cv2.remap(image_db, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        assert np.array_equal(read_profiles(image_db, X, N, d).view(np.int32), former.view(np.int32))
