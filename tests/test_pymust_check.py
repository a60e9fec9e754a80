"""The PyMUST check's measurements and its fast SIMUS path (`usvs.analysis.pymust_check`)."""

from __future__ import annotations

import numpy as np
import pytest

from usvs.analysis import pymust_check as pc

FWHM_PER_SIGMA = 2.0 * np.sqrt(2.0 * np.log(2.0))


def test_fwhm_of_a_sampled_gaussian_is_2_355_sigma():
    x = np.arange(-60, 61) * 1e-5
    sigma = 1.3e-4
    assert pc.fwhm(np.exp(-0.5 * (x / sigma) ** 2), 1e-5) == pytest.approx(FWHM_PER_SIGMA * sigma, rel=2e-3)
    assert np.isnan(pc.fwhm(np.ones(10), 1.0))  # never falls to half: no width


def test_usvs_point_width_is_its_gaussian_psf():
    """The usvs side of the check recovers the model's own PSF σ (FWHM = 2.355 σ) through `envelope`."""
    pytest.importorskip("pymust")  # the probe's pitch and frequency come from pymust.getparam
    from usvs.imaging.beam import axial_sigma_m, display_sigma, lateral_sigma_m

    setup = pc.ScanSetup()
    transmit = {"frequency_mhz": 7.6, "aperture_m": 0.0192, "focus_m": 0.03, "transmit_f_number": 1.5625}
    for depth in (0.015, 0.045):
        image = pc.usvs_point(setup, depth, **transmit)
        params = pc.usvs_params(setup, depth + 5e-3, setup.half_width_m, **transmit)
        widths = pc.psf_widths(image)
        lateral = display_sigma(lateral_sigma_m(params, depth), params.pixel_size_m)
        axial = display_sigma(axial_sigma_m(params), params.pixel_size_m)
        assert widths["lateral_m"] == pytest.approx(FWHM_PER_SIGMA * float(lateral), rel=0.03)
        assert widths["axial_m"] == pytest.approx(FWHM_PER_SIGMA * float(axial), rel=0.05)
        assert abs(widths["peak_z_m"] - depth) < 2 * setup.pixel_size_m


def test_fast_rf_window_is_simus_rf():
    """The coarse-frequency-step RF synthesised on the echo window equals SIMUS's own RF (default step)."""
    pymust = pytest.importorskip("pymust")
    probe = pc.pymust_probe(pc.ScanSetup(elements=8, focus_m=0.012))
    xs, zs, rc = np.array([3e-4, -2e-4]), np.array([0.012, 0.0125]), np.array([1.0, -0.5])
    fast, t0 = pc._rf_window(probe, xs, zs, rc)
    options = pymust.utils.Options()
    options.ElementSplitting, options.dBThresh, options.WaitBar = 1, -40, False
    with pc._quiet():
        reference, _ = pymust.simus(xs.reshape(1, -1), zs.reshape(1, -1), rc.reshape(1, -1), probe.delays,
                                    probe.param, options)
    start = int(round(t0 * probe.param.fs))
    reference = reference[start:start + len(fast)]
    scale = np.abs(reference).max() / np.abs(fast).max()  # SIMUS's RF amplitude scales with its frequency step
    assert np.abs(fast * scale - reference).max() < 1e-3 * np.abs(reference).max()
