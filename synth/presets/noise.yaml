# Depth-noise stress set: the same LM-O clutter scenes and views seen by each depth sensor model: exact
# depth, Gaussian noise, Kinect v1 (Nguyen et al. 2012 axial/lateral noise, 1/8 px disparity steps,
# projector shadows, grazing-angle dropout) and RealSense D400 (z^2 stereo error, edge invalidation).
# Labels are computed on each value's sensor depth. For a noise-level sweep of one model use
# factor noise_level (values multiply the configured sensor.depth model's noise).
# Frames: im_id = view * 4 + value index.
name: noise
split: test
seed: 14
num_scenes: 20
frames_per_scene: 4
assets:
  source: bop
  path: ${BOP_PATH}/lmo/models   # BOP datasets live under $BOP_PATH (bop_toolkit convention)
  unit: mm
objects:
  targets: [5, 8]
workspace:
  kind: table
  half_extent: [0.3, 0.3]
camera:
  intrinsics: {preset: linemod}
  distance: [0.45, 1.3]
  elevation_deg: [20, 80]
  inplane_deg: [-20, 20]
sensor:
  depth: {model: kinect_v1}
variations:
  factor: depth_sensor
  values:
    - none
    - {model: gaussian, sigma_m: 0.002, dropout: 0.01}
    - kinect_v1
    - realsense_d400
