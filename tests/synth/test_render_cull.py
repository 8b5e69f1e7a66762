"""What a render pass skips or reorders (synth.render_cull) changes no pixel: culled items, depth-pass face order."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from synth.geometry import intrinsics_matrix
from synth.render import Renderer
from synth.render_cull import box_corners, depth_pass_order, outside_clip_volume
from synth.render_mesh import MeshEntry

K_LMO = intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)
W, H = 640, 480


def _scan_order_sphere(seed: int, shell: bool = False) -> trimesh.Trimesh:
    """An icosphere (r = 5 cm) with its faces shuffled, as a scanned mesh's faces come; ``shell``: finer (2.5 mm
    edges), with an inner wall 0.5 mm inside facing in, as a scan's double surfaces."""
    m = trimesh.creation.icosphere(subdivisions=5 if shell else 4, radius=0.05)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    if shell:
        v, f = np.vstack([v, 0.99 * v]), np.vstack([f, f[:, ::-1] + len(v)])
    faces = f[np.random.default_rng(seed).permutation(len(f))]
    out = trimesh.Trimesh(v, faces, process=False)
    out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=np.full((len(v), 4), 180, np.uint8))
    return out


def _box() -> trimesh.Trimesh:
    """A vertex-coloured box (4 x 6 x 3 cm): vertex colours keep the generation's deferred RGB pass."""
    m = trimesh.creation.box((0.04, 0.06, 0.03))
    m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.full((len(m.vertices), 4), 120, np.uint8))
    return m


@pytest.fixture(scope="module")
def renderer():
    r = Renderer()
    r.add_mesh("box", _box())
    r.add_mesh("scan", _scan_order_sphere(0))
    yield r
    r.close()


def test_box_outside_clip_volume_by_hand():
    inside = box_corners([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])
    right = box_corners([2.0, -0.5, -0.5], [3.0, 0.5, 0.5])
    straddles = box_corners([0.5, -0.5, -0.5], [3.0, 0.5, 0.5])
    touches = box_corners([1.0, -0.5, -0.5], [3.0, 0.5, 0.5])  # a corner on the plane x = w: kept
    below = box_corners([-0.5, -3.0, -0.5], [0.5, -2.0, 0.5])
    far = box_corners([-0.5, -0.5, 1.5], [0.5, 0.5, 2.0])
    eye = np.tile(np.eye(4), (6, 1, 1))
    got = outside_clip_volume(np.stack([inside, right, straddles, touches, below, far]), eye)
    np.testing.assert_array_equal(got, [False, True, False, False, True, True])
    behind = np.diag([1.0, 1.0, 1.0, -1.0])  # w = -1 at every corner: beyond x + w >= 0 (and z + w >= 0)
    assert outside_clip_volume(inside[None], behind[None]).tolist() == [True]
    assert box_corners([0, 0, 0], [1, 2, 3]).tolist()[7] == [1, 2, 3, 1]


def test_items_outside_the_view_change_no_pixel(renderer):
    """Off-screen and behind-camera items (one annotated) are left out of the passes: the same RGB, depth and labels
    as without them, the later items keep their labels, and the annotated one has an empty amodal render."""
    seen = [("box", np.eye(3), [0.0, 0.0, 0.6], 1), ("scan", np.eye(3), [0.03, 0.02, 0.5], 2)]
    unseen = [("box", np.eye(3), [3.0, 0.0, 0.6], 0), ("scan", np.eye(3), [0.0, 0.0, -0.5], 3)]
    a = renderer.render(seen, K_LMO, W, H)
    b = renderer.render(unseen[:1] + seen + unseen[1:], K_LMO, W, H)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert set(np.unique(b.labels)) == {-1, 1, 2}
    assert b.amodal[3].px_count_all == 0
    np.testing.assert_array_equal(a.amodal[2].depth, b.amodal[2].depth)


def test_depth_pass_order_keeps_every_face_and_its_winding():
    m = _scan_order_sphere(1)
    ids, faces = depth_pass_order(m.vertices, m.faces)
    assert faces.dtype == np.uint32 and faces.shape == m.faces.shape
    assert sorted(ids.tolist()) == list(range(len(m.vertices)))
    new = np.asarray(m.vertices)[ids][faces.astype(np.int64)]  # (F, 3, 3) corners, in each face's own order
    old = np.asarray(m.vertices)[m.faces]

    def canonical(tri: np.ndarray) -> list:  # a face as its corner rotation that starts at its smallest corner
        out = []
        for t in tri:
            k = min(range(3), key=lambda i: tuple(t[i]))
            out.append(tuple(map(tuple, np.roll(t, -k, axis=0))))
        return sorted(out)

    assert canonical(new) == canonical(old)


