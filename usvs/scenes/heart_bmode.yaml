# yaml-language-server: $schema=../../docs/scene.schema.json
#
# The paper's in-vitro experiment (section IV-C, Fig. 8) in simulation: a heart-like mesh seen in B-mode
# images, a shaky contour (0.3 mm Gaussian noise on every contour point, like the paper's active snake
# "very shaky due to the ultrasound noise"), gain λ = 0.07. The paper's L̂ uses its rough ellipsoid
# approximation of the rabbit heart, semi-axes (1.3, 1, 1.8) cm, and a rough organ pose (here: 3 to 4 mm
# and about 7° off the true one).
#
# The heart mesh (models/heart.ply) is 3 × 2.5 × 4 cm, centred on {o}, long axis along the organ z axis
# (vertical, apex up). The image is 240 × 280 pixels of 0.2 mm (the probe's 4.8 × 5.6 cm) so the section
# fits with margin; the probe face is ≈ 2.6 cm above the centre and the desired cut is oblique, 4 mm from it.
# Like the paper's rabbit heart, it sits in water (imaging.bmode.preset: water_phantom; 7 MHz from the
# preset for 5.6 cm). The heart in soft tissue (speckle on both sides of the wall, the organ 5 dB brighter
# than the tissue around it, a capsule echo R ≈ 0.065, attenuation along every beam line) is
# the scene heart_tissue (there the segmentation starts from an operator's outline, imaging.outline_m).
# λ = 0.07 is slow (time constant ≈ 14 s), hence the long duration. Like a real servo on a shaky contour,
# the features go through a causal low-pass (servo.feature_filter, τ = 0.4 s: the image noise on the error
# cut to about a fifth, a lag short against 14 s) and the convergence test reads the filtered error; the
# tolerance 0.35 is 4.5 % of the initial error norm (7.71). The summary gives beside it the last image's
# unfiltered error (error_norm_final_measured) and the true sections' (error_norm_final_true, ground truth):
# the segmentation's error, which changes with the pose, leaves the true error above the measured one.
# benchmarks/paper_runs.py: converged at 85.8 s, filtered 4.1 %, measured 11 %, true 21 % of e0. With
# servo.interaction: estimated (normals learnt from the noisy contours) it converges too: seeds 1–5 in
# 61–88 s, L̂ a median 34 % from the exact L (benchmarks/normal_estimation.py --bmode).
version: 1
name: heart_bmode
description: "Paper in-vitro experiment (Fig. 8) in simulation: heart mesh, B-mode, noisy contour, lambda = 0.07."
seed: 0
duration_s: 120.0
organ:
  type: heart
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
initial:
  pose: {position_m: [-0.00165, 0.00257, 0.02657], rotation_deg: [-76.8, 24.2, -20.8]}
desired:
  pose: {position_m: [-0.0025, -0.0043, 0.0252], rotation_deg: [-68.3, 18.3, -26.1]}
servo:
  gain: 0.07
  interaction: paper
  feature_filter: {time_constant_s: 0.4}
  model:
    semi_axes_m: [0.013, 0.010, 0.018]
    organ_pose_error: {position_m: [0.003, -0.002, 0.004], rotation_deg: [5.0, -4.0, 3.0]}
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 0.35
  frames: 10
probe:
  image_width_m: 0.048
  image_depth_m: 0.056
imaging:
  mode: bmode
  contour_noise_m: 0.0003
  bmode:
    preset: water_phantom
    pixel_size_m: 0.0002
