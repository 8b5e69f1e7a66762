# Illumination stress set: the same LM-O clutter scenes and views under a sweep of the total light level,
# from very dark to over-exposed (lighting.level multiplies every light and the ambient level; the lights'
# positions, colours and the depth noise are identical across values). For an azimuth or colour-temperature
# sweep use factor light_azimuth_deg (values in degrees) or color_temperature_k (kelvin) instead.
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
workspace:
  kind: table
  half_extent: [0.3, 0.3]
camera:
  intrinsics: {preset: linemod}
  distance: [0.5, 1.2]
  elevation_deg: [20, 80]
  inplane_deg: [-20, 20]
lighting:
  num_lights: [1, 2]
  kinds: [point, spot]
  intensity: [2.0, 4.0]
  shadows: true
sensor:
  depth: {model: kinect_v1}
  rgb: {shot_gain: 0.004, read_noise_std: 0.004}
variations:
  factor: lighting_level
  values: [0.05, 0.2, 0.5, 1.0, 2.0, 4.0]
