"""The anchored refinement (`usvs.imaging.region_fit`) against exact ellipses in synthetic speckle: an organ a few
dB above a speckled medium with its own slowly varying texture, from a biased prior."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from usvs.imaging.beam import axial_sigma_m, display_sigma, lateral_sigma_m
from usvs.imaging.bmode import WHITE_DB, BmodeParams, pixel_to_probe, probe_to_pixel
from usvs.imaging.profiles import resample_closed
from usvs.imaging.region_fit import anchored_fit
from usvs.imaging.segment import ContourTracker, SegmentParams, segment
from usvs.vision.moments import centroid, signed_area

PARAMS = BmodeParams()  # 180 × 210 px at 0.2 mm
SEGMENT = SegmentParams()


def _ellipse_uv(centre, axes, angle, n=400) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = np.cos(angle), np.sin(angle)
    x, y = axes[0] * np.cos(t), axes[1] * np.sin(t)
    return np.stack([centre[0] + c * x - s * y, centre[1] + s * x + c * y], axis=1)


def _textured_image(contour_uv: np.ndarray, contrast_db: float, rng: np.random.Generator,
                    medium_texture_db: float = 3.0) -> np.ndarray:
    """(H, W) dB image (float32): fully developed speckle (circular Gaussian scatterers on the pixel grid, the
    PSF of PARAMS at mid-depth), the organ `contrast_db` above the medium (exact area fractions of each pixel,
    4× supersampled), the medium's backscatter times a smooth texture of `medium_texture_db` rms (a Gaussian
    random field of 8 px correlation), the organ's of 1 dB rms. Log-compressed to 8 bits like a scanner, then
    in dB as `segment` reads it."""
    H, W = PARAMS.shape
    sub = 4
    fine = np.zeros((H * sub, W * sub), np.uint8)
    cv2.fillPoly(fine, [np.round((contour_uv * sub + (sub - 1) / 2) * 256).astype(np.int32)], 1, shift=8)
    inside = cv2.resize(fine.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)

    def texture(rms_db: float) -> np.ndarray:
        smooth = gaussian_filter(rng.normal(size=(H, W)), 8.0)
        return rms_db * smooth / smooth.std()

    level_db = inside * (contrast_db + texture(1.0)) + (1.0 - inside) * texture(medium_texture_db)
    field = (rng.normal(size=(H, W)) + 1j * rng.normal(size=(H, W))) * 10.0 ** (level_db / 20.0) / np.sqrt(2.0)
    p = PARAMS.pixel_size_m
    sigma = (display_sigma(lateral_sigma_m(PARAMS, 0.5 * PARAMS.depth_m), p) / p,
             display_sigma(axial_sigma_m(PARAMS), p) / p)
    iq = np.hypot(*(gaussian_filter(part, sigma[::-1]) for part in (field.real, field.imag)))
    db = 20.0 * np.log10(np.maximum(iq, 1e-9) / np.sqrt(np.mean(iq**2)))
    gray = np.clip((db - 5.0 - (WHITE_DB - PARAMS.dynamic_range_db)) * 255.0 / PARAMS.dynamic_range_db, 0, 255)
    return (gray.astype(np.uint8).astype(np.float32) * np.float32(PARAMS.dynamic_range_db / 255.0))


def _errors(contour_uv: np.ndarray, truth_uv: np.ndarray) -> tuple[float, float]:
    """(centroid error px, relative area error) of a contour against the true one (pixels)."""
    return (float(np.hypot(*(centroid(contour_uv) - centroid(truth_uv)))),
            signed_area(contour_uv) / signed_area(truth_uv) - 1.0)


def _biased(P: np.ndarray, shift, scale: float) -> np.ndarray:
    """The contour P (n, 2) scaled about its centroid and shifted (pixels), resampled like `segment` does."""
    c = P.mean(axis=0)
    return resample_closed(c + scale * (P - c) + np.asarray(shift), SEGMENT.spacing_px)


@pytest.mark.parametrize(("contrast_db", "texture_db"), [(4.0, 1.0), (6.0, 3.0)])
def test_a_biased_prior_is_brought_onto_the_organ_in_textured_speckle(contrast_db, texture_db):
    """Five ellipses 4–6 dB above a medium of 1–3 dB texture, each from its own contour shifted by (1.5, −1.2) px
    and scaled ×1.04 (1.9 px and 4 % off, inside the 3 px search): the anchored fit brings the centroid within
    0.7 px rms and the area within 3 % rms (a fit that stayed where it started scores 1.9 px, 8 %; measured
    0.5 px, 2 % at 4 dB, 0.4 px, 1.4 % at 6 dB; at 3 dB it gets only to about 1.2 px)."""
    rng = np.random.default_rng(11)
    results = []
    for _ in range(5):
        P = _ellipse_uv(rng.uniform([75, 85], [105, 125]), rng.uniform([30, 22], [45, 35]), rng.uniform(0, np.pi))
        image = _textured_image(P, contrast_db, rng, medium_texture_db=texture_db)
        prior = _biased(P, (1.5, -1.2), 1.04)
        contour, contrast = anchored_fit(image, prior, SEGMENT, PARAMS)
        assert 0.5 * contrast_db < np.median(contrast) < 2.0 * contrast_db  # the contrast it measured
        results.append(_errors(contour, P))
    c, e = np.array(results).T
    assert np.sqrt(np.mean(c**2)) < 0.7 and np.sqrt(np.mean(e**2)) < 0.03, results


def test_the_callers_word_on_an_operators_outline_reaches_the_fit():
    """A small organ (a 16 × 11 px ellipse) outlined by 16 clicks 5 px apart, 1.8 px off-centre and 14 % too large
    in area (an outline a point-spacing rule would have taken for an extracted contour): `segment` with
    prior_is_outline holds it loosely (`SegmentParams.outline_prior`) and ends closer (measured 0.3 px, 8.5 %;
    the firm prior 0.3 px, 9.3 %: the organ is small for the PSF); the tracker whose reference is flagged an
    outline gives the same contour bit for bit, the firm prior another one."""
    rng = np.random.default_rng(12)
    P = _ellipse_uv((90.0, 100.0), (16.0, 11.0), 0.3)
    image_db = _textured_image(P, 6.0, rng, medium_texture_db=1.0)
    image = np.round(image_db / np.float32(PARAMS.dynamic_range_db / 255.0)).astype(np.uint8)
    clicks = pixel_to_probe(_ellipse_uv((91.5, 99.0), (17.3, 11.9), 0.3, n=16), PARAMS)
    loose = segment(image, PARAMS, SEGMENT, initial_xy=clicks, align=True, prior_is_outline=True)
    c, e = _errors(probe_to_pixel(loose.contour, PARAMS), P)
    assert c < 1.0 and abs(e) < 0.1, (c, e)
    tracker = ContourTracker(PARAMS, SEGMENT, reference=clicks, reference_is_outline=True)
    np.testing.assert_array_equal(tracker.extract(image), loose.contour)
    firm = segment(image, PARAMS, SEGMENT, initial_xy=clicks, align=True, prior_is_outline=False)
    assert not np.array_equal(firm.contour, loose.contour)


def test_an_unknown_refinement_is_refused_naming_the_field():
    """A typo no longer silently gives the free snake."""
    with pytest.raises(ValueError, match=r"SegmentParams.refinement must be one of anchored, snake, got 'anchord'"):
        SegmentParams(refinement="anchord")
    assert SegmentParams(refinement="snake").refinement == "snake"
