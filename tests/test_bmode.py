"""B-mode simulation: pixel convention, exact rasterisation, speckle physics (determinism, Rayleigh
statistics, coherent motion with the tissue, out-of-plane decorrelation), tissue-fixed speckle generated on
demand, the PSF against its beam model, specular echo, attenuation along the beam, shadowing, water, a
scanner-like TGC computed from the image only, presets and budgets."""

from __future__ import annotations

import inspect
from typing import NamedTuple

import numpy as np
import pytest
from matplotlib.path import Path
from scipy.spatial.transform import Rotation

from usvs import limits
from usvs.geometry import make_pose
from usvs.imaging import beam
from usvs.imaging.bmode import (
    ELEVATION_CUTOFF,
    BmodeParams,
    SpeckleField,
    depth_gain_db,
    envelope,
    inside_mask,
    log_compress,
    pixel_to_plane,
    pixel_to_probe,
    plane_to_pixel,
    probe_to_pixel,
    raw_envelope,
    render_bmode,
    tissue_speckle,
)
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.imaging.medium import CALCIFICATION, Inclusion, preset_frequency_mhz, scanner_defaults
from usvs.imaging.speckle import TissueSpeckle, affine_map, value_noise
from usvs.scene.schema import BMode

AXES = np.array([0.0056, 0.008, 0.0165])  # the paper's egg-shaped phantom, estimated (section IV-B)
SMALL = BmodeParams(width_px=120, depth_px=140)  # 24 × 28 mm: fast tests
CLEAN = BmodeParams(width_px=120, depth_px=140, noise_std=0.0, specular_scale=0.0, attenuation_db_cm_mhz=0.0,
                    tgc=False)
