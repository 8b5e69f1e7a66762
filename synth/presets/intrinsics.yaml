# Intrinsics-invariance set: the same LM-O scenes and camera poses rendered under every camera preset of
# synth.config.CAMERA_PRESETS (LINEMOD Kinect, YCB-V uw and cmu, TUD-L, REAL275, CAMERA25; 640x480 each). Only
# cam_K changes between the values of a view (scene_camera.json holds it per frame), so a model's drop across
# values measures its dependence on the camera. The fitted camera stands about 1 m from the objects (0.95-2.1
# m), so YCB-V's long focal length (33 deg field of view) still sees them.
# The world is lmo_real.yaml's (room, desk and clutter, procedural textures, the camera fitted to the real LM-O
# test frames, the calibrated Kinect v1, LINEMOD intrinsics at 640x480), so the swept factor is the only thing
# that differs from a real-looking reference.
# Frames: im_id = view * 6 + value index.
name: intrinsics
split: test
seed: 13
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
  factor: camera
  values: [linemod, ycbv_uw, ycbv_cmu, tudl, real275, camera25]
