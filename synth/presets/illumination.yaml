# Illumination stress set: the same LM-O scenes and views under a sweep of the total light level, from very
# dark to over-exposed: lighting.level multiplies every light and the ambient level, and lights the room, the
# desk and the objects alike (the lights' positions and colours and the depth noise are identical across
# values; 0.5 is lmo_real's level). For an azimuth or colour-temperature sweep use factor light_azimuth_deg
# (values in degrees) or color_temperature_k (kelvin) instead.
# The world is lmo_real.yaml's (room, desk and clutter, procedural textures, the camera fitted to the real LM-O
# test frames, the calibrated Kinect v1, LINEMOD intrinsics at 640x480), so the swept factor is the only thing
# that differs from a real-looking reference.
# Frames: im_id = view * 6 + value index.
name: illumination
split: test
seed: 12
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
  rgb: {shot_gain: 0.004, read_noise_std: 0.004}   # photon and read noise: visible in the dark values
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
  factor: lighting_level
  values: [0.05, 0.2, 0.5, 1.0, 2.0, 4.0]
