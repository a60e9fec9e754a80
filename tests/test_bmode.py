"""B-mode simulation: pixel convention, exact rasterisation, speckle physics (determinism, Rayleigh
statistics, coherent motion with the tissue, out-of-plane decorrelation), specular echo,
attenuation, shadowing, water."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest
from matplotlib.path import Path
from scipy.spatial.transform import Rotation

from usvs.geometry import make_pose
from usvs.imaging.bmode import (
    ELEVATION_CUTOFF,
    BmodeParams,
    SpeckleField,
    envelope,
    inside_mask,
    pixel_to_plane,
    pixel_to_probe,
    plane_to_pixel,
    probe_to_pixel,
    render_bmode,
)
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals

AXES = np.array([0.0056, 0.008, 0.0165])  # the paper's egg-shaped phantom, estimated (section IV-B)
SMALL = BmodeParams(width_px=120, depth_px=140)  # 24 × 28 mm: fast tests
CLEAN = BmodeParams(width_px=120, depth_px=140, noise_std=0.0, boundary_echo=0.0,
                    attenuation_db_cm_mhz=0.0)


class Cut(NamedTuple):
    """The exact ellipse section as the loop's `usvs.imaging.section.Section` would give it."""

    contour: np.ndarray
    normals: np.ndarray


def cut(axes, sMo: np.ndarray, n: int = 400) -> Cut:
    ell = exact_section(axes, sMo)
    assert ell is not None
    P = ellipse_polygon(ell, n)
    return Cut(P, section_normals(axes, sMo, P))


def pose(rotvec=(0.0, 0.0, 0.0), centre=(0.0, 0.014, 0.0)) -> np.ndarray:
    """sMo with the organ centre at `centre` in {s} (metres) and orientation θu = rotvec."""
    return make_pose(Rotation.from_rotvec(rotvec).as_matrix(), centre)


def translated(sMo: np.ndarray, delta) -> np.ndarray:
    """The organ moved by delta (3,) metres in {s}."""
    return make_pose(None, delta) @ sMo


def interior(mask: np.ndarray, margin: int) -> np.ndarray:
    """Pixels at least `margin` pixels inside the mask (square erosion)."""
    out = mask.copy()
    for axis in (0, 1):
        for shift in range(1, margin + 1):
            out &= np.roll(mask, shift, axis) & np.roll(mask, -shift, axis)
    return out


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    a = a.astype(float) - a.mean()
    b = b.astype(float) - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


@pytest.fixture(scope="module")
def field() -> SpeckleField:
    return SpeckleField.for_ellipsoid(AXES, seed=11)


OBLIQUE = pose((0.5, -0.4, 0.9))


def test_pixel_convention_round_trips():
    p, W, H = SMALL.pixel_size_m, SMALL.width_px, SMALL.depth_px
    corners = pixel_to_probe(np.array([[0.0, 0.0], [W - 1.0, H - 1.0]]), SMALL)
    np.testing.assert_allclose(corners, [[-(W - 1) / 2 * p, p / 2], [(W - 1) / 2 * p, (H - 0.5) * p]])
    xy = np.random.default_rng(0).uniform(-0.01, 0.02, (50, 2))
    np.testing.assert_allclose(pixel_to_probe(probe_to_pixel(xy, SMALL), SMALL), xy, atol=1e-15)
    # the (u, v) form is the same convention: scalars and broadcast arrays, fractional pixels
    x, y = pixel_to_plane(-0.5, np.array([-0.5, H - 0.5]), W, p)
    np.testing.assert_allclose(x, -W / 2 * p)
    np.testing.assert_allclose(y, [0.0, H * p])
    uv = np.random.default_rng(1).uniform(-1.0, W, (50, 2))
    assert np.array_equal(np.stack(pixel_to_plane(uv[:, 0], uv[:, 1], W, p), axis=-1), pixel_to_probe(uv, SMALL))
    np.testing.assert_allclose(np.stack(plane_to_pixel(*pixel_to_plane(uv[:, 0], uv[:, 1], W, p), W, p), -1), uv,
                               atol=1e-12)


def test_inside_mask_is_exact_on_pixel_centres():
    section = cut(AXES, OBLIQUE)
    H, W = SMALL.shape
    v, u = np.mgrid[0:H, 0:W]
    centres = pixel_to_probe(np.stack([u.ravel(), v.ravel()], axis=1), SMALL)
    expected = Path(section.contour).contains_points(centres).reshape(H, W)
    mask = inside_mask(section.contour, SMALL)
    assert mask.sum() > 1000
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_array_equal(inside_mask(section.contour[::-1], SMALL), expected)


