"""Generate models/liver.ply and models/liver_tiny.ply: a CT-like, lobed, liver-like organ about 10 cm across.

Deterministic: `python -m usvs.models.make_liver` (needs scikit-image, the extra ``anatomy``) rewrites the
same files. Not a whole liver (15 cm and more): sized so that its sections fit the probe's 12 × 12 cm
field of view, with the features that make a liver hard to image (`liver_field`, organ frame {o}, metres;
x right → left, y posterior → anterior, z caudal → cranial):

- a large right lobe and a thinner left lobe raised and turned, joined by the smooth union of blend
  LOBE_BLEND_M;
- an inferior fissure between them (a smooth carve from below), so that low cuts meet two lobes and give
  two loops while high cuts give one;
- a small posterior (caudate-like) lobe, and a gallbladder fossa carved into the anterior-inferior face
  of the right lobe (concavities: some cuts give several loops, others a notched loop);
- seeded surface bumps (`voxel_organ.bumps`), so no plane is a mirror plane.

Voxelised like a CT segmentation (`voxel_organ.label_volume`, PITCHES_M: 1.5 mm in-plane, 2.5 mm slices
along z) and marching-cubed (`voxel_organ.marching_cubes_mesh`); liver_tiny.ply at 6 mm.
The origin of {o} is the centre of the voxel grid.
"""

from __future__ import annotations

from usvs.models.voxel_organ import (
    Field,
    bumps,
    ellipsoid_field,
    export_organ,
    smooth_subtract,
    smooth_union,
)
from usvs.resources import MODELS_DIR

RIGHT_LOBE = ((0.032, 0.036, 0.030), (-0.016, 0.0, 0.0), (0.0, 0.0, 8.0))  # semi-axes, centre (m), xyz Euler (deg)
LEFT_LOBE = ((0.030, 0.026, 0.016), (0.026, -0.006, 0.004), (-6.0, 14.0, -12.0))
CAUDATE = ((0.012, 0.010, 0.016), (-0.004, 0.028, -0.004), (10.0, 0.0, 0.0))
FISSURE = ((0.007, 0.060, 0.030), (0.004, -0.004, -0.024), (0.0, 8.0, 6.0))
FOSSA = ((0.010, 0.016, 0.010), (-0.020, -0.028, -0.026), (20.0, 0.0, 0.0))
LOBE_BLEND_M, CAUDATE_BLEND_M, CARVE_BLEND_M = 0.008, 0.004, 0.003
BUMPS = {"seed": 15, "count": 14, "height_m": 0.002, "width_m": 0.02}  # `voxel_organ.bumps`
HALF_SIZE_M = (0.065, 0.050, 0.045)  # sampled box (half-sizes), larger than the organ
PITCHES_M = {"liver": (0.0015, 0.0015, 0.0025), "liver_tiny": (0.006, 0.006, 0.006)}  # file name → voxel pitch (m)


def liver_field() -> Field:
    """φ (m, negative inside) of the liver-like organ in {o}: lobes, fissure, fossa, seeded bumps."""
    lobes = smooth_union(ellipsoid_field(*RIGHT_LOBE), ellipsoid_field(*LEFT_LOBE), LOBE_BLEND_M)
    lobes = smooth_union(lobes, ellipsoid_field(*CAUDATE), CAUDATE_BLEND_M)
    carved = smooth_subtract(lobes, ellipsoid_field(*FISSURE), CARVE_BLEND_M)
    carved = smooth_subtract(carved, ellipsoid_field(*FOSSA), CARVE_BLEND_M)
    return bumps(carved, box_m=(0.1, 0.08, 0.06), **BUMPS)


if __name__ == "__main__":
    export_organ(liver_field(), HALF_SIZE_M, PITCHES_M, MODELS_DIR)
