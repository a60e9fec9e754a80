# yaml-language-server: $schema=../../../docs/scene.schema.json
#
# Test scene: kidney_six.yaml (the CT-like kidney, six features, estimated L̂ at the current image, the same
# 5 mm / 10° start) with slow loop rates (25 / 100 / 200 Hz) and a high gain, so the loop runs in a few seconds
# of wall time. The full kidney mesh, not kidney_tiny: on its 6 mm voxels the section's third-order moments are
# mostly staircase, and six features have other solutions 3 mm / 6° from the desired pose.
version: 1
name: liver_six_short
description: "Test: six features, estimated L̂ at the current image, CT-like kidney, 5 mm / 10° start, fast rates."
duration_s: 10.0
organ:
  type: liver
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
probe:
  image_width_m: 0.12
  image_depth_m: 0.12
initial:
  pose: {position_m: [-0.00088, -0.05729, -0.02223], rotation_deg: [17.26, -27.15, -3.08]}
desired:
  pose: {position_m: [-0.00542, -0.05629, -0.02039], rotation_deg: [15.38, -24.3, -12.61]}
servo:
  gain: 3.0
  interaction: estimated
  estimate_at: current
  features: paper_chi
rates:
  image_hz: 25
  control_hz: 100
  physics_dt_s: 0.005
convergence:
  tolerance: 0.01
  frames: 3
imaging:
  mode: geometric
