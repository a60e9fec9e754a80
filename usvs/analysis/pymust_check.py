"""The B-mode model checked against a physical simulator: PyMUST's SIMUS (Garcia's MUST toolbox, 2-D).

Both models image the same targets with the same linear probe and transmit (`ScanSetup`, PyMUST's
``L11-5v`` by default: 7.6 MHz, 0.3 mm pitch, 77 % bandwidth):

- point scatterers at 1.5, 3 and 4.5 cm depth: the −6 dB FWHM of the envelope, lateral (through the
  peak row) and axial (through the peak column);
- a speckle region at the transmit focus: envelope SNR mean/std (Rayleigh: 1.91) and the speckle cell,
  the half-maximum widths of the envelope's autocovariance, lateral and axial.

PyMUST side (physics): a line-by-line scan, as on a scanner. Each image line is a focused transmit of
the active sub-aperture (`ScanSetup.elements` elements, focus at `focus_m` on the line) and a
delay-and-sum receive (`pymust.dasmtx`, dynamic focusing at f-number `rx_fnumber`, within the same
sub-aperture) of the SIMUS RF, I/Q-demodulated by `pymust.rf2iq`. The array is uniform, so the line at
lateral position x is the centred line of the medium shifted by −x: every line uses the same transmit delays and
the same receive beamforming. SIMUS runs in 2-D (no elevation: the 3-D SIMUS is not ported), without attenuation.
Two speed-ups: SIMUS's spectra are taken at a coarser frequency step (the RF
is periodic in time with period 1/df; the step keeps that period ≥ 1.25 × the echo window, which is
then synthesised from the spectra, `_rf_window`: exact), and each speckle line only simulates the
scatterers within `speckle_beam_m` of it (0.6 % rms change of the envelope at 1.2 mm, docs/validation.md).

usvs side (`usvs.imaging.bmode`, public API only): `envelope` of a section (a rectangle; no wall echo,
noise, attenuation, texture or TGC) with the same transmit set through the model's fields (`usvs_transmit`:
frequency, aperture, focus, transmit and receive F-numbers); a point scatterer is a `SpeckleField` of one
cell of side 2 µm holding one scatterer, the speckle the scene's own tissue (`tissue_speckle`).

Distances in metres in the image plane: x lateral (PyMUST x, usvs {s} x), z depth (PyMUST z, usvs
{s} y). Envelopes are in arbitrary units (each image is normalised to its own peak or mean).
"""

from __future__ import annotations

import hashlib
import json
import logging
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from usvs.analysis.bmode_study import Cut
from usvs.imaging import bmode
from usvs.imaging.bmode import BmodeParams, SpeckleField, envelope

#: Envelope SNR (mean/std) of fully developed speckle: √(π/(4 − π)).
RAYLEIGH_SNR = float(np.sqrt(np.pi / (4.0 - np.pi)))
#: SIMUS's RF period 1/df is kept ≥ PERIOD_MARGIN × the echo window (`_rf_window`).
PERIOD_MARGIN = 1.25
#: Goal of the check: usvs's widths within this fraction of PyMUST's.
GOAL = 0.20


@dataclass(frozen=True)
class ScanSetup:
    """One linear probe and transmit, and the sampling of the check (metres unless named).

    The transmit is focused at `focus_m` by the `elements` central elements (the active sub-aperture,
    also the largest receive aperture); the receive is dynamic at f-number `rx_fnumber`.
    """

    probe: str = "L11-5v"
    elements: int = 64
    focus_m: float = 0.03
    rx_fnumber: float = 1.5
    tx_cycles: float = 1.0
    depths_m: tuple[float, ...] = (0.015, 0.03, 0.045)
    line_step_m: float = 5e-5  # lateral step of the point images
    half_width_m: float = 1.5e-3  # lateral half-width of the point images
    half_depth_m: float = 1.0e-3  # axial half-height of the point images
    sample_step_m: float = 2e-5  # axial step of the PyMUST images
    speckle_centre_m: float = 0.03
    speckle_half_width_m: float = 3e-3
    speckle_half_depth_m: float = 1.5e-3
    speckle_line_step_m: float = 1e-4
    speckle_density_per_mm2: float = 300.0  # PyMUST's 2-D scatterers
    speckle_beam_m: float = 1.2e-3  # lateral reach of the scatterers simulated per speckle line
    pixel_size_m: float = 2.5e-5  # usvs pixel side in the check