def test_amodal_in_depth_pass_order_equals_the_mesh_in_its_own_order(renderer, monkeypatch):
    """The amodal pass draws a reordered copy of the faces: the same depth as the mesh's own faces in their own order
    (the pass before the copy), for a recoloured copy too, also once its source mesh is gone."""
    R = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    t = [0.01, -0.02, 0.45]
    renderer.add_mesh("scan2", _scan_order_sphere(0))
    colours = np.full((len(renderer._entry("scan2").mesh.primitives[0].positions), 4), 200, np.uint8)
    renderer.add_recoloured("scan2_grey", "scan2", colours)
    reordered = [renderer.render_amodal(k, R, t, K_LMO, W, H) for k in ("scan", "scan2", "scan2_grey")]
    with monkeypatch.context() as m:
        m.setattr(MeshEntry, "depth_primitives", lambda self, make=True: self.mesh.primitives)
        own = renderer.render_amodal("scan", R, t, K_LMO, W, H)
    assert own.px_count_all > 10_000
    for a in reordered:
        np.testing.assert_array_equal(a.depth, own.depth)
        assert (a.px_count_outside, a.extent) == (own.px_count_outside, own.extent)
    renderer.remove_mesh("scan2")
    np.testing.assert_array_equal(renderer.render_amodal("scan2_grey", R, t, K_LMO, W, H).depth, own.depth)
    renderer.remove_mesh("scan2_grey")


def test_a_mesh_in_spatial_order_renders_as_in_its_own_order():
    """add_mesh(spatial_order=True) draws the faces along a Morton curve in every pass: the same RGB (lit, with shadow
    maps), depth, labels and amodal depth as the faces in their scan order, for a recoloured copy too, also once
    its source is gone; the depth passes draw the mesh itself. The shell's 2.5 mm triangles over a room-sized plate
    are clustered for the shadow map (texels of 5.6 mm), where its two walls' faces repeat each other with either
    winding: the clustering keeps the first of them in the order they were given, or the shadow changes."""
    from synth.render_cull import spatial_face_order
    from synth.scene import Light, Lighting

    rng = np.random.default_rng(3)
    scan = _scan_order_sphere(2, shell=True)
    def opaque_colours() -> np.ndarray:  # pyrender blends vertex-coloured meshes: below 255, draw order shows
        c = rng.integers(60, 250, (len(scan.vertices), 4), dtype=np.uint8)
        c[:, 3] = 255
        return c

    scan.visual = trimesh.visual.ColorVisuals(scan, vertex_colors=opaque_colours())
    plate = trimesh.creation.box((4.0, 4.0, 0.01))
    plate.visual = trimesh.visual.ColorVisuals(plate, vertex_colors=np.tile([150, 150, 150, 255], (8, 1)))
    sun = Light("directional", np.zeros(3), np.array([0.3, 0.2, 1.0]), np.ones(3), 3.0)
    lighting = Lighting(np.full(3, 0.1), (sun,), shadows=True)
    R = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    colours = opaque_colours()
    with Renderer() as r:
        r.add_mesh("plate", plate)
        r.add_mesh("given", scan)
        r.add_mesh("spatial", scan, spatial_order=True)
        r.add_recoloured("given_look", "given", colours)
        r.add_recoloured("spatial_look", "spatial", colours)
        prim = r._entry("spatial").mesh.primitives[0]
        assert not np.array_equal(prim.indices, scan.faces)
        assert (spatial_face_order(prim.positions, prim.indices) == np.arange(len(scan.faces))).all()
        assert r._entry("spatial").depth_primitives() == r._entry("spatial").mesh.primitives
        for a, b in (("given", "spatial"), ("given_look", "spatial_look")):
            got = [r.render([("plate", np.eye(3), [0.0, 0.0, 0.6], 0), (k, R, [0.01, -0.02, 0.5], 1)], K_LMO, W, H,
                            lighting) for k in (a, b)]
            assert got[0].amodal[1].px_count_all > 10_000
            assert (got[0].labels == 0).sum() > 10_000  # the plate around it, in its shadow
            assert any(v is not None for v in r._entry("spatial").shadow.values())  # its clustered copy
            np.testing.assert_array_equal(got[0].rgb, got[1].rgb)
            np.testing.assert_array_equal(got[0].depth, got[1].depth)
            np.testing.assert_array_equal(got[0].labels, got[1].labels)
            np.testing.assert_array_equal(got[0].amodal[1].depth, got[1].amodal[1].depth)
        r.remove_mesh("given")
        r.remove_mesh("spatial")  # the copies draw their own faces from now on, the shadow maps in the given order
        got = [r.render([("plate", np.eye(3), [0.0, 0.0, 0.6], 0), (k, R, [0.01, -0.02, 0.5], 1)], K_LMO, W, H,
                        lighting) for k in ("given_look", "spatial_look")]
        np.testing.assert_array_equal(got[0].rgb, got[1].rgb)