def test_image_shape_and_water_only_image():
    image = render_bmode(None, OBLIQUE, SMALL, SpeckleField.for_ellipsoid(AXES, seed=1))
    assert image.shape == (SMALL.depth_px, SMALL.width_px) and image.dtype == np.uint8
    assert image.mean() < 20  # anechoic water: only electronic noise, near black
    env = envelope(None, OBLIQUE, SMALL, SpeckleField.for_ellipsoid(AXES, seed=1))
    # Electronic noise rms (tissue-rms units) as specified, away from the zero-padded borders.
    assert np.sqrt(np.mean(env[10:-10, 10:-10] ** 2)) == pytest.approx(SMALL.noise_std, rel=0.15)
    silent = BmodeParams(width_px=120, depth_px=140, noise_std=0.0)
    assert not render_bmode(None, OBLIQUE, silent, SpeckleField.for_ellipsoid(AXES, seed=1)).any()


def test_speckle_is_deterministic_per_seed(field):
    section = cut(AXES, OBLIQUE)
    a = render_bmode(section, OBLIQUE, SMALL, field)
    b = render_bmode(section, OBLIQUE, SMALL, SpeckleField.for_ellipsoid(AXES, seed=11))
    np.testing.assert_array_equal(a, b)
    c = render_bmode(section, OBLIQUE, SMALL, SpeckleField.for_ellipsoid(AXES, seed=12))
    tissue = interior(inside_mask(section.contour, SMALL), 3)
    assert abs(correlation(a[tissue], c[tissue])) < 0.15  # another tissue, other speckle
    assert abs(float(a[tissue].mean()) - float(c[tissue].mean())) < 8  # same statistics


def test_fully_developed_speckle_is_rayleigh():
    """Envelope statistics inside tissue: Rayleigh (SNR mean/std = 1.913, log-compressed spread
    5.57 dB), unit mean power. 40 scatterers/mm³ is about 12 per −6 dB resolution cell, the usual
    criterion for fully developed speckle; the finite density lowers the SNR by a few hundredths."""
    section = cut(AXES, OBLIQUE)
    tissue = interior(inside_mask(section.contour, CLEAN), 4)
    snr, power, spread = [], [], []
    for seed in range(4):
        e = envelope(section, OBLIQUE, CLEAN, SpeckleField.for_ellipsoid(AXES, seed=seed))[tissue]
        snr.append(e.mean() / e.std())
        power.append(np.mean(e**2))
        spread.append(np.std(20 * np.log10(e)))
    assert tissue.sum() > 2000
    assert np.mean(snr) == pytest.approx(np.sqrt(np.pi / (4 - np.pi)), abs=0.1)
    assert np.mean(power) == pytest.approx(1.0, rel=0.15)  # unit tissue rms by construction
    assert np.mean(spread) == pytest.approx(5.57, abs=0.35)


def test_speckle_moves_with_the_tissue(field):
    """An in-plane translation by whole pixels moves the speckle by the same pixels."""
    p = SMALL.pixel_size_m
    s0 = OBLIQUE
    s1 = translated(s0, (4 * p, -3 * p, 0.0))
    a = render_bmode(cut(AXES, s0), s0, SMALL, field)
    b = render_bmode(cut(AXES, s1), s1, SMALL, field)
    tissue = interior(inside_mask(cut(AXES, s0).contour, SMALL), 3)
    v, u = np.nonzero(tissue)
    moved = correlation(a[v, u], b[v - 3, u + 4])
    fixed = correlation(a[v, u], b[v, u])
    assert moved > 0.95
    assert fixed < 0.3


def _elevation_correlation(delta: float, sigma: float) -> float:
    """Intensity correlation |ρ|² of two planes delta apart for the truncated Gaussian elevation
    profile h(z) = exp(−z²/2σ²), |z| < ELEVATION_CUTOFF·σ."""
    z = np.linspace(-ELEVATION_CUTOFF * sigma, ELEVATION_CUTOFF * sigma, 4001)
    h = np.exp(-0.5 * (z / sigma) ** 2)
    h_shift = np.where(np.abs(z - delta) < ELEVATION_CUTOFF * sigma, np.exp(-0.5 * ((z - delta) / sigma) ** 2), 0)
    return float((np.sum(h * h_shift) / np.sum(h * h)) ** 2)


@pytest.mark.parametrize("widths", [0.25, 1.0, 3.0])
def test_speckle_decorrelates_out_of_plane(widths):
    """Moving the plane along its normal by Δz changes the slab of scatterers: the speckle intensity
    correlation follows the elevation beam profile, ≈ exp(−Δz²/2σ_e²)."""
    axes = np.array([0.009, 0.009, 0.009])
    sphere = SpeckleField.for_ellipsoid(axes, seed=3)
    sigma = CLEAN.psf_elevation_m
    s0 = pose((0.3, 0.2, 0.1), (0.0, 0.014, 0.0))
    s1 = translated(s0, (0.0, 0.0, widths * sigma))
    e0 = envelope(cut(axes, s0), s0, CLEAN, sphere) ** 2
    e1 = envelope(cut(axes, s1), s1, CLEAN, sphere) ** 2
    common = interior(inside_mask(cut(axes, s0).contour, CLEAN) & inside_mask(cut(axes, s1).contour, CLEAN), 3)
    rho = correlation(e0[common], e1[common])
    assert rho == pytest.approx(_elevation_correlation(widths * sigma, sigma), abs=0.1)
    if widths >= 3.0:
        assert rho < 0.1