class Image(NamedTuple):
    """An envelope image (nz, nx) sampled at lateral positions x (nx,) and depths z (nz,), metres."""

    env: np.ndarray
    x: np.ndarray
    z: np.ndarray


# ----------------------------------------------------------------------------------------------
# PyMUST side


def _pymust():
    """The pymust module, or ImportError naming the optional extra."""
    try:
        import pymust
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("the PyMUST check needs pymust: pip install 'usvs[validate]'") from err
    return pymust


@contextmanager
def _quiet():
    """Silence PyMUST's warnings (its FrequencyStep warning is a broken logging call)."""
    logging.disable(logging.WARNING)
    try:
        yield
    finally:
        logging.disable(logging.NOTSET)


class Probe(NamedTuple):
    """PyMUST's parameters of the active sub-aperture and the transmit delays (1, elements) in s."""

    param: object
    delays: np.ndarray


def pymust_probe(setup: ScanSetup) -> Probe:
    """PyMUST's `getparam(setup.probe)` reduced to the active sub-aperture, its focused transmit delays."""
    pm = _pymust()
    param = pm.getparam(setup.probe)
    param.Nelements = int(setup.elements)
    param.fs = 4.0 * param.fc
    param.fnumber = float(setup.rx_fnumber)
    param.TXnow = float(setup.tx_cycles)
    param.c = 1540.0
    return Probe(param, pm.txdelay(0.0, float(setup.focus_m), param))


def _echo_window(probe: Probe, xs: np.ndarray, zs: np.ndarray) -> tuple[float, float, float]:
    """(t_lo, t_hi, pulse) in s: the times where the echoes of scatterers (xs, zs) reach the array."""
    param = probe.param
    _, tp = _pymust().getpulse(param, 2)
    pulse = float(tp[-1])
    edge = 0.5 * (param.Nelements - 1) * param.pitch  # outermost element centre
    far = np.hypot(np.max(np.abs(xs)) + edge, np.max(zs))  # longest element–scatterer path
    t_lo = 2.0 * float(np.min(zs)) / param.c - pulse
    t_hi = 2.0 * far / param.c + float(np.nanmax(probe.delays)) + 2.0 * pulse
    return max(t_lo, 0.0), t_hi, pulse


def _rf_window(probe: Probe, xs: np.ndarray, zs: np.ndarray, rc: np.ndarray) -> tuple[np.ndarray, float]:
    """SIMUS RF (nt, elements) of scatterers (xs, zs, rc) on the echo window, and its start time t0 (s).

    SIMUS's RF is the inverse FFT of its spectra S_k (frequencies f_k = k·df in [0, 2 fc]):
    RF(t) = Re Σ_k conj(S_k) e^{2iπ f_k t} (up to a constant), periodic in t with period 1/df. The
    frequency step is made as coarse as keeps 1/df ≥ PERIOD_MARGIN × the echo window, and RF is synthesised on
    that window only (the same signal as SIMUS's own RF, checked by `tests/test_pymust_check.py`).
    """
    pm, param = _pymust(), probe.param
    t_lo, t_hi, pulse = _echo_window(probe, xs, zs)
    edge = 0.5 * (param.Nelements - 1) * param.pitch  # outermost element centre
    far = np.sqrt(np.max((np.abs(xs) + edge) ** 2 + zs**2))  # SIMUS's own maxD, which sets its default step
    default_period = 2.0 * (2.0 * (far + pulse * param.c) / param.c + float(np.nanmax(probe.delays)))
    options = pm.utils.Options()
    options.ElementSplitting = 1
    options.dBThresh = -40
    options.WaitBar = False
    options.FrequencyStep = max(1.0, np.floor(default_period / (PERIOD_MARGIN * (t_hi - t_lo))))
    with _quiet():
        _, spectra = pm.simus(xs.reshape(1, -1), zs.reshape(1, -1), rc.reshape(1, -1), probe.delays, param, options)
    df = 2.0 * param.fc / (spectra.shape[0] - 1)
    if 1.0 / df < t_hi - t_lo:
        raise RuntimeError(f"SIMUS period {1e6 / df:.1f} µs shorter than the echo window {1e6 * (t_hi - t_lo):.1f} µs")
    keep = np.flatnonzero(np.abs(spectra).sum(axis=1) > 0)
    first = int(np.floor(t_lo * param.fs))  # on SIMUS's own time grid n / fs
    t = (first + np.arange(int(np.ceil(t_hi * param.fs)) - first)) / param.fs
    phasor = np.exp(2j * np.pi * np.outer(t, keep * df))
    return np.real(phasor @ np.conj(spectra[keep])).astype(float), float(t[0])


