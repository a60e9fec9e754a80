"""The B-mode parameters and the pixel convention: what a scene, the recorder and the segmentation need of the
B-mode image without the image chain (`usvs.imaging.bmode` renders it; importing this module stays cheap: no
SciPy, no OpenCV).

`BmodeParams` is the one definition of the parameters (each field's description and bounds, turned into the scene
section ``imaging.bmode``); `pixel_to_plane` / `plane_to_pixel` the one definition of the pixel ↔ {s} map.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np


def _param(default: float | bool, description: str, **bounds: float):
    """A `BmodeParams` field: its default, its description and its bounds (gt, ge, lt, le) as metadata."""
    return field(default=default, metadata={"description": description, **bounds})


@dataclass(frozen=True)
class BmodeParams:
    """Linear-probe B-scan parameters (SI units unless the name says otherwise).

    This is the one definition of the B-mode parameters: each field's metadata holds its
    ``description`` and its bounds (``gt``, ``ge``, ``lt``, ``le``), checked here and turned into the
    scene section ``imaging.bmode`` (same names, defaults, bounds and descriptions; `usvs.scene`).
    The image columns are lateral (x), the rows axial (y); the PSF σ are the standard deviations of
    the Gaussian amplitude envelope of the pulse–echo PSF (FWHM = 2.355 σ).

    Raises:
        ValueError: a field outside its bounds (the message names it).
    """

    width_px: int = _param(180, "Image width W (lateral, x) in pixels, ≥ 8.", ge=8)
    depth_px: int = _param(210, "Image depth H (axial, y) in pixels, ≥ 8.", ge=8)
    pixel_size_m: float = _param(0.0002, "Square pixel side (0.2 mm in the paper), 1 µm to 1 cm.", ge=1e-6, le=0.01)
    frequency_mhz: float = _param(7.5, "Centre frequency (wavelength of the PSF, attenuation), 0.5 to 50 MHz.",
                                  ge=0.5, le=50.0)
    sound_speed_m_s: float = _param(1540.0, "Speed of sound.", gt=0)
    bandwidth: float = _param(0.5, "−6 dB fractional bandwidth of the pulse–echo spectrum (axial PSF).",
                              ge=0.05, le=2.0)
    aperture_m: float = _param(0.0192, "Active aperture of the linear array (lateral PSF), 1 mm to 20 cm.",
                               ge=0.001, le=0.2)
    focus_m: float = _param(0.02, "Transmit focus depth, 1 mm to 1 m.", ge=0.001, le=1.0)
    transmit_f_number: float = _param(2.0, "Transmit F-number (the transmit aperture is ≤ focus / F).", ge=0.5)
    receive_f_number: float = _param(1.5, "Receive F-number of the dynamic receive focusing.", ge=0.5)
    elevation_aperture_m: float = _param(0.005, "Height of the elevation lens (slice thickness), 0.5 mm to 5 cm.",
                                         ge=0.0005, le=0.05)
    elevation_focus_m: float = _param(0.018, "Focal depth of the elevation lens, 1 mm to 1 m.", ge=0.001, le=1.0)
    scatterers_per_cell: float = _param(
        5.0, "Tissue scatterers per resolution cell (2.355³ σ_l σ_a σ_e at the row): 5 gives a speckle SNR of ≈ 1.77 "
        "(7 % below Rayleigh's 1.91), 15 gives ≥ 1.85 at 3× the cost.",
        ge=0.5, le=100.0)
    organ_echo_db: float = _param(0.0, "Backscatter of the organ's tissue (dB re the unit speckle).", ge=-60, le=40)
    attenuation_db_cm_mhz: float = _param(0.5, "Organ attenuation, one way, dB/cm/MHz.", ge=0, le=20)
    organ_impedance_mrayl: float = _param(1.62, "Acoustic impedance of the organ (wall echo), MRayl.", gt=0)
    medium_speckle: bool = _param(False, "The surrounding medium scatters (tissue); false: anechoic (water).")
    medium_echo_db: float = _param(-5.0, "Backscatter of the surrounding tissue (dB re the unit speckle).",
                                   ge=-60, le=40)
    medium_texture_db: float = _param(
        0.0, "Rms (dB) of a slowly varying echogenicity texture of the medium, fixed in the tissue.", ge=0, le=20)
    organ_texture_db: float = _param(0.0, "The same texture inside the organ, rms dB.", ge=0, le=20)
    texture_scale_m: float = _param(0.006, "Lattice of the texture (its correlation length), 0.1 mm to 10 cm.",
                                    ge=1e-4, le=0.1)
    medium_attenuation_db_cm_mhz: float = _param(0.0, "Attenuation of the surrounding medium, one way, dB/cm/MHz.",
                                                 ge=0, le=20)
    medium_impedance_mrayl: float = _param(1.48, "Acoustic impedance of the surrounding medium, MRayl.", gt=0)
    specular_scale: float = _param(
        60.0, "A wall of reflection coefficient R echoes R·specular_scale times the unit speckle rms (normal "
        "incidence).", ge=0)
    specular_exponent: float = _param(2.0, "The wall echo goes as |n_y|^specular_exponent (incidence).", ge=0)
    shadowing: bool = _param(True, "Walls remove the reflected share of the intensity (R²) from what lies behind.")
    shadow_strength: float = _param(
        0.0, "Extra fraction of the intensity lost at a normal-incidence wall crossing (refraction, roughness), "
        "in [0, 1).", ge=0, lt=1)
    noise_std: float = _param(0.003, "Electronic noise rms relative to the unit speckle rms (before TGC).", ge=0)
    tgc: bool = _param(True, "Time-gain compensation (a depth-only gain; never from the organ's true section).")
    tgc_auto: bool = _param(True, "Automatic TGC from the image itself (lateral mean per depth band); false: the "
                            "fixed slope tgc_db_cm.")
    tgc_db_cm: float = _param(0.0, "Manual TGC slope (with tgc_auto false), dB per cm of depth.", ge=-100, le=100)
    gain_db: float = _param(0.0, "Overall receive gain.", ge=-100, le=100)
    dynamic_range_db: float = _param(50.0, "Displayed dynamic range of the log compression.", gt=0, le=200)

    def __post_init__(self) -> None:
        tests = {"gt": (">", lambda x, b: x > b), "ge": ("≥", lambda x, b: x >= b), "lt": ("<", lambda x, b: x < b),
                 "le": ("≤", lambda x, b: x <= b)}
        for f in fields(self):
            value, bounds = getattr(self, f.name), [(key, f.metadata[key]) for key in tests if key in f.metadata]
            if not all(tests[key][1](float(value), bound) for key, bound in bounds):  # NaN fails every bound
                wanted = " and ".join(f"{tests[key][0]} {bound}" for key, bound in bounds)
                raise ValueError(f"BmodeParams.{f.name} must be {wanted}, got {value}")

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (H, W) = (depth_px, width_px)."""
        return int(self.depth_px), int(self.width_px)

    @property
    def width_m(self) -> float:
        """Lateral field of view W·p in metres."""
        return self.width_px * self.pixel_size_m

    @property
    def depth_m(self) -> float:
        """Imaging depth H·p in metres."""
        return self.depth_px * self.pixel_size_m

    @property
    def wavenumber(self) -> float:
        """Carrier wavenumber k0 = 2π f / c in rad/m."""
        return 2.0 * np.pi * self.frequency_mhz * 1e6 / self.sound_speed_m_s


