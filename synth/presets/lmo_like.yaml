# The 8 real LM-O meshes dropped into clutter, seen by the LINEMOD Kinect intrinsics at 640x480,
# objects 0.35-1.5 m from the camera (as in LM-O: 346-1500 mm).
name: lmo_like
split: train
seed: 1
num_scenes: 20
frames_per_scene: 5
assets:
  source: bop
  path: ${BOP_PATH}/lmo/models   # BOP datasets live under $BOP_PATH (bop_toolkit convention)
  unit: mm
objects:
  targets: [6, 8]
  distractors: [0, 0]
workspace:
  kind: table
  half_extent: [0.3, 0.3]
camera:
  intrinsics: {preset: linemod}
  distance: [0.45, 1.3]
  elevation_deg: [20, 80]
  lookat_jitter: 0.05
  inplane_deg: [-20, 20]
annotation:
  visib_delta_mm: 15
output:
  depth_scale: 0.1
