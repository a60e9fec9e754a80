# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Beyond the paper: full 6-DOF positioning. With the five features of the paper many probe poses give the
# same section, so the probe reaches the desired image but not the desired pose. A sixth feature, the
# chiral principal-axes skew χ of the section (feature set paper_chi), makes the pose locally unique on this
# egg, whose two half-widths differ and whose ends differ: it keeps only mirror symmetries, which χ, being
# chiral, tells apart. The mesh is refined (0.8 mm edges) because χ, a third-order feature, is sensitive
# to facets. Its interaction row comes from the exact boundary form, and L̂ is taken at the mean of the
# current and desired features (the largest convergence domain for six features).
# Compare the final probe pose error with the five-feature law:
#   python -m usvs.run egg_six --set servo.features=paper
version: 1
name: egg_six
description: "Egg (fine mesh), six features (chi), exact L at the mean: reach the desired probe pose."
seed: 0
duration_s: 30.0
organ:
  type: egg
  semi_axes_m: [0.006, 0.008, 0.016]
  resolution_m: 0.0008
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
probe:
  image_width_m: 0.12
  image_depth_m: 0.12
initial:
  pose: {position_m: [0.004, -0.003, 0.022], rotation_deg: [-85.5, 7.5, -24.2]}
desired:
  pose: {position_m: [-0.002, -0.0034, 0.0196], rotation_deg: [-68.3, 18.3, -26.1]}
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