def test_boundary_echo_is_specular(field):
    """The surface echo is strong where the surface faces the beam (top, bottom) and weak at grazing
    incidence (sides); without it, top and sides look alike."""
    axes = np.array([0.007, 0.007, 0.007])
    sMo = pose()
    section = cut(axes, sMo)
    sphere = SpeckleField.for_ellipsoid(axes, seed=5)
    H, W = CLEAN.shape
    v, u = np.mgrid[0:H, 0:W]
    xy = pixel_to_probe(np.stack([u.ravel(), v.ravel()], axis=1), CLEAN)
    rel = xy - np.array([0.0, 0.014])
    on_rim = np.abs(np.hypot(rel[:, 0], rel[:, 1]) - 0.007) < 0.7 * CLEAN.pixel_size_m
    angle = np.degrees(np.arctan2(np.abs(rel[:, 1]), np.abs(rel[:, 0])))
    top_bottom, sides = on_rim & (angle > 70), on_rim & (angle < 20)

    def ratio(params: BmodeParams) -> float:
        I = (envelope(section, sMo, params, sphere) ** 2).ravel()
        return float(I[top_bottom].mean() / I[sides].mean())

    echo = BmodeParams(width_px=120, depth_px=140, noise_std=0.0, attenuation_db_cm_mhz=0.0)
    assert ratio(echo) > 5.0
    assert 0.6 < ratio(CLEAN) < 1.6


def test_attenuation_and_tgc():
    """Without TGC the tissue darkens with depth at 2·α·f dB per cm of tissue path; TGC restores
    the mean brightness with depth."""
    axes = np.array([0.005, 0.009, 0.005])  # tall section: 18 mm of tissue along the beam
    sMo = pose(centre=(0.0, 0.013, 0.0))
    section = cut(axes, sMo)
    sphere = SpeckleField.for_ellipsoid(axes, seed=9)
    raw = BmodeParams(width_px=120, depth_px=140, noise_std=0.0, boundary_echo=0.0, tgc=False,
                      attenuation_db_cm_mhz=1.0)
    tissue = interior(inside_mask(section.contour, raw), 3)
    y = pixel_to_probe(np.stack(np.nonzero(tissue)[::-1], axis=1).astype(float), raw)
    u = np.nonzero(tissue)[1]
    central = np.abs(y[:, 0]) < 0.0015
    upper = central & (y[:, 1] < 0.008)
    lower = central & (y[:, 1] > 0.018)
    I = envelope(section, sMo, raw, sphere)[tissue] ** 2
    path_cm = (y[:, 1] - (0.013 - 0.009)) * 100.0  # tissue path in the central columns
    expected_db = -2.0 * raw.attenuation_db_cm_mhz * raw.frequency_mhz * (path_cm[lower].mean() - path_cm[upper].mean())
    measured_db = 10 * np.log10(I[lower].mean() / I[upper].mean())
    assert measured_db == pytest.approx(expected_db, abs=1.5)  # ≈ −15 dB
    with_tgc = envelope(section, sMo, BmodeParams(**{**raw.__dict__, "tgc": True}), sphere)[tissue] ** 2
    assert abs(10 * np.log10(with_tgc[lower].mean() / with_tgc[upper].mean())) < 0.3 * abs(expected_db)
    assert u.size == I.size


def test_shadowing_darkens_what_lies_behind_a_normal_incidence_echo():
    axes = np.array([0.007, 0.007, 0.007])
    sMo = pose()
    section = cut(axes, sMo)
    sphere = SpeckleField.for_ellipsoid(axes, seed=4)
    base = dict(width_px=120, depth_px=140, noise_std=0.0, attenuation_db_cm_mhz=0.0)
    plain = envelope(section, sMo, BmodeParams(**base), sphere) ** 2
    shadowed = envelope(section, sMo, BmodeParams(**base, shadowing=True, shadow_strength=0.5), sphere) ** 2
    tissue = interior(inside_mask(section.contour, CLEAN), 4)
    H, W = CLEAN.shape
    centre_cols = np.zeros_like(tissue)
    centre_cols[:, W // 2 - 5:W // 2 + 5] = True
    # Below the top of the sphere: one crossing at normal incidence, half the intensity.
    assert shadowed[tissue & centre_cols].mean() / plain[tissue & centre_cols].mean() == pytest.approx(0.5, abs=0.1)


def test_params_are_validated():
    with pytest.raises(ValueError, match="pixel_size_m"):
        BmodeParams(pixel_size_m=0.0)
    with pytest.raises(ValueError, match="shadow_strength"):
        BmodeParams(shadow_strength=1.0)
    with pytest.raises(ValueError, match="bounds_m"):
        SpeckleField(0, [[0, 0, 0], [0, 1, 1]])