def pymust_line(probe: Probe, xs: np.ndarray, zs: np.ndarray, rc: np.ndarray, z_line: np.ndarray) -> np.ndarray:
    """Complex I/Q (nz,) of the centred image line x = 0 at depths z_line: SIMUS RF → rf2iq → DAS."""
    pm = _pymust()
    rf, t0 = _rf_window(probe, xs, zs, rc)
    param = probe.param
    param.t0 = np.array([t0])
    iq = pm.rf2iq(rf, param)
    das = pm.dasmtx(1j * np.array(iq.shape), np.zeros((len(z_line), 1)), z_line.reshape(-1, 1), probe.delays, param)
    return das @ iq.flatten(order="F")


def pymust_point(setup: ScanSetup, depth_m: float, probe: Probe | None = None) -> Image:
    """PyMUST envelope of one point scatterer at (0, depth_m): line x images the point at (−x, depth)."""
    probe = probe or pymust_probe(setup)
    x = _grid(setup.half_width_m, setup.line_step_m)
    z = depth_m + _grid(setup.half_depth_m, setup.sample_step_m)
    env = np.empty((len(z), len(x)))
    for j, xj in enumerate(x):
        env[:, j] = np.abs(pymust_line(probe, np.array([-xj]), np.array([depth_m]), np.ones(1), z))
    return Image(env, x, z)


def pymust_speckle(setup: ScanSetup, seed: int = 0, probe: Probe | None = None) -> Image:
    """PyMUST envelope of a 2-D speckle phantom (uniform scatterers, Gaussian reflection coefficients)
    around (0, speckle_centre_m); each line simulates the scatterers within `speckle_beam_m` of it."""
    probe = probe or pymust_probe(setup)
    x = _grid(setup.speckle_half_width_m, setup.speckle_line_step_m)
    z = setup.speckle_centre_m + _grid(setup.speckle_half_depth_m, setup.sample_step_m)
    pad = 10.0 * setup.sample_step_m + 3e-4  # axial reach of the pulse beyond the region
    box_x = setup.speckle_half_width_m + setup.speckle_beam_m
    box_z = setup.speckle_half_depth_m + pad
    rng = np.random.default_rng(seed)
    n = rng.poisson(setup.speckle_density_per_mm2 * (2e3 * box_x) * (2e3 * box_z))
    xs = rng.uniform(-box_x, box_x, n)
    zs = setup.speckle_centre_m + rng.uniform(-box_z, box_z, n)
    rc = rng.standard_normal(n)
    env = np.empty((len(z), len(x)))
    for j, xj in enumerate(x):
        near = np.abs(xs - xj) < setup.speckle_beam_m
        env[:, j] = np.abs(pymust_line(probe, xs[near] - xj, zs[near], rc[near], z))
    return Image(env, x, z)


def _grid(half: float, step: float) -> np.ndarray:
    """Symmetric grid −half … half (metres) of `step`, centred on 0."""
    n = int(round(half / step))
    return np.arange(-n, n + 1) * step


# ----------------------------------------------------------------------------------------------
# usvs side


#: usvs fields the check turns off (where the model has them): wall echo, noise, losses, gain, texture.
_QUIET_USVS = {"attenuation_db_cm_mhz": 0.0, "medium_attenuation_db_cm_mhz": 0.0, "tgc": False, "noise_std": 0.0,
               "shadowing": False, "boundary_echo": 0.0, "specular_scale": 0.0, "medium_speckle": False,
               "organ_texture_db": 0.0, "medium_texture_db": 0.0, "organ_echo_db": 0.0}
#: usvs fields reported with the results (where the model has them).
_REPORTED_USVS = ("frequency_mhz", "psf_lateral_m", "psf_axial_m", "psf_elevation_m", "bandwidth", "aperture_m",
                  "focus_m", "transmit_f_number", "receive_f_number", "scatterers_per_cell", "pixel_size_m")
