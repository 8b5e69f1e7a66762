# lmo_real's world (rooms, textures, fitted camera, calibrated Kinect v1; see lmo_real.yaml) laid out as real
# LM-O is (issue 31): every frame carries all 8 LM-O objects, packed close together on the table so that they
# touch, lean and hide each other (physics.placement crowded_z), on a desk that fills the view.
# `s2r fit-camera $BOP_PATH/lmo` prints what is fitted to the real frames (camera views, targets per frame,
# visibility).
name: lmo_desk
split: train
seed: 1
num_scenes: 20
frames_per_scene: 5
assets:
  source: bop
  path: ${BOP_PATH}/lmo/models   # BOP datasets live under $BOP_PATH (bop_toolkit convention)
  unit: mm
objects:
  # the targets of each scene: the objects of one real LM-O scene (synth.layout_fit; `s2r fit-camera
  # $BOP_PATH/lmo` prints them): all 8, in every scene. A real frame annotates 7 of them when one is out of
  # view (2 of the 24); a generated frame's GT has all 8, visible or not.
  from_dataset: {path: "${BOP_PATH}/lmo", split: test}
  # one or two built-in objects join the cluster, as the unannotated LINEMOD objects (the benchvise at the
  # centre) stand among LM-O's eight and hide them
  distractors: [1, 2]
workspace:
  kind: table
  half_extent: [0.3, 0.3]
camera:
  intrinsics: {preset: linemod}
  # the fitted look-at offsets are measured from the real GT objects' centroid: apply them from the targets'
  # centroid at rest (look_at: objects), not from the table top 5 cm below it (lmo_real: objects 3 cm nearer
  # than in real LM-O, median camera-to-object distance 1.05 m against 1.08 m)
  from_dataset: {path: "${BOP_PATH}/lmo", split: test, look_at: objects}
sensor:
  # s2r calibrate-sensor $BOP_PATH/lmo --split test --model kinect_v1 (real frame 3; W1 of object-centred
  # interior residuals to the real ones: default 1.397 mm, fitted 0.545 mm). invalid_margin_px: real frame 3's
  # registered Kinect depth has no pixel in its left 7 columns (87-44 % empty in the next 5) and top 2 rows
  # (96-62 % in the next 3), 1.2 % + 0.5 % of the frame where the rest loses 1.9 %: the bands the depth camera
  # does not see once registered to the RGB camera (lmo_real, whose bytes the zoo's cards pin, has none)
  depth: {model: kinect_v1, axial_noise_scale: 1.8, dark_dropout_prob: 0.0, max_incidence_deg: 76.5,
          lateral_noise_scale: 1.0, invalid_margin_px: [8, 4, 0, 0]}
background:
  # a work surface like LM-O's (synth/desk.py): the desk reaches 0.2-1.2 m beyond the workspace on each side
  # (walls 1.2-2.4 m away), LM-O's marker board under the objects, up to 10 papers, boards and prints around
  # and under it, up to 24 shapes and distractor meshes standing within 0.8 m of the workspace's edge.
  # s2r gap against $BOP_PATH/lmo, 20 scenes x 5 frames, lmo_real's background keys -> these (same code): RGB
  # W1 15.2 -> 13.1, gradient 6.9 -> 4.9, off-surface share 0.166 -> 0.142 (lmo_real 0.148), valid depth
  # 0.039 -> 0.041 (lmo_real 0.046), depth in boxes 23.6 -> 22.4 mm. A desk reaching 2 m leaves less room
  # in the picture but, seen at LM-O's low elevations, its grazing top loses the Kinect's depth (valid depth
  # W1 0.05-0.07); 30 items within 0.5 m stood in front of the targets (depth in boxes 31.7 mm).
  wall_distance_m: [1.2, 2.4]
  table_height_m: [0.7, 0.8]
  wall_height_m: [2.4, 3.0]
  desk_margin_m: [0.2, 1.2]
  desk_fine_reach_m: 0.9
  desk_clutter: 24
  clutter_reach_m: 0.8
  floor_clutter: 4
  clutter_size_m: [0.05, 0.25]
  distractor_prob: 0.4
  flat_items: 10
  flat_size_m: [0.15, 0.5]
  flat_reach_m: 0.7
  marker_board_m: 0.5
