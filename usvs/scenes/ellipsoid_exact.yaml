# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Paper simulation A, exact model (Mebarki, Krupa & Chaumette, section IV-A, Fig. 3): a perfect
# ellipsoid with semi-axes (a1, a2, a3) = (1, 2.5, 4) cm, exactly known semi-axes and pose, the paper's
# interaction matrix (eqs 7, 20-23), gain λ = 1.5, 25 Hz images. The section edge is the exact cut of
# the organ surface (geometric mode). The default scene of `python -m usvs.run`.
#
# Frames: the organ frame {o} is world-aligned at (0.45, 0, 0.2) m (long axis a3 vertical); the probe
# looks down into it (probe depth y ≈ world −z, elevation z ≈ world +y), its face 4-5 cm above the organ
# centre. The desired cut is a generic oblique plane 4.9 mm from the centre (normal (0.60, 0.72, 0.34)
# in {o}): the true L_s has full rank 5 there (a cut through the centre or parallel to a principal plane
# would not). From the initial pose the scaled error norm is ≈ 18; the closed loop with the arm
# converges in ≈ 14 s (13.9 s: python -m usvs.run at commit 191ec01). The reached pose may differ
# from the desired one: many poses give the same ellipse (paper, section IV-A).
version: 1
name: ellipsoid_exact
description: "Paper simulation A (Fig. 3): exact ellipsoid (1, 2.5, 4) cm, exact model, lambda = 1.5."
seed: 0
duration_s: 30.0
organ:
  type: ellipsoid
  semi_axes_m: [0.01, 0.025, 0.04]
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
probe:
  image_width_m: 0.12
  image_depth_m: 0.12
initial:
  pose: {position_m: [0.008, -0.010, 0.046], rotation_deg: [-85.5, 7.5, -24.2]}
desired:
  pose: {position_m: [-0.0063, -0.0075, 0.0414], rotation_deg: [-67.0, 24.4, -34.8]}
servo:
  gain: 1.5
  interaction: paper
  estimate_at: current
  inverse: damped
  damping: 1.0e-9
  max_linear_speed_m_s: 0.05
  max_angular_speed_rad_s: 0.5
  model:
    semi_axes_m: null         # the true ones
    organ_pose: null          # the true bMo
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 0.01
  frames: 5
imaging:
  mode: geometric
  contour_noise_m: 0.0
record:
  enabled: true
  figure: true