#: usvs fields set from the `ScanSetup` (where the model has them): the same transmit as PyMUST's.
_TRANSMIT_USVS = ("frequency_mhz", "aperture_m", "focus_m", "transmit_f_number", "receive_f_number")


def usvs_transmit(setup: ScanSetup) -> dict:
    """The `ScanSetup`'s probe and transmit as usvs B-mode fields: centre frequency, active aperture D =
    elements × pitch, transmit focus, transmit F-number focus/D (the whole aperture transmits), receive F."""
    param = _pymust().getparam(setup.probe)
    aperture = setup.elements * param.pitch
    values = (param.fc / 1e6, aperture, setup.focus_m, setup.focus_m / aperture, setup.rx_fnumber)
    return dict(zip(_TRANSMIT_USVS, values, strict=True))


def usvs_params(setup: ScanSetup, depth_m: float, half_width_m: float, **overrides) -> BmodeParams:
    """usvs's B-mode parameters for the check: the setup's transmit (`usvs_transmit`, for the fields the
    model has), a fine square pixel, no wall echo, noise, attenuation, texture or TGC; `overrides` are
    BmodeParams fields (e.g. bandwidth)."""
    p = setup.pixel_size_m
    known = {f.name for f in fields(BmodeParams)}
    base = {"width_px": 2 * int(round(half_width_m / p)) + 1, "depth_px": int(np.ceil(depth_m / p)) + 1,
            "pixel_size_m": p, **_QUIET_USVS, **usvs_transmit(setup)}
    return BmodeParams(**{**{k: v for k, v in base.items() if k in known}, **overrides})


def _rectangle(x0: float, x1: float, z0: float, z1: float) -> Cut:
    """A rectangular section (corners in {s}, metres) with zero normals (no wall echo is drawn)."""
    contour = np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]])
    return Cut(contour, np.zeros((4, 3)))


def _crop(env: np.ndarray, params: BmodeParams, z0: float, z1: float) -> Image:
    """The rows of a usvs envelope with depths in [z0, z1], as an `Image`."""
    p = params.pixel_size_m
    x = (np.arange(params.width_px) - 0.5 * (params.width_px - 1)) * p
    z = (np.arange(params.depth_px) + 0.5) * p
    rows = (z >= z0) & (z <= z1)
    return Image(env[rows].astype(float), x, z[rows])


def usvs_point(setup: ScanSetup, depth_m: float, seed: int = 0, **overrides) -> Image:
    """usvs envelope of one point scatterer at (0, depth_m), on the grid of `setup.pixel_size_m`."""
    params = usvs_params(setup, depth_m + setup.half_depth_m + 4e-3, setup.half_width_m, **overrides)
    h = 1e-6
    bounds = np.array([[-h, depth_m - h, -h], [h, depth_m + h, h]])
    field = SpeckleField(seed, bounds, density_per_m3=1.0 / (2.0 * h) ** 3, cell_m=2.0 * h * 1.001)
    cut = _rectangle(-1e-3, 1e-3, depth_m - 1e-3, depth_m + 1e-3)
    env = envelope(cut, np.eye(4), params, field)
    return _crop(env, params, depth_m - setup.half_depth_m, depth_m + setup.half_depth_m)


def usvs_speckle(setup: ScanSetup, seed: int = 0, **overrides) -> tuple[Image, BmodeParams, object]:
    """usvs envelope of its tissue speckle in a rectangle 2 mm larger on each side than the region
    returned; the scene's own tissue (`tissue_speckle`) where the model has it, else a `SpeckleField` of
    default density. Returns (image, params, field)."""
    c, hw, hd = setup.speckle_centre_m, setup.speckle_half_width_m, setup.speckle_half_depth_m
    params = usvs_params(setup, c + hd + 3e-3, hw + 2e-3, **overrides)
    if hasattr(bmode, "tissue_speckle"):
        field = bmode.tissue_speckle(params, seed)
    else:
        margin = 5e-3  # elevation reach of the slab
        field = SpeckleField(seed, np.array([[-hw - 2.5e-3, c - hd - 2.5e-3, -margin],
                                             [hw + 2.5e-3, c + hd + 2.5e-3, margin]]))
    env = envelope(_rectangle(-hw - 2e-3, hw + 2e-3, c - hd - 2e-3, c + hd + 2e-3), np.eye(4), params, field)
    image = _crop(env, params, c - hd, c + hd)
    cols = np.abs(image.x) <= hw + 1e-9
    return Image(image.env[:, cols], image.x[cols], image.z), params, field


