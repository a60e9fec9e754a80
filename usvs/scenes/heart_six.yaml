# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Beyond the paper: full 6-DOF positioning. With the five features of the paper many probe poses give the
# same section, so the probe reaches the desired image but not the desired pose. A sixth feature, the
# chiral principal-axes skew χ of the section (feature set paper_chi), makes the pose locally unique on this
# non-symmetric heart mesh; its interaction row comes from the exact boundary form, and L̂ is taken at
# the mean of the current and desired features (the largest convergence domain for six features).
# Compare the final probe pose error with the five-feature law:
#   python -m usvs.run heart_six --set servo.features=paper
version: 1
name: heart_six
description: "Heart mesh, six features (chi), exact L at the mean: reach the desired probe pose, not only the image."
seed: 0
duration_s: 30.0
organ:
  type: heart
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
probe:
  image_width_m: 0.12
  image_depth_m: 0.12
initial:
  pose: {position_m: [-0.00165, 0.00257, 0.02657], rotation_deg: [-76.8, 24.2, -20.8]}
desired:
  pose: {position_m: [-0.0025, -0.0043, 0.0252], rotation_deg: [-68.3, 18.3, -26.1]}
servo:
  gain: 1.5
  interaction: boundary
  estimate_at: mean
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
