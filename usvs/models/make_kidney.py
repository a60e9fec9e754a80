"""Generate models/kidney.ply and models/kidney_tiny.ply: a CT-like, bean-shaped kidney with a hilum.

Deterministic: `python -m usvs.models.make_kidney` (needs scikit-image, the extra ``anatomy``) rewrites the
same files. The shape (`kidney_field`, organ frame {o}, metres) is a bean about 11 × 6 × 5 cm:

- an ellipsoid with semi-axes (2.9, 2.3, 5.5) cm along x (medial → lateral), y (posterior → anterior) and
  z (lower → upper pole);
- bent: the poles lean towards the medial side −x by BEND_M·(z/a3)², which makes the medial border concave;
- tapered: the upper pole is wider than the lower one (cross-section scaled by 1 + TAPER·z/a3), and the
  anterior face bulges more than the posterior one (y > 0 scaled by 1 + SKEW·(1 + x/a1)/2)
  and the posterior face is flatter (y < 0 mapped to y·(1 − FLAT + FLAT·|y|/a2));
- twisted: the cross-section at height z turns by TWIST_RAD·z/a3 about the long axis (a chiral shape);
- the hilum: a smooth carve of an ellipsoid on the medial border, below the middle and turned towards the
  front (it opens anteromedially, as in a real kidney);
- seeded surface bumps (`voxel_organ.bumps`), so no plane is a mirror plane.

The surface is then voxelised like a CT segmentation (`voxel_organ.label_volume`, voxel pitch PITCHES_M: 1.2 mm
in-plane, 2 mm slices along z) and marching-cubed (`voxel_organ.marching_cubes_mesh`); kidney_tiny.ply
at 6 mm is for the tests (another pitch: ``voxel_organ_mesh(kidney_field(), HALF_SIZE_M, pitch)``). The
origin of {o} is the centre of the voxel grid (near the kidney's centre); the voxel staircase stays on the
surface.
"""

from __future__ import annotations

import numpy as np

from usvs.models.voxel_organ import (
    Field,
    bumps,
    ellipsoid_field,
    export_organ,
    smooth_subtract,
)
from usvs.resources import MODELS_DIR

SEMI_AXES_M = np.array([0.029, 0.023, 0.055])
BEND_M = 0.012  # medial lean of the poles
TAPER = 0.20  # upper pole wider than the lower one
SKEW = 0.30  # anterior bulge, growing laterally (at most SKEW)
FLAT = 0.8  # flattening of the posterior face
TWIST_RAD = np.deg2rad(30.0)  # turn of the cross-sections from the middle to each pole
HILUM_SEMI_AXES_M = (0.016, 0.011, 0.020)
HILUM_CENTRE_M = (-0.034, 0.006, -0.010)
HILUM_ROTATION_DEG = (0.0, 0.0, 35.0)  # opens towards +y (anterior)
HILUM_BLEND_M = 0.006
BUMPS = {"seed": 14, "count": 10, "height_m": 0.002, "width_m": 0.02}  # `voxel_organ.bumps`
HALF_SIZE_M = (0.045, 0.040, 0.065)  # sampled box (half-sizes), larger than the kidney
PITCHES_M = {"kidney": (0.0012, 0.0012, 0.002), "kidney_tiny": (0.006, 0.006, 0.006)}  # file name → voxel pitch (m)


def bean_field() -> Field:
    """φ of the bent, tapered, skewed ellipsoid (before the hilum and the bumps)."""
    ellipsoid = ellipsoid_field(SEMI_AXES_M)
    a1, a2, a3 = SEMI_AXES_M

    def field(points: np.ndarray) -> np.ndarray:
        x0, y0, z = points.T
        zeta = np.clip(z / a3, -1.5, 1.5)
        turn = TWIST_RAD * zeta  # the cross-sections turn about the long axis: the shape is chiral
        x, y = np.cos(turn) * x0 + np.sin(turn) * y0, -np.sin(turn) * x0 + np.cos(turn) * y0
        widen = 1.0 + TAPER * zeta
        xb = (x + BEND_M * zeta**2) / widen
        yb = y / (widen * (1.0 + SKEW * (0.5 + 0.5 * np.clip(xb / a1, -1.0, 1.0)) * (y > 0)))
        yb = np.where(yb < 0, yb * ((1.0 - FLAT) + FLAT * np.abs(yb) / a2), yb)
        return ellipsoid(np.stack([xb, yb, z], axis=1))

    return field


def kidney_field() -> Field:
    """φ (m, negative inside) of the kidney in {o}: the bean, carved by the hilum, with seeded bumps."""
    hilum = ellipsoid_field(HILUM_SEMI_AXES_M, HILUM_CENTRE_M, HILUM_ROTATION_DEG)
    carved = smooth_subtract(bean_field(), hilum, HILUM_BLEND_M)
    return bumps(carved, box_m=2.0 * SEMI_AXES_M, **BUMPS)


if __name__ == "__main__":
    export_organ(kidney_field(), HALF_SIZE_M, PITCHES_M, MODELS_DIR)
