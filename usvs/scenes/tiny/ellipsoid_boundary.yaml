# yaml-language-server: $schema=../../../docs/scene.schema.json
#
# Tiny test scene: ellipsoid_short.yaml with the boundary (contour integral) interaction matrix built
# from the true surface normals of the mesh faces the image plane cuts: exact up to the meshing, so it
# should converge faster than the paper's L̂ from the same start.
version: 1
name: ellipsoid_boundary
description: "Test: boundary interaction on a coarse ellipsoid, 2 s."
duration_s: 2.0
organ:
  type: ellipsoid
  semi_axes_m: [0.01, 0.025, 0.04]
  resolution_m: 0.004
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
initial:
  pose: {position_m: [-0.0051, -0.0077, 0.0427], rotation_deg: [-65.9, 23.7, -33.3]}
desired:
  pose: {position_m: [-0.0063, -0.0075, 0.0414], rotation_deg: [-67.0, 24.4, -34.8]}
servo:
  gain: 3.0
  interaction: boundary
rates:
  image_hz: 25
  control_hz: 100
  physics_dt_s: 0.005
convergence:
  tolerance: 1.0
  frames: 3
