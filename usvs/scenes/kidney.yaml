# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Beyond the paper: the bean-shaped CT-like kidney (~11 × 6 × 5 cm, hilum concavity, voxel staircase),
# geometric sections, the paper's five features with the model-free L̂
# (normals estimated online, as heart_estimated). The desired pose is the principal-plane cut (the candidates
# of usvs.imaging.poses.suggest_poses) of best six-feature condition whose section fits the 12 cm image, with
# the probe face 15 mm above the section; the organ is turned so that the probe looks down. The initial pose
# is 15 mm / 15° from the desired one (the second random draw whose section fits the image, looking down). Far from the goal L̂ is ill-conditioned on the staircase surface and
# the saturated twist of eq 28 swings from image to image (chattering); the law smooth_saturation bounds how
# fast the saturated twist changes (usvs.vision.servo.SmoothSaturationLaw). Compare:
#   python -m usvs.run kidney --set servo.law=pseudo_inverse
# Convergence domain with five and six features: python benchmarks/convergence_domain.py.
version: 1
name: kidney
description: "CT-like kidney, geometric sections, five features, model-free L̂ from online normal estimation."
seed: 0
duration_s: 30.0
organ:
  type: kidney
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [72.79, 48.9, 0.0]}  # turned so the probe looks down
probe:
  image_width_m: 0.12
  image_depth_m: 0.12
initial:
  pose: {position_m: [-0.02175, 0.0367, 0.02124], rotation_deg: [105.86, 50.11, -99.11]}
desired:
  pose: {position_m: [-0.02449, 0.03407, 0.00673], rotation_deg: [122.17, 39.36, -97.22]}
servo:
  gain: 1.5
  interaction: estimated
  law: smooth_saturation
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 0.05
  frames: 5
imaging:
  mode: geometric
