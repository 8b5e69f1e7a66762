# Depth-noise stress set: the same LM-O scenes and views seen by each depth sensor model: exact depth, Gaussian
# noise, the Kinect v1 calibrated on the real LM-O depth (Nguyen et al. 2012 axial/lateral noise, 1/8 px
# disparity steps, projector shadows, grazing-angle dropout; the parameters of lmo_real.yaml) and RealSense
# D400 (z^2 stereo error, edge invalidation). Labels are computed on each value's sensor depth. For a
# noise-level sweep of one model use factor noise_level (values multiply the configured sensor.depth model's
# noise).
# The world is lmo_real.yaml's (room, desk and clutter, procedural textures, the camera fitted to the real LM-O
# test frames, the calibrated Kinect v1, LINEMOD intrinsics at 640x480), so the swept factor is the only thing
# that differs from a real-looking reference.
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
  distractors: [0, 0]
workspace:
  kind: table
  half_extent: [0.3, 0.3]
camera:
  intrinsics: {preset: linemod}
  from_dataset: {path: "${BOP_PATH}/lmo", split: test}
sensor:
  # as lmo_real.yaml: s2r calibrate-sensor $BOP_PATH/lmo --split test --model kinect_v1
  depth: {model: kinect_v1, axial_noise_scale: 1.8, dark_dropout_prob: 0.0, max_incidence_deg: 76.5,
          lateral_noise_scale: 1.0}
background:
  wall_distance_m: [1.6, 3.2]
  table_height_m: [0.7, 0.8]
  wall_height_m: [2.4, 3.0]
  desk_margin_m: [0.15, 0.7]
  desk_clutter: 10
  floor_clutter: 4
  clutter_size_m: [0.05, 0.25]
  distractor_prob: 0.4
lighting:
  level: 0.5   # as lmo_real.yaml (LM-O's brightness with the colours decoded)
textures:
  kinds: [plain, noise, stripes, checker, wood, marble]
  roughness: [0.4, 1.0]
  metallic: [0.0, 0.3]
  target_hue_jitter_deg: 6
  target_brightness_jitter: 0.15
  color_space: srgb
annotation:
  visib_delta_mm: 15
physics:
  max_hull_vertices: 128
  placement: upright_z
  drop_height_m: [0.002, 0.01]
output:
  depth_scale: 0.1
  rgb_png: fast
  exr_compression: htj2k
variations:
  factor: depth_sensor
  values:
    - none
    - {model: gaussian, sigma_m: 0.002, dropout: 0.01}
    - {model: kinect_v1, axial_noise_scale: 1.8, dark_dropout_prob: 0.0, max_incidence_deg: 76.5,
       lateral_noise_scale: 1.0}
    - realsense_d400
