# yaml-language-server: $schema=../scene.schema.json
#
# Your own mesh, step by step (docs/your_own_scene.md): a kidney-like phantom, 6 cm long, from an STL in
# millimetres (kidney_phantom.stl, made by make_kidney_phantom.py). Its frame becomes the organ frame {o}:
# long axis z (vertical in the world), hilum towards +x. The probe looks down into it, the image plane
# turned 30° about the vertical from the organ's x–z plane and tilted 20°, 4 mm from the centre; it
# starts 7.6 mm and 11.3° away (docs/examples/probe_pose.py gives both poses). The exact L̂ (the mesh's
# own normals); the ellipsoid below is the rough approximation the paper's L̂ needs:
#   python -m usvs.run docs/examples/kidney_phantom.yaml --set servo.interaction=paper --duration 60
version: 1
name: kidney_phantom
description: "User mesh walk-through: kidney-like STL in mm, exact L, geometric sections."
seed: 0
duration_s: 20.0
organ:
  type: mesh
  file: kidney_phantom.stl       # relative to this file
  scale: 0.001                   # the STL is in mm
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
initial:
  pose: {position_m: [0.0094, -0.0039, 0.0462], rotation_deg: [-74.9, -25.8, 31.9]}
desired:
  pose: {position_m: [0.0058, -0.0101, 0.0437], rotation_deg: [-68.3, -18.3, 26.1]}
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
