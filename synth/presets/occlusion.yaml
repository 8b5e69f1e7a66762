# Occlusion stress set: the 8 real LM-O meshes in clutter (LINEMOD Kinect intrinsics, 640x480, Kinect v1
# depth). Every view is simulated once and re-rendered once per visible-fraction band with a distractor
# placed between the camera and one target (the same target for all bands of a view). The band is reached
# by measurement: the search renders depth, measures the target's bop19 visib_fract and adjusts the
# occluder; scene_conditions.json records per frame the requested band, the written visib_fract, in_band
# and, for a miss, why. Frames: im_id = view * 5 + band index.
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
  distance: [0.7, 1.2]        # room for an occluder beyond the Kinect's 0.3 m minimum range
  elevation_deg: [25, 75]
  lookat_jitter: 0.04
  inplane_deg: [-15, 15]
sensor:
  depth: {model: kinect_v1}
occlusion:
  max_tries: 12
  gap_m: 0.02
  min_target_visib: 0.8        # the target is picked among objects at least this visible before occluding
variations:
  factor: occlusion_band
  values: [[0.0, 0.2], [0.2, 0.4], [0.4, 0.6], [0.6, 0.8], [0.8, 1.0]]