def usvs_cell_scatterers(params: BmodeParams, field, point: Image) -> float:
    """usvs's effective scatterers per resolution cell N (`scatterers_per_cell`) in its speckle: the model's
    own `scatterers_per_cell` n (per 2.355³ σ_l σ_a σ_e, kept at every depth by thinning) is N = (2π)^{3/2}
    n / 2.355³ for its Gaussian PSF; a model without it: ρ √(2π) σ_e (Gaussian elevation profile) as the
    in-plane density of the point image `point`."""
    if hasattr(params, "scatterers_per_cell"):
        return float((2.0 * np.pi) ** 1.5 / (2.0 * np.sqrt(2.0 * np.log(2.0))) ** 3 * params.scatterers_per_cell)
    return scatterers_per_cell(point, field.density_per_m3 * np.sqrt(2.0 * np.pi) * params.psf_elevation_m)


# ----------------------------------------------------------------------------------------------
# Measurements


def fwhm(profile: np.ndarray, step: float, level: float = 0.5) -> float:
    """Full width (units of `step`) at `level` × the peak of a sampled profile: from the peak outwards
    to the first samples below the level, crossings interpolated linearly; NaN if a side never falls."""
    a = np.asarray(profile, float)
    k = int(np.argmax(a))
    threshold = level * a[k]
    below = np.flatnonzero(a < threshold)
    left, right = below[below < k], below[below > k]
    if len(left) == 0 or len(right) == 0:
        return float("nan")
    i, j = left[-1], right[0]
    x_left = i + (threshold - a[i]) / (a[i + 1] - a[i])
    x_right = j - 1 + (a[j - 1] - threshold) / (a[j - 1] - a[j])
    return float((x_right - x_left) * step)


def psf_widths(image: Image) -> dict:
    """−6 dB FWHM (m) of a point's envelope: lateral along the peak row, axial along the peak column;
    and the peak position (m)."""
    i, j = np.unravel_index(int(np.argmax(image.env)), image.env.shape)
    return {"lateral_m": fwhm(image.env[i], _step(image.x)), "axial_m": fwhm(image.env[:, j], _step(image.z)),
            "peak_x_m": float(image.x[j]), "peak_z_m": float(image.z[i])}


def speckle_stats(image: Image) -> dict:
    """Envelope SNR (mean/std, Rayleigh 1.91) and the speckle cell: half-maximum widths (m) of the
    envelope's autocovariance along x and z (zero-padded FFT, normalised to 1 at zero lag)."""
    env = image.env
    d = env - env.mean()
    nz, nx = d.shape
    spectrum = np.fft.rfft2(d, s=(2 * nz, 2 * nx))
    acov = np.fft.irfft2(np.abs(spectrum) ** 2, s=(2 * nz, 2 * nx))
    acov = np.fft.fftshift(acov / acov[0, 0])
    return {"snr": float(env.mean() / env.std()), "cell_lateral_m": fwhm(acov[nz], _step(image.x)),
            "cell_axial_m": fwhm(acov[:, nx], _step(image.z)), "samples": int(env.size)}


def scatterers_per_cell(point: Image, density_per_m2: float) -> float:
    """Effective number of scatterers per resolution cell, N = ρ (∬|h|²)² / ∬|h|⁴, from a point's envelope
    h (its sampled image) and the in-plane scatterer density ρ (per m²). The envelope SNR of speckle tends
    to Rayleigh's 1.91 only for N ≫ 10: position fluctuations give SNR⁻² ≈ 4/π − 1 + 1/(πN)."""
    h2 = point.env.astype(float) ** 2
    area = _step(point.x) * _step(point.z)
    return float(density_per_m2 * (h2.sum() * area) ** 2 / ((h2**2).sum() * area))


def _step(grid: np.ndarray) -> float:
    return float(grid[1] - grid[0])


