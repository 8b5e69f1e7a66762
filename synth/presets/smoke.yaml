# Smoke scenes: tiny, deterministic, seconds to generate. Used by the Quick start and CI.
name: smoke
split: train
seed: 0
num_scenes: 2
frames_per_scene: 2
assets:
  source: builtin
  obj_ids: [1, 2, 3, 4, 5, 6]
objects:
  targets: [3, 3]
  distractors: [0, 0]
workspace:
  kind: table
  half_extent: [0.2, 0.2]
physics:
  max_time_s: 3.0
camera:
  intrinsics: {preset: linemod, width: 160, height: 120}
  distance: [0.45, 0.6]
  elevation_deg: [35, 70]
  lookat_jitter: 0.02
  inplane_deg: [-10, 10]
annotation:
  visib_delta_mm: 15
output:
  depth_scale: 0.1