#: Soft tissue everywhere (no organ wall, no losses, no noise, no TGC), 24 × 28 mm.
TISSUE = BmodeParams(**{**scanner_defaults("soft_tissue", 0.024, 0.028), "noise_std": 0.0, "tgc": False,
                        "specular_scale": 0.0, "attenuation_db_cm_mhz": 0.0, "medium_attenuation_db_cm_mhz": 0.0,
                        "medium_echo_db": 0.0, "medium_texture_db": 0.0, "organ_texture_db": 0.0,
                        "pixel_size_m": 0.0002, "width_px": 120, "depth_px": 140})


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
    env = raw_envelope(None, OBLIQUE, SMALL, SpeckleField.for_ellipsoid(AXES, seed=1))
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
    5.57 dB), unit mean power (the rms is normalised row by row for the local PSF). Ten scatterers per
    −6 dB resolution cell, the usual criterion for fully developed speckle; the finite density lowers the
    SNR by a few hundredths."""
    section = cut(AXES, OBLIQUE)
    tissue = interior(inside_mask(section.contour, CLEAN), 4)
    dense = BmodeParams(**{**CLEAN.__dict__, "scatterers_per_cell": 10.0})
    snr, power, spread = [], [], []
    for seed in range(4):
        e = envelope(section, OBLIQUE, dense, tissue_speckle(dense, seed))[tissue]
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


def test_tissue_speckle_is_fixed_to_the_tissue_after_a_probe_translation():
    """Tissue everywhere (the on-demand field): the same tissue point shows the same speckle after an
    in-plane probe translation, over the whole image (organ-free medium), and only there. Laterally the
    speckle is identical; in depth the PSF and the scatterer thinning (`TissueSpeckle.slab`) change with
    depth, so it stays correlated but not identical (≈ 0.95 at 0.2 mm, ≈ 0.8 at 1 mm)."""
    p = TISSUE.pixel_size_m
    s0 = pose((0.2, -0.3, 0.4), (0.0, 0.014, 0.0))
    a = render_bmode(None, s0, TISSUE, tissue_speckle(TISSUE, 3))
    v, u = np.mgrid[10:TISSUE.depth_px - 15, 15:TISSUE.width_px - 10]
    for (du, dv), least in (((-6, 0), 0.999), ((0, 1), 0.9), ((-6, 5), 0.7)):
        b = render_bmode(None, translated(s0, (du * p, dv * p, 0.0)), TISSUE, tissue_speckle(TISSUE, 3))  # fresh
        assert correlation(a[v, u], b[v + dv, u + du]) > least, (du, dv)
        assert abs(correlation(a[v, u], b[v, u])) < 0.2
    assert 60 < a.mean() < 200  # tissue, not water


def test_on_demand_blocks_do_not_depend_on_the_cache_or_the_request_order():
    """A block's scatterers are a function of (seed, block index): a small pool that evicts, other
    requests first, or generating afresh gives the same scatterers; another seed gives others."""
    big = TissueSpeckle(5, 4e9)
    small = TissueSpeckle(5, 4e9, pool_elements=big.per_block * 40)
    affine = np.hstack([Rotation.from_rotvec((0.4, 0.1, -0.7)).as_matrix(), [[0.001], [0.002], [-0.0005]]])
    box = (-0.006, 0.006, 0.0, 0.01)
    for shift in (0.02, -0.03, 0.05):  # fill and churn the small pool elsewhere first
        small.slab(affine + np.array([[0, 0, 0, shift]] * 3), 0.001, box)
    P1, A1 = big.slab(affine, 0.001, box)
    P2, A2 = small.slab(affine, 0.001, box)
    o1, o2 = np.lexsort(P1), np.lexsort(P2)
    assert len(A1) > 500
    np.testing.assert_array_equal(P1[:, o1], P2[:, o2])
    np.testing.assert_array_equal(A1[o1], A2[o2])
    assert np.mean(np.abs(A1) ** 2) == pytest.approx(1.0, rel=0.1)
    density = len(A1) / (0.012 * 0.01 * 0.002)
    assert density == pytest.approx(big.density_per_m3, rel=0.1)
    P3, _ = TissueSpeckle(6, 4e9).slab(affine, 0.001, box)
    assert not np.array_equal(np.sort(P3[0]), np.sort(P1[0]))


def test_affine_map_in_blocks_equals_one_product():
    """The blocked map (single-threaded products) gives bit for bit the single product R·X + t."""
    rng = np.random.default_rng(4)
    points = rng.uniform(-0.05, 0.05, (3, 3 * 16384 + 17)).astype(np.float32)
    affine = np.hstack([Rotation.from_rotvec((0.3, -0.8, 0.2)).as_matrix() * 5000.0, [[40.0], [-3.0], [0.01]]])
    R, t = affine[:, :3].astype(np.float32), affine[:, 3:].astype(np.float32)
    np.testing.assert_array_equal(affine_map(affine, points), R @ points + t)


def test_value_noise_interpolates_the_hashed_lattice():
    """value_noise is the trilinear interpolation of the unit normals hashed from each node's own index: a
    reference that hashes the 8 corners of every point directly (no shared lattice) agrees."""
    from usvs.imaging.speckle import _uniform, block_keys

    rng = np.random.default_rng(5)
    q = rng.uniform(-0.03, 0.04, (500, 3))
    spacing = 0.006
    x = q / spacing
    base = np.floor(x).astype(np.int64)
    t = x - base
    expected = np.zeros(len(q))
    for corner in np.ndindex(2, 2, 2):
        u = _uniform(block_keys(9, base + np.array(corner)), 2)
        value = np.sqrt(-2.0 * np.log(u[:, 0])) * np.cos(2.0 * np.pi * u[:, 1])
        expected += value * np.prod(np.where(np.array(corner) == 1, t, 1.0 - t), axis=1)
    np.testing.assert_allclose(value_noise(9, q, spacing), expected * 1.5**1.5, rtol=1e-6, atol=1e-6)


def test_speckle_budget_refuses_before_allocating():
    """A request over the budget raises BudgetError (naming the field) before any block is generated."""
    field = TissueSpeckle(0, 4e10, max_elements=10_000_000)
    huge = (-1.0, 1.0, 0.0, 2.0)  # a 2 m × 2 m image
    with pytest.raises(limits.BudgetError) as info:
        field.slab(np.hstack([np.eye(3), np.zeros((3, 1))]), 0.001, huge)
    assert info.value.field == "imaging.bmode.frequency_mhz" and field.n_cached == 0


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
    # A weak lens focused at the sphere's centre: σ_e nearly constant over the rows compared (±3 mm).
    params = BmodeParams(**{**CLEAN.__dict__, "elevation_aperture_m": 0.002, "elevation_focus_m": 0.014})
    sphere = tissue_speckle(params, 3)
    sigma = float(beam.elevation_sigma_m(params, 0.014))
    s0 = pose((0.3, 0.2, 0.1), (0.0, 0.014, 0.0))
    s1 = translated(s0, (0.0, 0.0, widths * sigma))
    e0 = envelope(cut(axes, s0), s0, params, sphere) ** 2
    e1 = envelope(cut(axes, s1), s1, params, sphere) ** 2
    common = interior(inside_mask(cut(axes, s0).contour, params) & inside_mask(cut(axes, s1).contour, params), 3)
    common[:55] = common[85:] = False  # depths 11–17 mm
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

    echo = BmodeParams(width_px=120, depth_px=140, noise_std=0.0, attenuation_db_cm_mhz=0.0, tgc=False)
    assert ratio(echo) > 5.0
    assert 0.6 < ratio(CLEAN) < 1.6


def test_attenuation_slope_with_depth_before_tgc():
    """Tissue everywhere with α dB/cm/MHz: before TGC the mean intensity falls by 2·α·f dB per cm of
    depth (round trip), the PSF normalisation keeping it flat without attenuation."""
    params = BmodeParams(**{**TISSUE.__dict__, "frequency_mhz": 5.0, "medium_attenuation_db_cm_mhz": 0.7})
    field = tissue_speckle(params, 2)
    rows = slice(10, params.depth_px - 10)
    depth_cm = (np.arange(params.depth_px)[rows] + 0.5) * params.pixel_size_m * 100.0

    def slope(p: BmodeParams) -> float:
        I = np.mean(raw_envelope(None, pose(), p, field)[rows, 10:-10] ** 2, axis=1)
        return float(np.polyfit(depth_cm, 10.0 * np.log10(I), 1)[0])

    assert slope(params) == pytest.approx(-2.0 * 0.7 * 5.0, abs=0.8)  # −7 dB/cm
    assert abs(slope(BmodeParams(**{**params.__dict__, "medium_attenuation_db_cm_mhz": 0.0}))) < 0.8


def test_attenuation_inside_the_organ_follows_its_tissue_path():
    """Water around the organ: the loss is 2·α·f dB per cm of organ tissue above each pixel."""
    axes = np.array([0.005, 0.009, 0.005])  # tall section: 18 mm of tissue along the beam
    sMo = pose(centre=(0.0, 0.013, 0.0))
    section = cut(axes, sMo)
    raw = BmodeParams(width_px=120, depth_px=140, noise_std=0.0, specular_scale=0.0, tgc=False,
                      attenuation_db_cm_mhz=1.0)
    tissue = interior(inside_mask(section.contour, raw), 3)
    y = pixel_to_probe(np.stack(np.nonzero(tissue)[::-1], axis=1).astype(float), raw)
    central = np.abs(y[:, 0]) < 0.0015
    upper = central & (y[:, 1] < 0.008)
    lower = central & (y[:, 1] > 0.018)
    I = raw_envelope(section, sMo, raw, tissue_speckle(raw, 9))[tissue] ** 2
    path_cm = (y[:, 1] - (0.013 - 0.009)) * 100.0  # tissue path in the central columns
    expected_db = -2.0 * raw.attenuation_db_cm_mhz * raw.frequency_mhz * (path_cm[lower].mean() - path_cm[upper].mean())
    measured_db = 10 * np.log10(I[lower].mean() / I[upper].mean())
    assert measured_db == pytest.approx(expected_db, abs=1.5)  # ≈ −15 dB


def test_tgc_is_computed_from_the_image_only():
    """The displayed image is the log compression of the raw envelope with `depth_gain_db` of that envelope,
    a function of the envelope and the settings only (no section reaches it), invariant to any reshuffle of
    the columns; in attenuating tissue it flattens the mean level over depth."""
    assert list(inspect.signature(depth_gain_db).parameters) == ["env", "params"]
    params = BmodeParams(**{**TISSUE.__dict__, "frequency_mhz": 5.0, "medium_attenuation_db_cm_mhz": 0.7,
                            "tgc": True, "noise_std": 0.001})
    field = tissue_speckle(params, 4)
    section = cut(AXES, OBLIQUE)
    raw = raw_envelope(section, OBLIQUE, params, field, np.random.default_rng(1))
    gain = depth_gain_db(raw, params)
    image = render_bmode(section, OBLIQUE, params, field, np.random.default_rng(1))
    np.testing.assert_array_equal(image, log_compress(raw * (10.0 ** (gain / 20.0))[:, None], params))
    shuffled = raw[:, np.random.default_rng(2).permutation(raw.shape[1])]
    np.testing.assert_allclose(depth_gain_db(shuffled, params), gain, atol=1e-3)
    assert np.all(np.diff(gain) >= 0) and gain[-1] - gain[0] > 10.0
    level = np.mean(20.0 * np.log10(envelope(None, OBLIQUE, params, field)[10:-10, 10:-10]), axis=1)
    assert np.ptp(np.convolve(level, np.ones(10) / 10, mode="valid")) < 2.0
    manual = BmodeParams(**{**params.__dict__, "tgc_auto": False, "tgc_db_cm": 7.0})
    np.testing.assert_allclose(depth_gain_db(raw, manual), 7.0 * (np.arange(params.depth_px) + 0.5) * 0.02, atol=1e-4)


class _OnePoint:
    """A field of one unit scatterer at (x, y, 0) in {o} (duck-typed `slab`): the image is the PSF."""

    def __init__(self, x: float, y: float) -> None:
        self.seed, self.density_per_m3, self.cell_m, self.point = 0, 1e9, 1e-3, np.array([x, y, 0.0, 1.0])

    def slab(self, affine, half_thickness, box, region=None):
        return (np.asarray(affine, float) @ self.point)[:, None].astype(np.float32), np.ones(1, np.complex64)


def _fwhm(profile: np.ndarray, pixel_m: float) -> float:
    """−6 dB full width (metres) of an amplitude profile, interpolated."""
    above = np.flatnonzero(profile >= 0.5 * profile.max())
    i0, i1 = above[0], above[-1]
    left = i0 - (profile[i0] - 0.5 * profile.max()) / (profile[i0] - profile[i0 - 1])
    right = i1 + (profile[i1] - 0.5 * profile.max()) / (profile[i1] - profile[i1 + 1])
    return float((right - left) * pixel_m)


@pytest.mark.parametrize("frequency", [4.0, 8.0])
def test_point_spread_function_follows_the_beam_model(frequency):
    """A point scatterer's envelope: axial FWHM 2.355·σ_a = 0.441·λ/B, lateral 2.355·σ_l(y) (transmit
    focus × dynamic receive), on 20 µm pixels; both halve when the frequency doubles."""
    params = BmodeParams(width_px=200, depth_px=1100, pixel_size_m=2e-5, frequency_mhz=frequency, noise_std=0.0,
                         specular_scale=0.0, tgc=False, attenuation_db_cm_mhz=0.0, focus_m=0.02)
    depth = 0.02
    square = np.array([[-0.001, depth - 0.001], [0.001, depth - 0.001], [0.001, depth + 0.001],
                       [-0.001, depth + 0.001]])
    section = Cut(square, np.tile([0.0, 1.0, 0.0], (4, 1)))
    env = raw_envelope(section, np.eye(4), params, _OnePoint(0.0, depth))
    v, u = np.unravel_index(np.argmax(env), env.shape)
    p = params.pixel_size_m
    axial, lateral = _fwhm(env[:, u], p), _fwhm(env[v, :], p)
    expected_axial = 2.355 * float(beam.display_sigma(beam.axial_sigma_m(params), p))
    expected_lateral = 2.355 * float(beam.display_sigma(beam.lateral_sigma_m(params, depth), p))
    assert axial == pytest.approx(expected_axial, rel=0.05)
    assert lateral == pytest.approx(expected_lateral, rel=0.05)
    lam = params.sound_speed_m_s / (frequency * 1e6)
    assert beam.axial_sigma_m(params) * 2.355 == pytest.approx(0.441 * lam / params.bandwidth, rel=1e-3)
    double = BmodeParams(**{**params.__dict__, "frequency_mhz": 2 * frequency})
    assert beam.axial_sigma_m(double) == pytest.approx(beam.axial_sigma_m(params) / 2)
    assert beam.lateral_sigma_m(double, depth) == pytest.approx(beam.lateral_sigma_m(params, depth) / 2)
    assert beam.elevation_sigma_m(double, 0.018) == pytest.approx(beam.elevation_sigma_m(params, 0.018) / 2, rel=0.05)


def test_shadowing_darkens_what_lies_behind_a_normal_incidence_echo():
    axes = np.array([0.007, 0.007, 0.007])
    sMo = pose()
    section = cut(axes, sMo)
    sphere = tissue_speckle(CLEAN, 4)
    base = dict(width_px=120, depth_px=140, noise_std=0.0, attenuation_db_cm_mhz=0.0, tgc=False)
    plain = envelope(section, sMo, BmodeParams(**base, shadowing=False), sphere) ** 2
    shadowed = envelope(section, sMo, BmodeParams(**base, shadowing=True, shadow_strength=0.5), sphere) ** 2
    tissue = interior(inside_mask(section.contour, CLEAN), 4)
    H, W = CLEAN.shape
    centre_cols = np.zeros_like(tissue)
    centre_cols[:, W // 2 - 5:W // 2 + 5] = True
    # Below the top of the sphere: one crossing at normal incidence, half the intensity (+ R² ≈ 0.2 %).
    assert shadowed[tissue & centre_cols].mean() / plain[tissue & centre_cols].mean() == pytest.approx(0.5, abs=0.1)


def test_scanner_presets_follow_the_depth():
    """Like a scanner's exam preset: ≈ 3.5 MHz at 15 cm, 7.5 MHz at 5 cm; the scene section without fields
    images the probe's field of view (12 × 12 cm: 400 × 400 pixels of 0.3 mm at 4 MHz); set fields win."""
    assert [preset_frequency_mhz(d) for d in (0.15, 0.12, 0.05, 0.042)] == [3.5, 4.0, 7.5, 8.5]
    default = BMode().resolved(0.12, 0.12)
    assert (default.width_px, default.depth_px, default.pixel_size_m, default.frequency_mhz) == (400, 400, 3e-4, 4.0)
    assert default.medium_speckle and default.focus_m == pytest.approx(0.06)
    egg = BMode(preset="water_phantom", pixel_size_m=0.0002, frequency_mhz=7.5).resolved(0.036, 0.042)
    assert (egg.width_px, egg.depth_px, egg.frequency_mhz, egg.medium_speckle) == (180, 210, 7.5, False)
    fixed = BMode(width_px=100, depth_px=50).resolved(0.12, 0.12)
    assert fixed.shape == (50, 100)


