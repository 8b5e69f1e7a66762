# Intrinsics-invariance set: the same LM-O clutter scenes and camera poses rendered under every camera
# preset of synth.config.CAMERA_PRESETS (LINEMOD Kinect, YCB-V uw and cmu, TUD-L, REAL275, CAMERA25; 640x480 each). Only
# cam_K changes between the values of a view (scene_camera.json holds it per frame), so a model's drop
# across values measures its dependence on the camera. Frames: im_id = view * 6 + value index.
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
workspace:
  kind: table
  half_extent: [0.25, 0.25]
camera:
  intrinsics: {preset: linemod}
  distance: [0.8, 1.2]        # YCB-V's long focal length (33 deg field of view) still sees the table centre
  elevation_deg: [25, 75]
  lookat_jitter: 0.03
  inplane_deg: [-15, 15]
sensor:
  depth: {model: kinect_v1}
variations:
  factor: camera
  values: [linemod, ycbv_uw, ycbv_cmu, tudl, real275, camera25]
