# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Paper simulation A with modelling errors (section IV-A, Fig. 4): the same ellipsoid (1, 2.5, 4) cm and
# the same initial and desired poses as ellipsoid_exact.yaml, but the paper's L̂ is computed with
#   - semi-axes estimated 50 % too large: (1.5, 3.75, 6) cm;
#   - an organ pose estimate bMo_est = bMo · E, with E a rotation of 30° about the organ x axis
#     (θu = (30, 0, 0)°) and a translation error of +1 cm on each axis of {o}.
# The paper reports convergence despite these errors. The error directions matter: with this choice the
# closed loop converges in ≈ 25 s (24.6 s: python -m usvs.run at commit 191ec01), and a kinematic
# check still converges with any signs of the 1 cm offsets; many other rotation axes of the same 30°
# make the section leave the image.
version: 1
name: ellipsoid_errors
description: "Paper simulation A with errors (Fig. 4): +50 % semi-axes, 30 deg and 1 cm per axis on bMo."
seed: 0
duration_s: 60.0
organ:
  type: ellipsoid
  semi_axes_m: [0.01, 0.025, 0.04]
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
initial:
  pose: {position_m: [0.008, -0.010, 0.046], rotation_deg: [-85.5, 7.5, -24.2]}
desired:
  pose: {position_m: [-0.0063, -0.0075, 0.0414], rotation_deg: [-67.0, 24.4, -34.8]}
servo:
  gain: 1.5
  interaction: paper
  model:
    semi_axes_m: [0.015, 0.0375, 0.06]
    organ_pose_error: {position_m: [0.01, 0.01, 0.01], rotation_deg: [30.0, 0.0, 0.0]}
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 0.01
  frames: 5
imaging:
  mode: geometric
