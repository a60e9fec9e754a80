# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Beyond the paper, on a shape with no symmetry at all: full 6-DOF positioning on the CT-like kidney (a
# voxelised, marching-cubed segmentation with its staircase) with no shape model. Six features, the paper's
# five and the chiral principal-axes skew χ (feature set paper_chi), make the probe pose locally unique; L̂
# is the boundary form with the surface normals learnt online from the contours and the probe's measured
# motion (interaction estimated, at the current image). The out-of-plane dither that lets the estimator
# learn stops once the normals are learnt, so it leaves no residual error.
# Desired pose: the image plane of `usvs.imaging.poses.suggest_poses` (lowest six-feature condition), moved in
# that plane so the section lies near the top of the image, and the organ turned in the world so the probe
# looks straight down at it; initial: 5 mm / 10° away.
# Success over random 5 mm / 10° starts: benchmarks/six_features.py.
version: 1
name: kidney_six
description: "CT-like kidney, six features (chi), estimated L̂ at the current image: reach the desired probe pose."
seed: 0
duration_s: 30.0
organ:
  type: kidney
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [-72.37, -45.84, -0.0]}
probe:
  image_width_m: 0.12
  image_depth_m: 0.12
initial:
  pose: {position_m: [0.01359, -0.02837, 0.00419], rotation_deg: [-16.1, 57.95, 31.01]}
desired:
  pose: {position_m: [0.00905, -0.03017, 0.00315], rotation_deg: [-22.68, 64.34, 25.94]}
servo:
  gain: 1.5
  interaction: estimated
  estimate_at: current
  features: paper_chi
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 0.01
  frames: 5
imaging:
  mode: geometric
