# yaml-language-server: $schema=../../../docs/scene.schema.json
#
# Test scene: kidney_six.yaml (the CT-like kidney, six features, estimated L̂ at the current image, the same
# 5 mm / 10° start) with slow loop rates (25 / 100 / 200 Hz) and a high gain, so the loop runs in a few seconds
# of wall time. The full kidney mesh, not kidney_tiny: on its 6 mm voxels the section's third-order moments are
# mostly staircase, and six features have other solutions 3 mm / 6° from the desired pose.
version: 1
name: kidney_six_short
description: "Test: six features, estimated L̂ at the current image, CT-like kidney, 5 mm / 10° start, fast rates."
duration_s: 8.0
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