def setup_dict(setup: ScanSetup) -> dict:
    """The setup as JSON-ready data."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(setup).items()}


def with_fields(setup: ScanSetup, **changes) -> ScanSetup:
    """A copy of `setup` with some fields changed (dataclasses.replace)."""
    return replace(setup, **changes)


# ----------------------------------------------------------------------------------------------
# The check


def _relative(usvs_value: float, pymust_value: float) -> float:
    """usvs / PyMUST − 1 (e.g. +0.25: usvs 25 % wider)."""
    return float(usvs_value / pymust_value - 1.0)


class PymustImages(NamedTuple):
    """PyMUST's images of the check: one per depth of `ScanSetup.depths_m`, and the speckle region."""

    points: list[Image]
    speckle: Image


def _cache_key(setup: ScanSetup, seed: int) -> str:
    return json.dumps({"setup": setup_dict(setup), "seed": seed}, sort_keys=True)


def cache_name(setup: ScanSetup, seed: int = 0) -> str:
    """File name of the PyMUST images of this setup and seed: pymust_check_cache_<digest>.npz."""
    return f"pymust_check_cache_{hashlib.sha1(_cache_key(setup, seed).encode()).hexdigest()[:12]}.npz"


def pymust_images(setup: ScanSetup, seed: int = 0, cache: Path | None = None) -> PymustImages:
    """PyMUST's images (minutes of SIMUS), loaded from the .npz `cache` when it holds the same setup
    and seed, else computed (and written to `cache` if given)."""
    key = _cache_key(setup, seed)
    if cache is not None and Path(cache).exists():
        data = np.load(cache)
        if str(data["key"]) == key:
            points = [Image(data[f"env{k}"], data[f"x{k}"], data[f"z{k}"]) for k in range(len(setup.depths_m))]
            return PymustImages(points, Image(data["env_s"], data["x_s"], data["z_s"]))
    probe = pymust_probe(setup)
    images = PymustImages([pymust_point(setup, d, probe) for d in setup.depths_m], pymust_speckle(setup, seed, probe))
    if cache is not None:
        arrays = {f"{name}{k}": a for k, im in enumerate(images.points)
                  for name, a in zip(("env", "x", "z"), im, strict=True)}
        arrays.update(env_s=images.speckle.env, x_s=images.speckle.x, z_s=images.speckle.z)
        np.savez_compressed(cache, key=np.array(key), **arrays)
    return images


def compare_points(setup: ScanSetup, references: list[Image], overrides: dict) -> tuple[list[dict], list[Image]]:
    """Per depth: PyMUST's and usvs's −6 dB widths and their relative differences; and usvs's images."""
    rows, images = [], []
    for depth, ref in zip(setup.depths_m, references, strict=True):
        ours = usvs_point(setup, depth, **overrides)
        a, b = psf_widths(ref), psf_widths(ours)
        row = {"depth_m": depth, "pymust": a, "usvs": b,
               "lateral_rel": _relative(b["lateral_m"], a["lateral_m"]),
               "axial_rel": _relative(b["axial_m"], a["axial_m"])}
        row["within_goal"] = bool(abs(row["lateral_rel"]) <= GOAL and abs(row["axial_rel"]) <= GOAL)
        rows.append(row)
        images.append(ours)
    return rows, images


def compare_speckle(reference: Image, ours: Image) -> dict:
    """Speckle statistics of both models in the same region and their relative differences."""
    a, b = speckle_stats(reference), speckle_stats(ours)
    return {"pymust": a, "usvs": b, "rayleigh_snr": RAYLEIGH_SNR,
            "cell_lateral_rel": _relative(b["cell_lateral_m"], a["cell_lateral_m"]),
            "cell_axial_rel": _relative(b["cell_axial_m"], a["cell_axial_m"])}


def matching_sigmas(rows: list[dict]) -> dict:
    """The usvs Gaussian PSF σ (m) that would give PyMUST's −6 dB widths at each depth (FWHM / 2.355),
    and their median over the depths (what a depth-independent PSF should use)."""
    k = 2.0 * np.sqrt(2.0 * np.log(2.0))
    lateral = [r["pymust"]["lateral_m"] / k for r in rows]
    axial = [r["pymust"]["axial_m"] / k for r in rows]
    return {"psf_lateral_m": lateral, "psf_axial_m": axial,
            "median_psf_lateral_m": float(np.median(lateral)), "median_psf_axial_m": float(np.median(axial))}


