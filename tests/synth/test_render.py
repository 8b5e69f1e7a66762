"""Renderer: pixel convention, depth on the surface, exact labels, amodal 3x canvas, LM-O gt_info.

Pixel-convention tests run under both conventions: OpenCV's integer centres (``K`` itself, the default) and
bop_toolkit's renderer's +0.5 (``pixel_grid_K(K, "bop_renderer")``).

A failing image comparison leaves the images under pytest's tmp_path.
"""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
import trimesh

from synth.geometry import (
    axis_angle_to_matrix,
    backproject_depth,
    intrinsics_matrix,
    pixel_centre_offset,
    pixel_grid_K,
    pixel_of,
    project_points,
    transform_points,
)
from synth.render import BACKGROUND_LABEL, Renderer
from synth.scene import Light, Lighting
from synth.visibility import frame_visibility

K_LMO = intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)
W, H = 640, 480


@pytest.fixture(scope="module")
def renderer():
    r = Renderer()
    r.add_mesh("box", trimesh.creation.box((0.04, 0.06, 0.03)))
    r.add_mesh("cube1mm", trimesh.creation.box((0.001, 0.001, 0.001)))
    r.add_mesh("plate", trimesh.creation.box((0.1, 0.08, 0.002)))
    r.add_mesh("sphere", trimesh.creation.icosphere(subdivisions=3, radius=0.05))
    yield r
    r.close()


def _save(tmp_path, name, img):
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = (255 * (img - img.min()) / max(np.ptp(img), 1e-9)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / f"{name}.png"), img)


CONVENTIONS = ("opencv", "bop_renderer")


@pytest.mark.parametrize("pixel_center", CONVENTIONS)
def test_projected_point_lands_in_its_pixel(renderer, pixel_center):
    rng = np.random.default_rng(0)
    K = intrinsics_matrix(600.0, 610.0, 301.3, 222.7)
    o = pixel_centre_offset(pixel_center)  # image coordinate of pixel 0's centre
    for _ in range(10):
        # a point whose projection is near (not at) a pixel centre, so a 1 mm cube covers that centre
        col, row = rng.integers(20, 300), rng.integers(20, 220)
        uv = np.array([col + o + rng.uniform(-0.1, 0.1), row + o + rng.uniform(-0.1, 0.1)])
        z = rng.uniform(0.4, 0.6)
        p = np.array([(uv[0] - K[0, 2]) * z / K[0, 0], (uv[1] - K[1, 2]) * z / K[1, 1], z])
        out = renderer.render([("cube1mm", np.eye(3), p, 7)], pixel_grid_K(K, pixel_center), 320, 240, rgb=False,
                              amodal=False)
        c, r = pixel_of(project_points(p[None], K) - o)[0]
        assert (c, r) == (col, row)
        assert out.labels[r, c] == 7
        rows, cols = np.nonzero(out.labels == 7)
        assert np.abs(cols - c).max() <= 1 and np.abs(rows - r).max() <= 1


@pytest.mark.parametrize("pixel_center", CONVENTIONS)
def test_silhouette_edges_follow_pixel_centres(renderer, pixel_center):
    """A fronto-parallel plate covers exactly the pixels whose centres project inside it."""
    t = np.array([0.0123, -0.0071, 0.7])
    out = renderer.render([("plate", np.eye(3), t, 1)], pixel_grid_K(K_LMO, pixel_center), W, H, rgb=False,
                          amodal=False)
    front = t[2] - 0.001
    corners = np.array([[-0.05, -0.04, front], [0.05, 0.04, front]]) + [t[0], t[1], 0.0]
    (u0, v0), (u1, v1) = project_points(corners, K_LMO)
    o = pixel_centre_offset(pixel_center)
    cols, rows = np.arange(W) + o, np.arange(H) + o
    expected = ((rows > v0) & (rows < v1))[:, None] & ((cols > u0) & (cols < u1))[None, :]
    np.testing.assert_array_equal(out.labels == 1, expected)
    np.testing.assert_allclose(out.depth[expected], front, atol=2e-6)
    assert (out.depth[~expected] == 0).all() and (out.labels[~expected] == BACKGROUND_LABEL).all()


