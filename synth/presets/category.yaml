# REAL275-style category-level scenes (FS-Net, NOCS protocol): procedural instances of the six NOCS
# categories (bottle, bowl, camera, can, laptop, mug) dropped on a table and seen at the REAL275
# intrinsics, 640x480. Instances are in the canonical NOCS-like frame (y up, front +z, origin at the box
# centre, metric size). The per-instance size (tight box, metres) is in models/models_meta.json and, per
# frame, in scene_conditions.json under 'instances' (obj_id, name, category, size_m).
name: category
split: train
seed: 5
num_scenes: 50
frames_per_scene: 5
assets:
  source: category
  instances_per_category: 3
  seed: 0
objects:
  targets: [4, 6]
  distractors: [0, 0]
workspace:
  kind: table
  half_extent: [0.3, 0.3]
physics:                      # REAL275 objects stand upright: release each instance y up (NOCS up = table
  placement: upright          # normal), random yaw, tilt 0-3 deg, lowest point 2-10 mm above the table, so it
  drop_height_m: [0.002, 0.01]  # settles standing (widest first; ~96 % within 5 deg, crowded ones are stacked)
camera:
  intrinsics: {preset: real275}
  distance: [0.5, 1.0]
  elevation_deg: [25, 70]
  lookat_jitter: 0.05
  inplane_deg: [-10, 10]
sensor:
  depth: {model: kinect_v1}    # REAL275 depth is structured light (PrimeSense family)
  rgb: {shot_gain: 0.002, read_noise_std: 0.004, blur_sigma_px: 0.5}
annotation:
  visib_delta_mm: 15
output:
  depth_scale: 0.1