lighting:
  # LM-O's brightness with the colours decoded (textures.color_space: srgb): mean RGB of 500 frames
  # [91, 80, 73] against the 24 real frames' [84, 80, 77], colours in the GT boxes near the real ones
  # (level 0.15 matched the mean with the colours read as linear, every object grey and flat; issue 15:
  # real LM-O detector mAP@0.5 0.191 -> 0.252 at the issue's budget, docs/benchmarks/DETECTOR.md)
  level: 0.5
  # directional lights that cast shadows (synth.render: pyrender's shadow maps, drawn by the deferred pass too):
  # the objects shade the desk and each other as under real LM-O's room light. Real LM-O detector mAP@0.5 at
  # the issue's budget, with the toy car on the least visible target: seeds 0-3 0.527, 0.428, 0.449, 0.432 (mean
  # 0.459); the same lights unshadowed, seeds 0, 1: 0.423, 0.410; the detector's boxes on the real frames 1.21 ->
  # 1.07-1.12 x the real bbox_visib (median width). Each light's map is one more pass over the casters (merged
  # into one mesh: LM-O's scans clustered to the map's texel, the room's surfaces uncut, synth.shadow_casters and
  # BackgroundMesh.shadow) and 16 gathered comparisons per pixel: the render stage ~160 -> ~250 ms of CPU per
  # frame (docs/benchmarks/DETECTOR.md, REALISM.md)
  kinds: [directional]
  shadows: true
  # a room's diffuse light: ambient 0.3-0.5 (the default 0.1-0.3), times the level, lifts the shadowed sides
  # as real LM-O's room light does. s2r gap (test split) object colour 21.8 -> 16.8 (lmo_real 18.8), RGB levels
  # 9.0 -> 10.9 (12.2); real LM-O detector mAP@0.5 at the issue's budget, seeds 0-3: 0.548, 0.484, 0.498, 0.506,
  # every object's AP50 >= 0.1 on seeds 0, 1, 3 (0.485, 0.443, 0.433, 0.412 with the default ambient); with the
  # faster shadow maps of now (the images differ a little): 0.502, 0.489, 0.472, 0.454, every object >= 0.12
  # (docs/benchmarks/DETECTOR.md)
  ambient: [0.3, 0.5]
textures:
  kinds: [plain, noise, stripes, checker, wood, marble]
  roughness: [0.4, 1.0]
  metallic: [0.0, 0.3]
  target_hue_jitter_deg: 6
  # each target's colours scaled by 0.7-1.3 per scene (lmo_real's 0.85-1.15): the real frames show LM-O's objects
  # darker or brighter than the renders by more than that (s2r gap's object colour: the cat's box middle 132/81/79
  # against the rendered 153/97/102, the can 188/188/172 against 160/149/138). Real LM-O detector mAP@0.5 at the
  # issue's budget, seeds 0-3: 0.461, 0.458, 0.463, 0.495 -> 0.543, 0.547, 0.478, 0.489, every object's AP50 >= 0.1
  # on seeds 0, 1, 3 (before: 1, 3; the eggbox 0.03-0.40 -> 0.20-0.51); the hue jitter widened too (12 deg) lifts
  # the mAP less and loses the cat (docs/benchmarks/DETECTOR.md)
  target_brightness_jitter: 0.3
  # the BOP models' vertex colours are camera sRGB: decode them to linear albedo before shading
  color_space: srgb
annotation:
  visib_delta_mm: 15
