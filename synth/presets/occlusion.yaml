# Occlusion stress set in the realistic world of lmo_real.yaml (room, desk and clutter, procedural textures, the
# camera fitted to the real LM-O test frames, the calibrated Kinect v1): the 8 real LM-O meshes, every view
# simulated once and re-rendered once per visible-fraction band with an occluder in front of one target (the same
# target for all bands of a view), so the band is the only thing that differs from a real-looking reference.
# Occluder in use: `occlusion.mode: supported`. A built-in object stands on the table or desk, in a resting pose
# MuJoCo settled it into, on the camera-target line's projection onto the table and clear of every object (hull
# contacts); the search picks the model, resting pose and position (lateral offset) and measures the target's
# bop19 visib_fract on a depth render until it lies in the band. `mode: floating` (the earlier set) floats the
# occluder on the line of sight instead, as near as 8 cm to the camera. A target already inside the band (the last
# one, usually) gets no occluder. scene_conditions.json records per frame the requested band, the written
# visib_fract, in_band, why for a miss, the mode and each occluder's support, resting pose and world pose.
# Frames: im_id = view * 5 + band index.
name: occlusion
split: test
seed: 11
num_scenes: 20
frames_per_scene: 4
assets:
  source: bop
  path: ${BOP_PATH}/lmo/models   # BOP datasets live under $BOP_PATH (bop_toolkit convention)
  unit: mm
objects:
  targets: [4, 6]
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
  max_hull_vertices: 128   # as lmo_real.yaml; the occluders' resting poses and clearance use the same hulls
  placement: upright_z
  drop_height_m: [0.002, 0.01]
occlusion:
  mode: supported
  max_tries: 12
  gap_m: 0.01                  # between the occluder's footprint and the target's, along the line of sight
  min_target_visib: 0.9        # the target is picked among objects at least this visible before occluding
output:
  depth_scale: 0.1
  rgb_png: fast
  exr_compression: htj2k
variations:
  factor: occlusion_band
  values: [[0.0, 0.2], [0.2, 0.4], [0.4, 0.6], [0.6, 0.8], [0.8, 1.0]]