def run_check(setup: ScanSetup, overrides: dict | None = None, seed: int = 0,
              cache: Path | None = None) -> tuple[dict, dict]:
    """The whole check: (JSON-ready results, images {"points": [(PyMUST, usvs), ...], "speckle": (PyMUST, usvs)}).

    overrides: BmodeParams fields for usvs (its PSF, frequency, ...); cache: .npz of PyMUST's images.
    """
    overrides = dict(overrides or {})
    references = pymust_images(setup, seed, cache)
    rows, ours = compare_points(setup, references.points, overrides)
    speckle_ours, speckle_params, field = usvs_speckle(setup, seed, **overrides)
    speckle = compare_speckle(references.speckle, speckle_ours)
    focus = int(np.argmin(np.abs(np.asarray(setup.depths_m) - setup.speckle_centre_m)))
    speckle["pymust"]["scatterers_per_cell"] = scatterers_per_cell(references.points[focus],
                                                                   setup.speckle_density_per_mm2 * 1e6)
    speckle["usvs"]["scatterers_per_cell"] = usvs_cell_scatterers(speckle_params, field, ours[focus])
    speckle["scatterers_per_cell_psf_depth_m"] = setup.depths_m[focus]  # the point whose PSF gives N
    usvs_used = {k: getattr(speckle_params, k) for k in _REPORTED_USVS if hasattr(speckle_params, k)}
    results = {"setup": setup_dict(setup), "pymust_param": _param_dict(pymust_probe(setup)), "usvs_params": usvs_used,
               "usvs_overrides": overrides, "goal_rel": GOAL, "points": rows, "speckle": speckle,
               "matching_usvs_sigmas": matching_sigmas(rows),
               "all_within_goal": all(r["within_goal"] for r in rows)}
    images = {"points": list(zip(references.points, ours, strict=True)), "speckle": (references.speckle, speckle_ours)}
    return results, images


def _param_dict(probe: Probe) -> dict:
    """PyMUST's probe parameters as JSON-ready data (scalars only)."""
    return {k: float(v) for k, v in probe.param.items() if np.isscalar(v) and not isinstance(v, str)}


def print_report(results: dict) -> None:
    """The table: per depth PyMUST's and usvs's widths (mm) and usvs's relative difference; speckle."""
    print("PyMUST check: " + _setup_line(results) + f"; usvs {results['usvs_params']}")
    print(f"  {'depth cm':>8}{'lat PyMUST':>12}{'lat usvs':>10}{'Δ':>7}{'ax PyMUST':>11}{'ax usvs':>9}{'Δ':>7}  ±20 %")
    for r in results["points"]:
        a, b = r["pymust"], r["usvs"]
        print(f"  {r['depth_m'] * 100:>8.1f}{a['lateral_m'] * 1e3:>12.3f}{b['lateral_m'] * 1e3:>10.3f}"
              f"{r['lateral_rel']:>+7.0%}{a['axial_m'] * 1e3:>11.3f}{b['axial_m'] * 1e3:>9.3f}{r['axial_rel']:>+7.0%}"
              f"  {'yes' if r['within_goal'] else 'no'}")
    s = results["speckle"]
    p, u = s["pymust"], s["usvs"]
    print(f"  speckle at {results['setup']['speckle_centre_m'] * 100:.1f} cm (PyMUST / usvs): "
          f"SNR {p['snr']:.2f} / {u['snr']:.2f} (Rayleigh {RAYLEIGH_SNR:.2f}; scatterers per cell "
          f"{p['scatterers_per_cell']:.1f} / {u['scatterers_per_cell']:.1f}, PSF of the "
          f"{s['scatterers_per_cell_psf_depth_m'] * 100:.1f} cm point); cell lateral "
          f"{p['cell_lateral_m'] * 1e3:.3f} / {u['cell_lateral_m'] * 1e3:.3f} mm ({s['cell_lateral_rel']:+.0%}), "
          f"axial {p['cell_axial_m'] * 1e3:.3f} / {u['cell_axial_m'] * 1e3:.3f} mm ({s['cell_axial_rel']:+.0%})")
    m = results["matching_usvs_sigmas"]
    print(f"  usvs σ matching PyMUST at these depths: lateral {[round(v * 1e6) for v in m['psf_lateral_m']]} µm, "
          f"axial {[round(v * 1e6) for v in m['psf_axial_m']]} µm")


# ----------------------------------------------------------------------------------------------
# Figure


def _db(env: np.ndarray, reference: float) -> np.ndarray:
    """20·log10(env / reference), floored at −60 dB."""
    return 20.0 * np.log10(np.maximum(env / reference, 1e-3))


