# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Beyond the paper: a moving organ. The ellipsoid of simulation A (1, 2.5, 4) cm follows a breathing-like
# translation of 4 mm amplitude along the world z axis (and 1.5 mm along x) at 0.25 Hz (15 breaths a
# minute). The probe starts at the desired pose and must keep the desired section. The exact (boundary)
# interaction matrix is used, with the feature-drift compensation on: v = −L̂⁺(λe + ∂e/∂t^). Compare with
#   python -m usvs.run ellipsoid_moving --set servo.motion_compensation=false
version: 1
name: ellipsoid_moving
description: "Moving organ (4 mm, 0.25 Hz): keep the desired section, with motion compensation."
seed: 0
duration_s: 20.0
organ:
  type: ellipsoid
  semi_axes_m: [0.01, 0.025, 0.04]
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
  motion: {amplitude_m: [0.0015, 0.0, 0.004], frequency_hz: 0.25, phase_rad: 0.0}
probe:
  image_width_m: 0.12
  image_depth_m: 0.12
initial:
  pose: {position_m: [-0.0063, -0.0075, 0.0414], rotation_deg: [-67.0, 24.4, -34.8]}
desired:
  pose: {position_m: [-0.0063, -0.0075, 0.0414], rotation_deg: [-67.0, 24.4, -34.8]}
servo:
  gain: 1.5
  interaction: boundary
  motion_compensation: true
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 1.0e-6       # in effect never: a tracking task runs for its whole duration
  frames: 5
imaging:
  mode: geometric
