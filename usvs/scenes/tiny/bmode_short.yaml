# yaml-language-server: $schema=../../../docs/scene.schema.json
#
# Tiny test scene: egg_bmode.yaml in 2 s with a small B-mode image (96 × 96 pixels of 0.4 mm, 3.84 cm
# square), a coarse egg mesh (2 mm edges), slow loop rates, a start close to the goal (≈ 3 mm, 3.4°;
# scaled error norm ≈ 7.6) and a higher gain than the paper's 0.3.
version: 1
name: bmode_short
description: "Test: egg in small B-mode images, paper interaction, 2 s."
duration_s: 2.0
organ:
  type: egg
  semi_axes_m: [0.006, 0.008, 0.016]
  resolution_m: 0.002
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
initial:
  pose: {position_m: [-0.0001, -0.0042, 0.0218], rotation_deg: [-66.0, 17.2, -23.8]}
desired:
  pose: {position_m: [-0.002, -0.0034, 0.0196], rotation_deg: [-68.3, 18.3, -26.1]}
servo:
  gain: 2.0
  interaction: paper
  model:
    semi_axes_m: [0.0056, 0.008, 0.0165]
rates:
  image_hz: 25
  control_hz: 100
  physics_dt_s: 0.005
convergence:
  tolerance: 1.0
  frames: 3
probe:
  image_width_m: 0.0384
  image_depth_m: 0.0384
imaging:
  mode: bmode
  bmode:
    preset: water_phantom
    pixel_size_m: 0.0004
    frequency_mhz: 7.5