def test_a_scene_image_follows_its_probe():
    """A B-mode scene without image fields images the probe's field of view with the preset for its depth:
    a 15 cm deep probe gets 3.5 MHz and 0.4 mm pixels; the field of view is the probe's."""
    from usvs.resources import SCENES_DIR
    from usvs.scene import load_scene

    scene = load_scene(SCENES_DIR / "tiny" / "ellipsoid_short.yaml",
                       {"imaging.mode": "bmode", "probe.image_width_m": 0.06, "probe.image_depth_m": 0.15})
    params = scene.bmode_params()
    assert (params.frequency_mhz, params.pixel_size_m, params.shape) == (3.5, 4e-4, (375, 150))
    assert scene.field_of_view_m == pytest.approx((0.06, 0.15))
    assert params.medium_speckle and params.focus_m == pytest.approx(0.075)


def test_every_loop_of_a_section_is_imaged_holes_included():
    """A section of several loops (a sequence of sections): each loop is organ, a hole inside a loop (a
    clockwise loop) is medium again: the even–odd rule over all loops, as `inside_mask` of each."""
    sMo = pose()
    outer, hole = cut(np.array([0.007, 0.007, 0.007]), sMo), cut(np.array([0.003, 0.003, 0.003]), sMo)
    other = cut(np.array([0.002, 0.002, 0.002]), translated(sMo, (0.0085, 0.009, 0.0)))
    hole = Cut(hole.contour[::-1], -hole.normals[::-1])
    params = BmodeParams(**{**CLEAN.__dict__, "shadowing": False})
    env = envelope([outer, hole, other], sMo, params, tissue_speckle(params, 1))
    ring = interior(inside_mask(outer.contour, params) & ~inside_mask(hole.contour, params), 2)
    inner = interior(inside_mask(hole.contour, params), 2)
    island = interior(inside_mask(other.contour, params), 2)
    assert np.mean(env[ring] ** 2) == pytest.approx(1.0, rel=0.2)
    assert np.mean(env[island] ** 2) == pytest.approx(1.0, rel=0.3)
    assert np.mean(env[inner] ** 2) < 1e-3  # water inside the hole


