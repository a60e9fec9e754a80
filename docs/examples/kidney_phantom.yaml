# yaml-language-server: $schema=../scene.schema.json
#
# Your own mesh, step by step (docs/your_own_scene.md): a kidney-like phantom, 6 cm long, from an STL in
# millimetres and scanner coordinates (kidney_phantom.stl, made by make_kidney_phantom.py). The organ frame {o}
# is put at its centre of volume (origin: centroid), axes those of the file: long axis z (vertical in the world),
# hilum towards +x. The probe poses are written relative to the organ's principal axes (major: the long axis,
# middle: the hilum's x axis, minor: y): the probe looks down the long axis with the image x axis towards the
# hilum, tilted 20° and turned 30°, the plane 4 mm off the centre; it starts about 8 mm and 11° away. The exact
# L̂ (the mesh's own normals); the ellipsoid below is the rough approximation the paper's L̂ needs:
#   python -m usvs.run docs/examples/kidney_phantom.yaml --set servo.interaction=paper --duration 60
version: 1
name: kidney_phantom
description: "User mesh walk-through: kidney-like STL in mm and scanner coordinates, exact L, geometric sections."
seed: 0
duration_s: 20.0
organ:
  type: mesh
  file: kidney_phantom.stl       # relative to this file
  units: mm
  origin: centroid               # {o} at the centre of volume, wherever the scanner put it
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
initial:
  pose:
    principal: {view: +major, image_x: -middle, depth_m: 0.047, rotation_deg: [12.0, 38.0, 0.0], offset_m: [0.005, 0.0, 0.001]}
desired:
  pose:
    principal: {view: +major, image_x: -middle, depth_m: 0.045, rotation_deg: [20.0, 30.0, 0.0], offset_m: [0.0, 0.0, 0.004]}
servo:
  gain: 1.5
  interaction: boundary
  model:
    semi_axes_m: [0.015, 0.012, 0.030]   # used only with servo.interaction=paper
convergence:
  tolerance: 0.01
  frames: 5
imaging:
  mode: geometric
