# yaml-language-server: $schema=../../docs/scene.schema.json
#
# Paper simulation B (section IV-B, Fig. 6): an egg-shaped object seen in simulated B-mode images of
# 180 × 210 pixels of 0.2 mm (the probe's 3.6 × 4.2 cm field of view), the contour extracted from the image,
# gain λ = 0.3. Like the paper's phantom, the egg sits in water (imaging.bmode.preset: water_phantom: an
# anechoic medium, a wall echo from the impedance step, attenuation inside the egg, the image's own TGC),
# imaged at 7.5 MHz. The
# paper's L̂ uses its rough estimates: semi-axes (0.56, 0.8, 1.65) cm and an organ position off by
# (2, −2, 3) mm (the paper gives its estimate as ᵇpₒ = (1.72, 2.69, 2.4, 0, 0, 0) (cm, deg) in its own
# frames; here it is an offset on the true pose).
#
# The egg's half extents are (0.6, 0.8, 1.6) cm, long axis along the organ z axis, vertical in the world.
# The probe face is ≈ 2 cm above the centre so that the section (≤ 3.2 cm long) fits in the image; the
# desired cut is oblique, 3 mm from the centre. Convergence tolerance is looser than in geometric mode:
# the extracted contour is noisy; 0.25 is 2 % of the initial error norm (12.2), read on the features after
# the causal low-pass a real servo runs on them (servo.feature_filter, τ = 0.4 s, short against the loop's
# 1/λ ≈ 3.3 s; docs/design.md §6). The true sections' error at the end (error_norm_final_true, ground truth)
# stays near 5 % of it: the segmentation's error changes with the pose, which no filter in time removes.
version: 1
name: egg_bmode
description: "Paper simulation B (Fig. 6): egg in B-mode images, rough estimates, lambda = 0.3."
seed: 0
duration_s: 40.0
organ:
  type: egg
  semi_axes_m: [0.006, 0.008, 0.016]
  pose: {position_m: [0.45, 0.0, 0.2], rotation_deg: [0.0, 0.0, 0.0]}
initial:
  pose: {position_m: [0.004, -0.003, 0.022], rotation_deg: [-85.5, 7.5, -24.2]}
desired:
  pose: {position_m: [-0.002, -0.0034, 0.0196], rotation_deg: [-68.3, 18.3, -26.1]}
servo:
  gain: 0.3
  interaction: paper
  feature_filter: {time_constant_s: 0.4}
  model:
    semi_axes_m: [0.0056, 0.008, 0.0165]
    organ_pose_error: {position_m: [0.002, -0.002, 0.003], rotation_deg: [0.0, 0.0, 0.0]}
rates:
  image_hz: 25
  control_hz: 250
  physics_dt_s: 0.002
convergence:
  tolerance: 0.25
  frames: 10
probe:
  image_width_m: 0.036
  image_depth_m: 0.042
imaging:
  mode: bmode
  bmode:
    preset: water_phantom
    pixel_size_m: 0.0002
    frequency_mhz: 7.5