def test_inclusions_echo_attenuate_and_shadow_like_their_materials():
    """Other structures in tissue (before TGC): a vessel is anechoic and, attenuating less than the tissue,
    brightens what lies below it (enhancement); a calcification shadows what lies below it."""
    params = BmodeParams(**{**TISSUE.__dict__, "frequency_mhz": 5.0, "medium_attenuation_db_cm_mhz": 0.7,
                            "shadowing": True})
    field = tissue_speckle(params, 8)
    sMo = pose()
    vessel = cut(np.array([0.002, 0.002, 0.002]), translated(sMo, (-0.006, -0.008, 0.0)))  # 6 mm deep
    stone = cut(np.array([0.002, 0.002, 0.002]), translated(sMo, (0.006, -0.008, 0.0)))
    tall = Inclusion(echo_db=None, attenuation_db_cm_mhz=0.0, impedance_mrayl=1.45)  # no wall: the medium's Z
    env = raw_envelope(None, sMo, params, field, inclusions=[(vessel, tall), (stone, CALCIFICATION)])
    I = env**2
    u = lambda x: int(round(x / params.pixel_size_m + (params.width_px - 1) / 2))  # noqa: E731
    below = slice(60, 130)  # 12–26 mm deep
    lumen = interior(inside_mask(vessel.contour, params), 2)
    tissue_db = 10 * np.log10(I[below, u(-0.001):u(0.001)].mean())
    beside_db = 10 * np.log10(I[20:40, u(-0.001):u(0.001)].mean())  # the tissue at the lumen's depths
    assert 10 * np.log10(I[lumen].mean()) < beside_db - 20  # anechoic lumen (the PSF tails of the tissue)
    enhanced = 10 * np.log10(I[below, u(-0.007):u(-0.005)].mean())
    shadowed = 10 * np.log10(I[below, u(0.005):u(0.007)].mean())
    # 4 mm of lumen at 0 instead of 0.7 dB/cm/MHz at 5 MHz: +2.8 dB below it; the stone: −(R² and 5 dB/cm/MHz)
    chord_cm = (np.sqrt(3.0) + 2.0 * np.pi / 3.0) / 10.0  # mean chord of the 2 mm circle over the ±1 mm columns
    assert enhanced - tissue_db == pytest.approx(2.0 * 0.7 * 5.0 * chord_cm, abs=1.5)
    assert shadowed < tissue_db - 10


