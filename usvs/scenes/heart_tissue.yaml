# yaml-language-server: $schema=../../docs/scene.schema.json
#
# heart_bmode's heart, poses, gain (λ = 0.07) and paper's L̂, imaged in soft tissue instead of water: speckle
# on both sides of the wall, the heart 5 dB brighter than the tissue around it, a capsule echo R ≈ 0.065,
# attenuation along every beam line, a texture fixed in the tissue (imaging.bmode.preset: soft_tissue), 7 MHz
# from the preset for 5.6 cm. A region grown from the image alone leaks into texture as bright as the organ,
# so, as the paper's snake is initialised by hand, an operator's rough outline of the heart in the desired
# image (imaging.outline_m, twelve points drawn on the B-mode image, not from the section) starts the
# segmentation: the outline is moved as a whole onto the organ and refined (usvs.imaging.align), then the
# tracker follows the organ image to image. The features go through the same causal low-pass as heart_bmode
# (τ = 0.4 s); the tolerance 0.35 is ≈ 5 % of the initial error norm.
version: 1
name: heart_tissue
description: "heart_bmode in soft tissue: B-mode speckle both sides of the wall, an operator's outline, lambda = 0.07."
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
  outline_m: [[0.0011, 0.0081], [-0.0039, 0.0117], [-0.0079, 0.0191], [-0.0103, 0.0281], [-0.0089, 0.0361],
              [-0.0039, 0.0411], [0.0041, 0.0425], [0.0111, 0.0391], [0.0133, 0.0321], [0.0127, 0.0241],
              [0.0101, 0.0161], [0.0061, 0.0101]]
  bmode:
    preset: soft_tissue
    pixel_size_m: 0.0002
