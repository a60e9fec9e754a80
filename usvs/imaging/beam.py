"""The pulse–echo point-spread function of a linear probe, from the pulse, the aperture and the lens.

Gaussian approximations (σ of the Gaussian amplitude envelope, FWHM = 2.355 σ) of the pulse–echo PSF of
a linear array with a fixed transmit focus, dynamic receive focusing and an elevation lens, at wavelength
λ = c/f:

- Axial (y), from the pulse: a Gaussian pulse–echo spectrum of −6 dB fractional bandwidth B has
  σ_f = B·f/2.355, hence an envelope of σ_t = 1/(2π σ_f) in time and σ_a = c·σ_t/2 = 0.1874·λ/B in depth.
- Lateral (x), from the aperture and focus: each one-way beam is the sum in quadrature of its diffraction
  width at the focus, σ = 0.56·λ·F at F-number F, and its geometric width D·|1 − y/y_f|/√12
  away from the focus (a uniform aperture D converging to y_f). Transmit: focus `focus_m`, aperture
  D_tx = min(aperture, focus / transmit_f_number). Receive is focused at every depth with the aperture
  min(aperture, y / receive_f_number) (diffraction term only). The pulse–echo envelope is the product of
  the two beams: 1/σ_l² = 1/σ_tx² + 1/σ_rx², so FWHM = 2.355·0.56/√2·λF ≈ 0.93·λ·F at the focus.
- Elevation (z), from the lens: a fixed focus `elevation_focus_m` with aperture (height)
  `elevation_aperture_m`, the same one-way model, used on transmit and receive: σ_e = σ_lens/√2.

Checked against PyMUST's 2-D SIMUS (helper pymust, docs/validation.md on h/pymust: L11-5v at 7.6 MHz, a
64-element aperture of 19.2 mm, transmit focus 3 cm, receive F 1.5, no apodisation): the two-way lateral
FWHM there is 1.0·λ·F at the focus (CW sinc² theory: 0.89·λF; the broadband pulse widens it); its axial
FWHM, 0.18 mm at every depth, is 0.441·λ/B with B = 0.5 (the 77 % probe bandwidth narrowed by the
one-cycle excitation), the default bandwidth. DIFFRACTION_SIGMA = 0.56 centres the lateral errors of that
setup and of a hold-out one nobody fitted (48 elements, focus 2 cm, receive F 2) within −2 … +4 %; the
axial widths are within 7 %. A Gaussian has no side lobes (PyMUST's are at about −18 dB out of focus).

`display_sigma` adds the display sampling (scan conversion to pixels of side p, σ_p = p/2 in quadrature),
so a PSF finer than the pixels is not aliased.
"""

from __future__ import annotations

import numpy as np

#: One-way diffraction σ at the focus, in units of λ·F (fitted to PyMUST's lateral −6 dB widths).
DIFFRACTION_SIGMA = 0.56
#: σ of a uniform aperture of width D, in units of D (1/√12).
APERTURE_SIGMA = 1.0 / np.sqrt(12.0)
#: Axial σ in units of λ / B (Gaussian pulse–echo spectrum of −6 dB fractional bandwidth B).
AXIAL_SIGMA = 2.0 * np.sqrt(2.0 * np.log(2.0)) / (4.0 * np.pi)


def wavelength_m(params) -> float:
    """λ = c / f in metres (params: `usvs.imaging.bmode.BmodeParams`)."""
    return params.sound_speed_m_s / (params.frequency_mhz * 1e6)


def axial_sigma_m(params) -> float:
    """σ_a = 0.1874·λ/B of the pulse–echo envelope along the beam, metres."""
    return AXIAL_SIGMA * wavelength_m(params) / params.bandwidth


def _one_way(lam: float, aperture: float, focus: float, y: np.ndarray) -> np.ndarray:
    """σ (n,) of a one-way beam of aperture D focused at `focus`, at depths y (n,), metres."""
    return np.hypot(DIFFRACTION_SIGMA * lam * focus / aperture, APERTURE_SIGMA * aperture * np.abs(1.0 - y / focus))


def lateral_sigma_m(params, y) -> np.ndarray:
    """σ_l(y) of the pulse–echo envelope across the beam (transmit focus × dynamic receive), metres."""
    y = np.maximum(np.asarray(y, float), 1e-4)
    lam = wavelength_m(params)
    d_tx = min(params.aperture_m, params.focus_m / params.transmit_f_number)
    tx = _one_way(lam, d_tx, params.focus_m, y)
    rx = DIFFRACTION_SIGMA * lam * np.maximum(y / params.aperture_m, params.receive_f_number)
    return 1.0 / np.sqrt(1.0 / tx**2 + 1.0 / rx**2)


def elevation_sigma_m(params, y) -> np.ndarray:
    """σ_e(y) of the pulse–echo elevation profile (the slice thickness), metres."""
    y = np.maximum(np.asarray(y, float), 1e-4)
    lens = _one_way(wavelength_m(params), params.elevation_aperture_m, params.elevation_focus_m, y)
    return lens / np.sqrt(2.0)


def display_sigma(sigma_m, pixel_size_m: float) -> np.ndarray:
    """The PSF σ as displayed on pixels of side p: √(σ² + (p/2)²), metres."""
    return np.hypot(np.asarray(sigma_m, float), 0.5 * pixel_size_m)