# ----------------------------------------------------------------------------------------------
# Pixel convention


def pixel_to_plane(u, v, width_px: int, pixel_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The B-mode pixel → {s} convention, the one definition of it: pixel centre (column u, row v) → (x, y).

    x = (u − (W − 1)/2)·p, y = (v + 1/2)·p in metres, W = width_px, p = pixel_size_m: the image is centred
    laterally on the probe axis and row 0 covers depths [0, p] below the transducer face. u, v: scalars or
    arrays (broadcast), fractional pixels allowed (−0.5 is the outer edge of the first pixel).
    """
    u, v = np.asarray(u, float), np.asarray(v, float)
    return (u - 0.5 * (width_px - 1)) * pixel_size_m, (v + 0.5) * pixel_size_m


def plane_to_pixel(x, y, width_px: int, pixel_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `pixel_to_plane`: (x, y) in metres in {s} → (u, v) = (x/p + (W − 1)/2, y/p − 1/2)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    return x / pixel_size_m + 0.5 * (width_px - 1), y / pixel_size_m - 0.5


def probe_to_pixel(xy: np.ndarray, params: BmodeParams) -> np.ndarray:
    """Image-plane points (..., 2) (x, y) in metres in {s} → pixel coordinates (..., 2) (u, v).

    u = x/p + (W − 1)/2 (column), v = y/p − 1/2 (row) (`plane_to_pixel`); integer (u, v) are pixel centres.
    """
    xy = np.asarray(xy, float)
    return np.stack(plane_to_pixel(xy[..., 0], xy[..., 1], params.width_px, params.pixel_size_m), axis=-1)


def pixel_to_probe(uv: np.ndarray, params: BmodeParams) -> np.ndarray:
    """Pixel coordinates (..., 2) (u, v) → image-plane points (..., 2) (x, y) in metres in {s}.

    x = (u − (W − 1)/2)·p, y = (v + 1/2)·p (`pixel_to_plane`); the inverse of `probe_to_pixel`.
    """
    uv = np.asarray(uv, float)
    return np.stack(pixel_to_plane(uv[..., 0], uv[..., 1], params.width_px, params.pixel_size_m), axis=-1)