@pytest.mark.parametrize("pixel_center", CONVENTIONS)
def test_backprojected_depth_lies_on_posed_surface(renderer, pixel_center):
    """Depth rendered and back-projected under the same convention lies on the mesh (median < 0.01 mm)."""
    R = axis_angle_to_matrix([0.3, 1.0, -0.4], 0.9)
    t = np.array([0.03, -0.02, 0.6])
    Kp = pixel_grid_K(K_LMO, pixel_center)
    for key in ("box", "sphere"):
        out = renderer.render([(key, R, t, 1)], Kp, W, H, rgb=False, amodal=False)
        pts = backproject_depth(out.depth, Kp, out.labels == 1).astype(np.float64)
        assert len(pts) > 1000
        mesh = renderer_mesh(key)
        mesh.vertices = transform_points(R, t, mesh.vertices)
        _, dist, _ = trimesh.proximity.closest_point(mesh, pts[:: max(1, len(pts) // 2000)])
        assert np.median(dist) < 1e-5 and np.percentile(dist, 99) < 1e-3, key


def renderer_mesh(key: str) -> trimesh.Trimesh:
    return {
        "box": trimesh.creation.box((0.04, 0.06, 0.03)),
        "sphere": trimesh.creation.icosphere(subdivisions=3, radius=0.05),
    }[key]


def test_labels_occlusion_and_unannotated(renderer):
    items = [
        ("box", np.eye(3), [0.0, 0.0, 0.6], 1),
        ("box", np.eye(3), [0.02, 0.0, 0.5], 2),  # in front of 1, partly overlapping
        ("plate", np.eye(3), [0.0, 0.0, 0.8], 0),  # un-annotated backdrop
    ]
    out = renderer.render(items, K_LMO, W, H, rgb=False)
    assert set(np.unique(out.labels)) == {BACKGROUND_LABEL, 0, 1, 2}
    assert set(out.amodal) == {1, 2}
    a1 = out.amodal[1].mask
    assert (out.labels[a1 & out.amodal[2].mask] == 2).all()  # the nearer box wins
    assert (out.labels[a1] != 1).sum() > 0 and (out.labels == 1).sum() > 0
    np.testing.assert_array_equal((out.labels >= 0), out.depth > 0)


@pytest.mark.parametrize("pixel_center", CONVENTIONS)
def test_truncated_object_counts_canvas_pixels(renderer, pixel_center):
    """Windowed amodal render == the whole 3x canvas rendered as bop_toolkit does (cx + W, cy + H)."""
    R = axis_angle_to_matrix([1.0, 0.2, 0.0], 0.5)
    t = np.array([0.27, -0.1, 0.5])  # sticks out of the right image border
    K = pixel_grid_K(K_LMO, pixel_center)
    a = renderer.render_amodal("sphere", R, t, K, W, H)
    Kc = K.copy()
    Kc[0, 2] += W
    Kc[1, 2] += H
    big = renderer.render([("sphere", R, t, 1)], Kc, 3 * W, 3 * H, rgb=False, amodal=False)
    canvas = big.depth > 0
    assert a.px_count_outside > 0
    assert a.px_count_all == canvas.sum()
    # masks exact, depth to 20 um: on grazing silhouette pixels of the sphere the two projections' float32
    # rounding moves the sample by a hair, and the depth with it (14 um measured on one pixel, opencv)
    np.testing.assert_array_equal(a.mask, canvas[H : 2 * H, W : 2 * W])
    np.testing.assert_allclose(a.depth, big.depth[H : 2 * H, W : 2 * W], atol=2e-5, rtol=0)
    ys, xs = np.nonzero(canvas)
    assert a.extent == (xs.min() - W, ys.min() - H, xs.max() - W, ys.max() - H)
    assert a.extent[2] >= W
    # entirely outside the canvas / behind the camera
    assert renderer.render_amodal("sphere", R, [5.0, 0, 0.5], K_LMO, W, H).px_count_all == 0
    assert renderer.render_amodal("sphere", R, [0, 0, -1.0], K_LMO, W, H).extent is None


def test_amodal_equals_solo_render(renderer):
    items = [("box", np.eye(3), [0.0, 0.0, 0.6], 1), ("box", np.eye(3), [0.02, 0.0, 0.5], 2)]
    out = renderer.render(items, K_LMO, W, H, rgb=False)
    solo = renderer.render(items[:1], K_LMO, W, H, rgb=False, amodal=False)
    np.testing.assert_array_equal(out.amodal[1].depth, solo.depth)
    assert out.amodal[1].px_count_outside == 0


def test_deterministic_and_size_cache(renderer, tmp_path):
    L = Lighting(ambient=np.full(3, 0.2), lights=(Light("point", np.zeros(3), np.array([0, 0, 1.0]), np.ones(3), 3.0),))
    items = [("sphere", np.eye(3), [0.0, 0.0, 0.5], 1), ("box", np.eye(3), [0.05, 0.03, 0.45], 0)]
    a = renderer.render(items, K_LMO, W, H, L)
    renderer.render(items, K_LMO / 2 + np.diag([0, 0, 0.5]), 320, 240, L)  # another size in between
    b = renderer.render(items, K_LMO, W, H, L)
    if not np.array_equal(a.rgb, b.rgb):
        _save(tmp_path, "a", a.rgb)
        _save(tmp_path, "b", b.rgb)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.amodal[1].depth, b.amodal[1].depth)
    assert a.rgb.shape == (H, W, 3) and a.rgb.dtype == np.uint8
    assert a.depth.dtype == np.float32 and a.labels.dtype == np.int32
    assert a.rgb[a.labels == 1].mean() > a.rgb[a.labels == BACKGROUND_LABEL].mean()


def test_lights_in_world_frame_match_camera_frame(renderer):
    R_w2c = axis_angle_to_matrix([0.0, 0.0, 1.0], 0.7)
    t_w2c = np.array([0.1, -0.2, 0.3])
    p_cam, d_cam = np.array([0.2, -0.3, 0.1]), np.array([0.0, 0.0, 1.0])
    world = Lighting(np.full(3, 0.1), (Light("spot", R_w2c.T @ (p_cam - t_w2c), R_w2c.T @ d_cam, np.ones(3), 5.0),))
    cam = Lighting(np.full(3, 0.1), (Light("spot", p_cam, d_cam, np.ones(3), 5.0),))
    items = [("sphere", np.eye(3), [0.0, 0.0, 0.5], 1)]
    a = renderer.render(items, K_LMO, W, H, world, world_to_camera=(R_w2c, t_w2c), amodal=False)
    b = renderer.render(items, K_LMO, W, H, cam, amodal=False)
    assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max() <= 1
    assert a.rgb[a.labels == 1].std() > 1  # actually shaded


def test_bad_input_raises(renderer):
    item = [("box", np.eye(3), [0, 0, 0.5], 1)]
    with pytest.raises(ValueError, match="K must have shape"):
        renderer.render(item, np.eye(2), W, H)
    with pytest.raises(ValueError, match="image size"):
        renderer.render(item, K_LMO, 0, H)
    with pytest.raises(ValueError, match="unknown mesh key"):
        renderer.render([("nope", np.eye(3), [0, 0, 0.5], 1)], K_LMO, W, H)
    with pytest.raises(ValueError, match="used twice"):
        renderer.render(item * 2, K_LMO, W, H)
    with pytest.raises(ValueError, match="already registered"):
        renderer.add_mesh("box", trimesh.creation.box())
    with pytest.raises(ValueError, match="unknown light kind"):
        area = Light("area", np.zeros(3), np.ones(3), np.ones(3), 1.0)
        renderer.render(item, K_LMO, W, H, Lighting(np.zeros(3), (area,)))


# ---------------------------------------------------------------- real LM-O frame 3


def test_lmo_frame3_gt_info(lmo_root, capsys):
    """bop19 on real Kinect depth with the official poses reproduces scene_gt_info.json."""
    scene = lmo_root / "test" / "000002"
    gt = json.loads((scene / "scene_gt.json").read_text())["3"]
    cam = json.loads((scene / "scene_camera.json").read_text())["3"]
    ref = json.loads((scene / "scene_gt_info.json").read_text())["3"]
    K = np.array(cam["cam_K"], dtype=np.float64).reshape(3, 3)
    raw = cv2.imread(str(scene / "depth" / "000003.png"), cv2.IMREAD_ANYDEPTH)
    depth = raw.astype(np.float64) * cam["depth_scale"] / 1000.0
    with Renderer() as r:
        items = []
        for i, g in enumerate(gt):
            key = f"obj_{g['obj_id']:06d}"
            mesh = trimesh.load(lmo_root / "models" / f"{key}.ply", process=False)
            mesh.apply_scale(1e-3)
            r.add_mesh(key, mesh)
            R = np.array(g["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
            items.append((key, R, np.array(g["cam_t_m2c"]) / 1000.0, i + 1))
        # the official gt_info was made with bop_toolkit's renderer convention (pixel centres at +0.5)
        Kp = pixel_grid_K(K, "bop_renderer")
        out = r.render(items, Kp, depth.shape[1], depth.shape[0], rgb=False)
    vis = frame_visibility([out.amodal[i + 1] for i in range(len(gt))], depth, Kp, delta=0.015)
    rows = []
    for g, v, e in zip(gt, vis, ref, strict=True):
        d = v.info.to_bop()
        rows.append((g["obj_id"], *(d[k] - e[k] for k in ("px_count_all", "px_count_valid", "px_count_visib"))))
        assert d["px_count_all"] == e["px_count_all"], g["obj_id"]
        assert abs(d["px_count_visib"] - e["px_count_visib"]) <= 5, g["obj_id"]
        assert abs(d["px_count_valid"] - e["px_count_valid"]) <= 5, g["obj_id"]
        assert abs(d["visib_fract"] - e["visib_fract"]) < 0.005
        assert np.abs(np.subtract(d["bbox_obj"], e["bbox_obj"])).max() <= 1
        assert np.abs(np.subtract(d["bbox_visib"], e["bbox_visib"])).max() <= 1
    with capsys.disabled():
        print("\nLM-O frame 3, ours - official (obj_id, px_count_all, px_count_valid, px_count_visib):", rows)


def test_many_labels_encode_exactly(renderer):
    """Labels beyond one colour byte (300 items) come back exactly at their projected pixels."""
    K = intrinsics_matrix(500.0, 500.0, 160.0, 120.0)
    items, pix = [], []
    for i in range(300):
        col, row = 10 + 10 * (i % 30), 10 + 10 * (i // 30)
        p = np.array([(col + 0.5 - 160.0) * 0.5 / 500.0, (row + 0.5 - 120.0) * 0.5 / 500.0, 0.5])
        items.append(("cube1mm", np.eye(3), p, i + 1))
        pix.append((row, col))
    out = renderer.render(items, K, 320, 240, rgb=False, amodal=False)
    for (row, col), (_, _, _, label) in zip(pix, items, strict=True):
        assert out.labels[row, col] == label


def test_shadows_and_textures_render(renderer, tmp_path):
    mesh = trimesh.creation.box((0.05, 0.05, 0.05))
    rng = np.random.default_rng(0)
    image = (rng.random((8, 8, 3)) * 255).astype(np.uint8)
    mesh.visual = trimesh.visual.TextureVisuals(uv=rng.random((len(mesh.vertices), 2)), image=image)
    renderer.add_mesh("textured", mesh)
    try:
        light = Light("directional", np.zeros(3), np.array([0.3, 0.2, 1.0]), np.ones(3), 3.0)
        spot = Light("spot", np.array([0.2, -0.2, 0.0]), np.array([-0.2, 0.2, 0.8]), np.ones(3), 8.0)
        items = [("plate", np.eye(3), [0, 0, 0.7], 0), ("textured", np.eye(3), [0, 0, 0.6], 1)]
        lit = renderer.render(items, K_LMO, W, H, Lighting(np.full(3, 0.1), (light, spot), shadows=True))
        flat = renderer.render(items, K_LMO, W, H, Lighting(np.full(3, 0.1), (light, spot), shadows=False))
        _save(tmp_path, "shadows", lit.rgb)
        plate = lit.labels == 0
        assert lit.rgb[plate].mean() < flat.rgb[plate].mean()  # the cube shadows part of the plate
        assert lit.rgb[lit.labels == 1].std() > 5  # texture visible
    finally:
        renderer.remove_mesh("textured")
    assert "textured" not in renderer.mesh_keys


def test_other_thread_is_refused(renderer):
    import threading

    errors = []

    def work():
        try:
            renderer.render([], K_LMO, W, H)
        except RuntimeError as e:
            errors.append(str(e))

    th = threading.Thread(target=work)
    th.start()
    th.join()
    assert errors and "thread" in errors[0]


@pytest.mark.slow
def test_deferred_rgb_is_the_forward_pass(lmo_root, tmp_path):
    """The deferred RGB pass (shaded once per pixel, its geometry pass also giving depth and labels) gives the
    bytes of the flat exact pass plus pyrender's forward pass, or is not used; meshes may differ in their
    metallic and roughness factors; with shadows, every item casts, in the view or not."""
    gt = json.loads((lmo_root / "test" / "000002" / "scene_gt.json").read_text())["3"]
    plate = trimesh.creation.box((0.6, 0.6, 0.01))
    plate.visual = trimesh.visual.ColorVisuals(plate, vertex_colors=np.tile([90, 110, 130, 255], (8, 1)))
    lighting = Lighting(np.full(3, 0.25), (
        Light("point", np.array([-0.2, -0.1, 0.2]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.6, 0.3]), 15.0),
        Light("point", np.array([0.5, -0.4, 0.3]), np.array([0.0, 0.0, 1.0]), np.ones(3), 5.0),
        Light("spot", np.array([0.2, -0.2, 0.0]), np.array([-0.2, 0.2, 0.8]), np.ones(3), 8.0),
        Light("directional", np.zeros(3), np.array([0.3, 0.2, 1.0]), np.array([0.9, 0.9, 1.0]), 2.0),
    ))
    rng = np.random.default_rng(3)
    with Renderer() as r:
        used = []
        deferred = r._gl.render_deferred
        r._gl.render_deferred = lambda *a: used.append(1) or deferred(*a)
        r.add_mesh("plate", plate, material=(0.05, 0.45))  # other factors than the objects': still deferred
        items = [("plate", np.eye(3), [0.0, 0.0, 1.1], 0)]
        for i, g in enumerate(gt):
            key = f"obj_{g['obj_id']:06d}"
            mesh = trimesh.load(lmo_root / "models" / f"{key}.ply", process=False)
            mesh.apply_scale(1e-3)
            r.add_mesh(key, mesh)
            items.append((key, np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000.0, i + 1))
        # shadows of the spot and the directional light: the maps drawn from the frame's items; frame 3 has an
        # object out of the view, which still casts
        dim = tuple(dataclasses.replace(li, intensity=li.intensity / 4) for li in lighting.lights)
        shadowed = Lighting(np.full(3, 0.1), dim, shadows=True)
        for frame, light in ((0, lighting), (1, lighting), (2, lighting), (0, shadowed), (3, shadowed)):
            turn = [axis_angle_to_matrix(rng.normal(size=3), 0.3 * frame) for _ in items]
            jittered = [(k, dR @ R, t, lab) for dR, (k, R, t, lab) in zip(turn, items, strict=True)]
            if frame == 3:  # the first object out of the view, near the camera, in the directional light's way
                k, R, _, lab = jittered[1]
                jittered[1] = (k, R, np.array([-0.28, -0.1, 0.3]), lab)
            n = len(used)
            r.deferred_rgb = True
            a = r.render(jittered, K_LMO, W, H, light, bg_color=(0.1, 0.2, 0.3), amodal=False)
            r.deferred_rgb = False
            b = r.render(jittered, K_LMO, W, H, light, bg_color=(0.1, 0.2, 0.3), amodal=False)
            if not np.array_equal(a.rgb, b.rgb):
                _save(tmp_path, f"deferred{frame}_{light.shadows}", a.rgb)
                _save(tmp_path, f"forward{frame}_{light.shadows}", b.rgb)
            np.testing.assert_array_equal(a.rgb, b.rgb)
            np.testing.assert_array_equal(a.depth, b.depth)  # the geometry pass doubles as the exact pass
            np.testing.assert_array_equal(a.labels, b.labels)
            assert len(used) == n + 1
            if light.shadows:  # the maps darken some pixels
                c = r.render(jittered, K_LMO, W, H, Lighting(shadowed.ambient, dim), bg_color=(0.1, 0.2, 0.3),
                             amodal=False)
                assert (a.rgb.astype(int).sum(-1) < c.rgb.astype(int).sum(-1) - 10).mean() > 0.005
            if frame == 3:  # the object out of the view casts its shadow into it
                assert 1 not in a.labels
                c = r.render(jittered[:1] + jittered[2:], K_LMO, W, H, shadowed, bg_color=(0.1, 0.2, 0.3),
                             amodal=False)
                assert (a.rgb.astype(int).sum(-1) < c.rgb.astype(int).sum(-1) - 10).mean() > 0.001
        # what the deferred pass cannot reproduce goes through the forward pass
        r.deferred_rgb = True
        n = len(used)
        r.render(jittered, K_LMO, W, H, lighting, antialias=True, amodal=False)
        r.render([("plate", np.eye(3), [0.0, 0.0, 1.1], 0)], K_LMO, W, H, lighting, amodal=False)
        uncoloured = trimesh.creation.box((0.05, 0.05, 0.05))
        r.add_mesh("uncoloured", uncoloured)
        r.render(items + [("uncoloured", np.eye(3), [0.0, 0.0, 0.5], 0)], K_LMO, W, H, lighting, amodal=False)
        assert len(used) == n + 1  # only the plate alone


def test_add_recoloured_renders_as_a_recoloured_add_mesh(lmo_root):
    """A recoloured copy (geometry reused) gives the bytes of registering the recoloured trimesh itself."""
    mesh = trimesh.load(lmo_root / "models" / "obj_000005.ply", process=False)
    mesh.apply_scale(1e-3)
    rng = np.random.default_rng(0)
    colors = rng.integers(0, 256, size=(len(mesh.vertices), 4), dtype=np.uint8)
    colors[:, 3] = 255
    copy = mesh.copy()
    copy.visual = trimesh.visual.ColorVisuals(copy, vertex_colors=colors)
    pose = (axis_angle_to_matrix([1.0, 0.2, 0.0], 2.0), np.array([0.01, -0.02, 0.6]))
    with Renderer() as r:
        r.add_mesh("orig", mesh)
        r.add_mesh("full", copy, material=(0.1, 0.5))
        r.add_recoloured("cheap", "orig", colors, material=(0.1, 0.5))
        a = r.render([("full", *pose, 1)], K_LMO, W, H)
        b = r.render([("cheap", *pose, 1)], K_LMO, W, H)
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.amodal[1].depth, b.amodal[1].depth)
        with pytest.raises(ValueError, match="vertex_colors must be"):
            r.add_recoloured("bad", "orig", colors[:-1])


def test_srgb_colors_are_decoded_to_linear_albedo():
    """``srgb_colors``: 8-bit sRGB vertex colours shaded as linear albedo (decoded, IEC 61966-2-1), so under unit
    ambient light a plate shows its own colour (pyrender's output gamma 1/2.2 against the sRGB curve: a few
    levels); read as linear (the default) the same colours come out brighter and less saturated, as
    pyrender gives them. add_mesh and add_recoloured decode alike; dark levels stay distinct (float upload)."""
    plate = trimesh.creation.box((0.1, 0.08, 0.002))
    n = len(plate.vertices)
    items = [("p", np.eye(3), [0.0, 0.0, 0.5], 0)]
    unit = Lighting(ambient=np.ones(3))
    out = {}
    with Renderer() as r:
        for c in ((200, 100, 30), (12, 12, 12), (14, 14, 14)):
            rgba = np.tile(np.array([*c, 255], np.uint8), (n, 1))
            m = plate.copy()
            m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=rgba)
            r.add_mesh("lin", m)
            r.add_mesh("srgb", m, srgb_colors=True)
            r.add_recoloured("re", "lin", rgba, srgb_colors=True)
            for k in ("lin", "srgb", "re"):
                img = r.render([(k, *items[0][1:])], K_LMO, W, H, unit, amodal=False).rgb
                out[c, k] = img[H // 2, W // 2].astype(int)
                r.remove_mesh(k)
    for c in ((200, 100, 30), (12, 12, 12), (14, 14, 14)):
        np.testing.assert_array_equal(out[c, "srgb"], out[c, "re"])
    np.testing.assert_allclose(out[(200, 100, 30), "srgb"], [200, 100, 30], atol=6)
    expected_linear = 255 * (np.array([200, 100, 30]) / 255) ** (1 / 2.2)  # about (228, 166, 96)
    np.testing.assert_allclose(out[(200, 100, 30), "lin"], expected_linear, atol=2)
    assert (out[(14, 14, 14), "srgb"] > out[(12, 12, 12), "srgb"]).all()


def test_a_renderer_dropped_without_close_leaves_the_others_working():
    """A renderer that is garbage collected frees its GL objects in its own context and gives the current one
    back: pyrender's finaliser used to delete them by name in whatever context was current, which took another
    renderer's framebuffers (the next frame raised GL_INVALID_OPERATION/VALUE in the forward pass of meshes
    without vertex colours)."""
    import gc

    L = Lighting(ambient=np.full(3, 0.2), lights=(Light("point", np.zeros(3), np.array([0, 0, 1.0]), np.ones(3), 3.0),))
    item = [("box", np.eye(3), [0.0, 0.0, 0.5], 1)]

    def renderer_with_box() -> Renderer:
        r = Renderer()
        r.add_mesh("box", trimesh.creation.box((0.04, 0.06, 0.03)))  # no vertex colours: pyrender's forward pass
        return r

    a = renderer_with_box()
    a.render(item, K_LMO, 320, 240, L, amodal=False)
    b = renderer_with_box()
    first = b.render(item, K_LMO, 320, 240, L, amodal=False).rgb.copy()
    cycle = renderer_with_box()
    cycle.me = cycle  # only the cyclic collector frees this one
    del a, cycle  # a goes at once, while b's context is current; the cycle at the collect below
    gc.collect()
    again = b.render(item, K_LMO, 320, 240, L, amodal=False)
    np.testing.assert_array_equal(again.rgb, first)
    assert again.rgb.max() > 0  # the box was drawn
    b.close()
