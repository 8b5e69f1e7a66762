# The 8 real LM-O meshes in rooms that look like a real capture (issue 15): floor, walls and ceiling at
# random distances, a desk larger than the workspace with clutter around it, larger boxes on the floor,
# procedural textures and randomised materials on every background surface, and a little colour jitter on
# the targets. Depth is valid almost everywhere, as in the real LM-O frames (about 95 %).
# Otherwise as lmo_like.yaml: LINEMOD Kinect intrinsics at 640x480, objects 0.35-1.5 m from the camera.
name: lmo_real
split: train
seed: 1
num_scenes: 20
frames_per_scene: 5
assets:
  source: bop
  path: ../../shared/real/lmo/models   # relative to this file
  unit: mm
objects:
  targets: [6, 8]
  distractors: [0, 0]
workspace:
  kind: table
  half_extent: [0.3, 0.3]
camera:
  intrinsics: {preset: linemod}
  # placeholder: camera poses fitted to LM-O (issue 15 item 3) will go here, e.g.
  #   from_dataset: {path: ${BOP_PATH}/lmo, split: test}
  distance: [0.45, 1.3]
  elevation_deg: [20, 80]
  lookat_jitter: 0.05
  inplane_deg: [-20, 20]
sensor:
  # placeholder: the Kinect parameters calibrated on LM-O (issue 15 item 4, `s2r calibrate-sensor`) will
  # replace the defaults here
  depth: {model: kinect_v1}
background:
  wall_distance_m: [1.6, 3.2]
  table_height_m: [0.7, 0.8]
  wall_height_m: [2.4, 3.0]
  desk_margin_m: [0.15, 0.7]
  desk_clutter: 10
  floor_clutter: 4
  clutter_size_m: [0.05, 0.25]
  distractor_prob: 0.4
textures:
  kinds: [plain, noise, stripes, checker, wood, marble]
  roughness: [0.4, 1.0]
  metallic: [0.0, 0.3]
  target_hue_jitter_deg: 6
  target_brightness_jitter: 0.15
annotation:
  visib_delta_mm: 15
output:
  depth_scale: 0.1