physics:
  # collide the scanned meshes through hulls of at most 128 of their 800-2400 hull vertices: the drop model
  # compiles 5x faster and a resting object dips at most about 0.5 mm into the table (issue 15 throughput)
  max_hull_vertices: 128
  # every real LM-O object stands with its model +z along the table normal: release the targets that way,
  # from just above the table (issue 15: with textures.color_space srgb, real LM-O detector mAP@0.5
  # 0.252 -> 0.305 at the issue's budget; docs/benchmarks/DETECTOR.md)
  placement: crowded_z
  drop_height_m: [0.002, 0.01]
  # crowded_z (synth.crowding): released upright as upright_z, but packed at the table's centre, the
  # distractors in the middle (as LM-O's unannotated benchvise stands among its eight), the targets around them
  # in a random order, each footprint 0-5 mm from its neighbours' (the gap drawn per scene, recorded in
  # scene_conditions.json under physics.crowding with the cluster radius and the objects that came to rest
  # leaning). s2r gap against $BOP_PATH/lmo, 20 scenes x 5 frames: visibility W1 0.069 (lmo_real 0.157),
  # depth_in_boxes 24.0 mm (24.4); 0-10 mm: 0.073 and 23.3; 2-3 distractors: 0.065 and 26.9 (more occluders in
  # the boxes than real frame 3, the one real frame with depth, shows); targets first, widest first: 0.041, 35.3
  cluster_gap_m: [0.0, 0.005]
  # the targets take their places least visible first (synth.crowding): each draws an aimed visibility from its
  # own object's real visib_fract in objects.from_dataset (LM-O hides its ape and eggbox most, median 40 % and
  # 46 % visible, and shows its duck and holepuncher whole), so the most hidden stand next to the middle.
  # s2r gap (test split): visible fraction per object W1 0.152 -> 0.139, visibility 0.053 -> 0.059, depth in
  # boxes 25.7 -> 26.3 mm; real LM-O detector mAP@0.5 at the issue's budget, seeds 0-3: 0.392, 0.381, 0.396,
  # 0.406 -> 0.442, 0.394, 0.409, 0.433 (docs/benchmarks/DETECTOR.md)
  crowding_order: visibility
  # LM-O's red toy car (a built-in extra, synth/assets/manifest.yaml: a red hatchback), unannotated, released on
  # the eggbox (obj_id 10) of every scene, as real LM-O's lies on its eggbox in every frame, and the eggbox stands
  # apart at the cluster's edge, 3-10 cm from the others (scatter_gap_m; placed last), as real LM-O's stands at
  # the marker board's corner. Real LM-O detector mAP@0.5 at the issue's budget (the default ambient light), seeds
  # 0-3: 0.485, 0.443, 0.433, 0.412 (eggbox AP50 0.28, 0.13, 0.08, 0.11); the car on the least visible target, in
  # the middle: 0.527, 0.428, 0.449, 0.432 (eggbox 0.00-0.06); docs/benchmarks/DETECTOR.md
  stack_models: [toy_car]
  stack_on: [10]
  # the cat (obj_id 6) stands apart too: `s2r fit-camera $BOP_PATH/lmo` measures real LM-O's cat and eggbox 0.23 m
  # from their nearest annotated neighbour in every frame, the other six 0.08-0.10 m (10th percentile; its
  # "standing apart" line). Packed among the others in every render, the cat was the object the detector missed on
  # the real frames. Real LM-O detector mAP@0.5 at the issue's budget, seeds 0-3: 0.543, 0.547, 0.478, 0.489 (cat
  # AP50 0.13, 0.13, 0.07, 0.17) -> 0.577, 0.487, 0.477, 0.525 (cat 0.33-0.53), every object's AP50 >= 0.1 on all
  # four seeds (before: three); the holepuncher apart as well (apart in some real frames only): seeds 0, 1 0.600,
  # 0.453, glue 0.117, 0.025 (docs/benchmarks/DETECTOR.md)
  scatter_on: [6, 10]
output:
  depth_scale: 0.1
  # faster lossless encoders (same pixels and depths): RGB PNG at zlib level 1 with the SUB filter, HTJ2K EXR
  rgb_png: fast
  exr_compression: htj2k
