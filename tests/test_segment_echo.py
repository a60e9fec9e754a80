"""The edge model's specular-echo term (`usvs.imaging.profiles.edge_sse` with ``echo``) on straight walls of known
position rendered by the real image model (`usvs.imaging.bmode.render_bmode`, soft tissue): bands of organ whose
walls are oblique to the beam, or along it."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from usvs.imaging.bmode import pixel_to_probe, render_bmode, tissue_speckle
from usvs.imaging.profiles import (
    BAND_GAP_PX,
    BAND_WIDTH_PX,
    ECHO_SMOOTHING_PX,
    PROFILE_STEP_PX,
    band_means,
    blurred_step,
    boundary_echo,
    circular_smooth,
    fit_edges,
    profile_offsets,
    psf_sigma_px,
    read_profiles,
)
from usvs.imaging.section import Section
from usvs.imaging.segment import SegmentParams
from usvs.scene.schema import BMode

PARAMS = BMode().resolved(0.06, 0.06)  # the default soft-tissue preset, 6 × 6 cm
SEGMENT = SegmentParams()


def _band(origin: np.ndarray, n: np.ndarray, width_px: float) -> Section:
    """A band of organ `width_px` wide from `origin` along the unit normal n (pixels), far longer than the image."""
    t, long = np.array([-n[1], n[0]]), 2.0 * max(PARAMS.shape)
    far = origin + width_px * n
    uv = np.array([origin - long * t, origin + long * t, far + long * t, far - long * t])
    xy = pixel_to_probe(uv, PARAMS)
    if np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]) < 0:
        xy = xy[::-1]
    d = np.roll(xy, -1, axis=0) - xy
    normals = np.stack([d[:, 1], -d[:, 0], np.zeros(4)], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    area = abs(0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]))
    return Section(xy, normals, np.zeros(4, int), area, 1, None)


@lru_cache(maxsize=4)
def _walls(angle_deg: float, seed: int) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """The dB image of bands 30 px wide every 70 px, their normal at angle_deg from the image's u axis, and their
    walls' points (pixels, every spacing_px, 12 px clear of the border) with the outward normals."""
    H, W = PARAMS.shape
    n = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    t = np.array([-n[1], n[0]])
    shift = np.random.default_rng(seed).uniform(0.0, 1.0)
    bands, walls = [], []
    for k in range(-4, 5):
        origin = np.array([0.5 * W, 0.5 * H]) + (70.0 * k + shift) * n
        bands.append(_band(origin, n, 30.0))
        for start, out in ((origin + 30.0 * n, n), (origin, -n)):
            X = start + np.arange(-W, W, SEGMENT.spacing_px)[:, None] * t
            X = X[np.all((X > 12.0) & (X < np.array([W, H]) - 13.0), axis=1)]
            if len(X) > 60:
                walls.append((X, np.repeat(out[None], len(X), axis=0)))
    image = render_bmode(bands, np.eye(4), PARAMS, tissue_speckle(PARAMS, seed), np.random.default_rng(seed))
    return image.astype(np.float32) * np.float32(PARAMS.dynamic_range_db / 255.0), walls


def _offsets(image_db: np.ndarray, X: np.ndarray, N: np.ndarray, with_echo: bool) -> np.ndarray:
    """The edge offsets (pixels along N, + outwards) of the profiles across the wall X (its true position)."""
    d = profile_offsets(SEGMENT.track_px)
    sigma_pts = SEGMENT.tangential_px / SEGMENT.spacing_px
    prof = circular_smooth(read_profiles(image_db, X, N, d), sigma_pts)
    c_in, c_out = band_means(prof, d, np.zeros(len(X), np.float32), BAND_GAP_PX, BAND_WIDTH_PX, 8.0 * sigma_pts)
    sigma = psf_sigma_px(X, N, PARAMS)
    echo = boundary_echo(sigma, PROFILE_STEP_PX, N) if with_echo else None
    return fit_edges(np.ascontiguousarray(prof.T), d, c_in, c_out, blurred_step(sigma, PROFILE_STEP_PX),
                     SEGMENT.track_px, SEGMENT.stiffness, echo, ECHO_SMOOTHING_PX / SEGMENT.spacing_px)[15:-15]


def _bias(angle_deg: float, with_echo: bool) -> float:
    """Mean edge offset (pixels) over the walls of two images (seeds 0, 1)."""
    return float(np.mean(np.concatenate([_offsets(image_db, X, N, with_echo)
                                         for seed in (0, 1) for image_db, walls in [_walls(angle_deg, seed)]
                                         for X, N in walls])))


def test_walls_oblique_to_the_beam_the_echo_term_takes_out_most_of_the_outward_pull():
    """Walls at 30° from along the beam echo under `SegmentParams.echo_db` (no echo peak) but a step-only fit
    puts them ~0.9 px outwards; with the echo term the edge is within 0.6 px and under 0.6 of the step-only bias."""
    step_only, with_echo = _bias(30.0, False), _bias(30.0, True)
    assert step_only > 0.6
    assert abs(with_echo) < 0.6 and abs(with_echo) < 0.6 * step_only


@pytest.mark.parametrize("angle_deg", [0.0, 180.0])
def test_walls_along_the_beam_get_no_echo_term_and_sit_on_the_true_edge(angle_deg):
    """A wall along the beam sends no echo back: the offsets are the step-only fit's, bit for bit, within 0.2 px."""
    image_db, walls = _walls(angle_deg, 0)
    for X, N in walls:
        assert np.array_equal(_offsets(image_db, X, N, True), _offsets(image_db, X, N, False))
    assert abs(_bias(angle_deg, True)) < 0.2
