"""The alignment's pixel convention: a prior that already lies on the organ stays there (`usvs.imaging.align`).

The alignment works at half resolution (`cv2.pyrDown`, whose pixel i is centred on full-resolution pixel 2i).
A mapping of pixel centres by 2i + ½ (the area-average convention) moved every aligned contour by +½ px in u and
in v; on a noise-free, symmetric disk (no speckle, no texture: the band score's optimum is the disk itself up to a
symmetric scale) the aligned contour's centroid must stay on the disk's.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from usvs.imaging.align import align_contour


def _disk_image(centre: tuple[float, float], radius: float, shape=(160, 200)) -> np.ndarray:
    """(H, W) float32 dB: 20 dB inside a disk (pixel centres (u, v) integer, 8× supersampled edge), 0 outside,
    blurred by σ 1 px (a PSF)."""
    H, W = shape
    k = 8
    v, u = np.mgrid[0:H * k, 0:W * k]
    inside = np.hypot((u + 0.5) / k - 0.5 - centre[0], (v + 0.5) / k - 0.5 - centre[1]) < radius
    image = inside.reshape(H, k, W, k).mean(axis=(1, 3)).astype(np.float32) * np.float32(20.0)
    return cv2.GaussianBlur(image, (0, 0), 1.0)


@pytest.mark.parametrize("centre", [(100.0, 80.0), (99.3, 80.6)])
def test_a_prior_on_a_disk_stays_centred_on_it(centre):
    radius = 40.0
    image = _disk_image(centre, radius)
    t = np.linspace(0.0, 2.0 * np.pi, 168, endpoint=False)
    prior = np.stack([centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)], axis=1)  # ccw in (u, v)
    moved = align_contour(image, prior).contour
    shift = moved.mean(axis=0) - np.asarray(centre)
    assert np.all(np.abs(shift) < 0.15), f"aligned centroid off the disk by {shift} px"