def test_scene_structures_are_imaged_and_only_in_bmode(tmp_path):
    """``imaging.structures``: a calcification beside the egg of bmode_short shows in the sensor's image (its
    bright wall), the contour is still the egg's; a geometric scene refuses structures (one line, the field)."""
    from usvs.geometry import inverse as inv
    from usvs.imaging.organs import build_organ_mesh
    from usvs.imaging.sensors import BmodeImaging
    from usvs.resources import SCENES_DIR
    from usvs.scene import SceneError, load_scene

    path = SCENES_DIR / "tiny" / "bmode_short.yaml"
    plain = load_scene(path)
    oMs = plain.desired.pose.matrix()
    centre = (oMs @ [0.012, 0.008, 0.0, 1.0])[:3]  # in the desired image, beside the egg
    stone = {"shape": "sphere", "radius_m": 0.002, "material": "calcification",
             "pose": {"position_m": [float(c) for c in centre]}}
    scene = load_scene(path, {"imaging.structures": [stone]})
    mesh = build_organ_mesh(scene.organ)
    images = [BmodeImaging.from_scene(sc, mesh, np.random.default_rng(0), False).observe(inv(oMs))
              for sc in (plain, scene)]
    params = scene.bmode_params()
    u, v = probe_to_pixel(np.array([0.012, 0.008]), params).round().astype(int)
    patch = (slice(v - 8, v + 8), slice(u - 8, u + 8))
    assert images[1].image[patch].max() > 200 and images[0].image[patch].max() < 100
    # The stone's bright wall pulls the egg's contour ~0.2–0.3 mm (0.4 mm pixels; 0.20–0.27 mm over noise seeds 0–5);
    # a contour leaking into the stone (12.6 mm², 16 mm from the egg's 234 mm² section) would move it ~0.8 mm: the
    # bound lies between the two.
    np.testing.assert_allclose(images[1].contour.mean(axis=0), images[0].contour.mean(axis=0), atol=4.5e-4)
    with pytest.raises(SceneError) as info:
        load_scene(SCENES_DIR / "tiny" / "ellipsoid_short.yaml", {"imaging.structures": [stone]})
    assert info.value.field == "imaging.structures"


def test_params_are_validated():
    with pytest.raises(ValueError, match="pixel_size_m"):
        BmodeParams(pixel_size_m=0.0)
    with pytest.raises(ValueError, match="shadow_strength"):
        BmodeParams(shadow_strength=1.0)
    with pytest.raises(ValueError, match="bounds_m"):
        SpeckleField(0, [[0, 0, 0], [0, 1, 1]])
    with pytest.raises(ValueError, match="frequency_mhz"):
        BmodeParams(frequency_mhz=0.1)
    with pytest.raises(ValueError, match="density_per_m3"):
        TissueSpeckle(0, 0.0)