def _show(ax, image: Image, reference: float, title: str, range_db: float = 40.0) -> None:
    """One envelope image in dB re `reference` on axes in mm (x lateral, depth downwards)."""
    extent = [image.x[0] * 1e3, image.x[-1] * 1e3, image.z[-1] * 1e3, image.z[0] * 1e3]
    ax.imshow(_db(image.env, reference), cmap="gray", vmin=-range_db, vmax=0.0, extent=extent, aspect="equal",
              interpolation="nearest")
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=6)


def figure(results: dict, images: dict, path) -> None:
    """Side-by-side figure: rows PyMUST and usvs (points at each depth, speckle), then the lateral and
    axial profiles (dB) through each point's peak and the speckle envelope histograms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points, speckle = images["points"], images["speckle"]
    n = len(points) + 1
    fig, axes = plt.subplots(3, n, figsize=(2.6 * n, 7.8), constrained_layout=True)
    for k, ((ref, ours), row) in enumerate(zip(points, results["points"], strict=True)):
        for r, (image, name) in enumerate(((ref, "PyMUST"), (ours, "usvs"))):
            w = row["pymust" if r == 0 else "usvs"]
            _show(axes[r, k], image, image.env.max(), f"{name} point {row['depth_m'] * 100:.1f} cm\n"
                  f"FWHM lat {w['lateral_m'] * 1e3:.2f} ax {w['axial_m'] * 1e3:.2f} mm")
        _profiles(axes[2, k], ref, ours, row["depth_m"])
    s = results["speckle"]
    for r, (image, name) in enumerate(zip(speckle, ("PyMUST", "usvs"), strict=True)):
        _show(axes[r, -1], image, 3.0 * image.env.mean(), f"{name} speckle, SNR {s[name.lower()]['snr']:.2f}")
    _histograms(axes[2, -1], speckle)
    axes[0, 0].set_ylabel("depth (mm)", fontsize=7)
    fig.suptitle("usvs B-mode model vs PyMUST SIMUS (2-D), 40 dB; " + _setup_line(results), fontsize=9)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _profiles(ax, ref: Image, ours: Image, depth_m: float) -> None:
    """Lateral (solid) and axial (dashed) profiles through the peak, dB re the peak, both models."""
    for image, colour, name in ((ref, "k", "PyMUST"), (ours, "tab:red", "usvs")):
        i, j = np.unravel_index(int(np.argmax(image.env)), image.env.shape)
        peak = image.env[i, j]
        ax.plot(image.x * 1e3, _db(image.env[i], peak), colour, lw=1, label=f"{name} lateral")
        ax.plot((image.z - image.z[i]) * 1e3, _db(image.env[:, j], peak), colour, ls="--", lw=1, label=f"{name} axial")
    ax.axhline(-6.0, color="0.6", lw=0.5)
    ax.set_ylim(-40, 1)
    ax.set_xlim(-1.5, 1.5)
    ax.set_title(f"profiles at {depth_m * 100:.1f} cm (dB)", fontsize=8)
    ax.set_xlabel("offset from the peak (mm)", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.legend(fontsize=5)


def _histograms(ax, speckle: tuple[Image, Image]) -> None:
    """Histograms of the speckle envelopes (normalised to their rms) and the Rayleigh density."""
    grid = np.linspace(0.0, 3.5, 200)
    for image, colour, name in ((speckle[0], "k", "PyMUST"), (speckle[1], "tab:red", "usvs")):
        e = image.env / np.sqrt(np.mean(image.env**2))
        ax.hist(e.ravel(), bins=50, range=(0, 3.5), density=True, histtype="step", color=colour, label=name)
    ax.plot(grid, 2.0 * grid * np.exp(-grid**2), "tab:blue", lw=1, label="Rayleigh")
    ax.set_title("speckle envelope / rms", fontsize=8)
    ax.tick_params(labelsize=6)
    ax.legend(fontsize=6)


def _setup_line(results: dict) -> str:
    s, p = results["setup"], results["pymust_param"]
    return (f"{s['probe']} {p['fc'] / 1e6:.1f} MHz, {s['elements']}-element aperture, transmit focus "
            f"{s['focus_m'] * 100:.1f} cm, receive f/{s['rx_fnumber']}")
