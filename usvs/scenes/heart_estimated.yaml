# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Beyond the paper: model-free servoing on the heart-like mesh. The interaction matrix is the exact
# boundary form, but with surface normals estimated online from the successive contours and the probe's
# measured motion (usvs.vision.normal_estimation): no ellipsoid model, no organ pose. A small out-of-plane
# dither runs until the normals are learnt. The recording shows the L̂ error against the exact L
# (servo/interaction_error). Compare with the paper's L̂ on its rough ellipsoid (1.3, 1, 1.8) cm:
#   python -m usvs.run heart_estimated --set servo.interaction=paper
# The tolerance is 0.05 (not 0.01 as on the ellipsoid): with the estimated normals the last 0.03 of
# scaled error (0.3 mm² of area, all else below 0.005) decays very slowly, because near convergence the
# probe barely moves out of plane, the estimate is no longer refined, and the area row, where the slope
# factors of the two sides nearly cancel, is the least accurate one.
version: 1
name: heart_estimated
description: "Heart mesh, geometric sections, model-free L̂ from online normal estimation, lambda = 1.5."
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
  interaction: estimated
  model:
    semi_axes_m: [0.013, 0.010, 0.018]   # used only when run with servo.interaction=paper
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 0.05
  frames: 5
imaging:
  mode: geometric
