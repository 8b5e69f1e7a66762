"""What the shadow maps draw of a caster (vertex clustering to the map's texel, synth.shadow_casters; a caller's
uncut copy) and how the shading pass filters the maps (synth.render_deferred's gathered PCF)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from synth.render import Renderer
from synth.shadow_casters import MIN_FACES, caster_cell, caster_primitives, cluster_vertices


def test_cluster_vertices_merges_each_cube_into_its_mean_and_drops_collapsed_and_repeated_faces():
    cell = 0.01
    p = np.array([
        [0.001, 0.001, 0.001], [0.003, 0.005, 0.007],  # cube (0, 0, 0)
        [0.015, 0.002, 0.000],  # cube (1, 0, 0)
        [0.002, 0.018, 0.004],  # cube (0, 1, 0)
        [-0.001, 0.0, 0.0],  # cube (-1, 0, 0)
    ])
    faces = np.array([
        [0, 2, 3],  # -> (0, 1, 0)-(1, 0, 0)-... a real triangle
        [1, 2, 3],  # the same triangle once clustered: dropped
        [3, 2, 1],  # the same again, the other winding: dropped
        [0, 1, 2],  # two vertices in one cube: collapsed, dropped
        [4, 0, 3],  # a second triangle
    ])
    pos, f = cluster_vertices(p, faces, cell)
    assert pos.dtype == np.float32 and f.dtype == np.uint32
    assert len(pos) == 4 and len(f) == 2
    tri = [tuple(np.round(pos[i].astype(np.float64), 6)) for i in f[0]]
    assert tri == [(0.002, 0.003, 0.004), (0.015, 0.002, 0.0), (0.002, 0.018, 0.004)]  # winding of the first
    second = [tuple(np.round(pos[i].astype(np.float64), 6)) for i in f[1]]
    assert second == [(-0.001, 0.0, 0.0), (0.002, 0.003, 0.004), (0.002, 0.018, 0.004)]
    # the same input, the same bytes; nothing clusters at a cell finer than the vertex spacing
    again = cluster_vertices(p, faces, cell)
    assert again[0].tobytes() == pos.tobytes() and again[1].tobytes() == f.tobytes()
    fine_pos, fine_faces = cluster_vertices(p, faces, 1e-5)
    assert len(fine_pos) == 5 and len(fine_faces) == 4  # the two windings of one triangle are one


def test_cluster_cell_and_bad_input_say_what_is_wrong():
    assert caster_cell(0.006) == 2.0 ** -8  # 3.9 mm
    assert caster_cell(2.0 ** -7) == 2.0 ** -7
    with pytest.raises(ValueError, match="texel size must be positive"):
        caster_cell(0.0)
    with pytest.raises(ValueError, match="cell must be positive"):
        cluster_vertices(np.zeros((3, 3)), np.array([[0, 1, 2]]), -1.0)


def test_caster_copy_stays_within_a_cell_of_the_surface_or_is_not_made():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # 20480 faces, edges ~2 mm
    small = trimesh.creation.icosphere(subdivisions=2, radius=0.05)  # 320 faces
    assert len(small.faces) < MIN_FACES <= len(sphere.faces)
    with Renderer() as r:
        r.add_mesh("sphere", sphere)
        r.add_mesh("small", small)
        cell = caster_cell(0.006)
        prims = caster_primitives(r._entry("sphere").mesh, cell)
        assert caster_primitives(r._entry("small").mesh, cell) is None  # too few faces to pay
        assert caster_primitives(r._entry("sphere").mesh, 1e-5) is None  # nothing merges: no gain
        # shared by a recoloured copy, made once per cell
        r.add_recoloured("grey", "sphere", np.full((len(sphere.vertices), 4), 128, np.uint8))
        assert r._entry("grey").shadow_primitives(cell) is r._entry("sphere").shadow_primitives(cell)
        assert r._entry("grey").shadow_primitives(None) is not r._entry("sphere").shadow_primitives(cell)
    assert len(prims) == 1
    pos, faces = np.asarray(prims[0].positions, np.float64), np.asarray(prims[0].indices)
    assert len(faces) * 4 < len(sphere.faces)
    radius = np.linalg.norm(pos, axis=1)
    assert np.abs(radius - 0.05).max() < cell * np.sqrt(3)  # a cube's mean lies in the cube
    # it still closes around the centre: rays from the centre meet it in every direction
    dirs = trimesh.creation.icosphere(subdivisions=1).vertices
    hull = trimesh.Trimesh(pos, faces, process=False)
    hits = trimesh.ray.ray_triangle.RayMeshIntersector(hull).intersects_any(np.zeros_like(dirs), dirs)
    assert hits.all()


def _sphere_over_plate(plate_m: float, subdivisions: int, sphere_z: float, sun_direction) -> tuple:
    """``(K, plate, sphere, sun, items)``: LM-O's intrinsics, a grey plate ``plate_m`` wide 0.7 m from the camera, an
    icosphere of 4 cm radius at depth ``sphere_z`` over it, a directional light along ``sun_direction``."""
    from synth.geometry import intrinsics_matrix
    from synth.scene import Light

    K = intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)
    plate = trimesh.creation.box((plate_m, plate_m, 0.01))
    plate.visual = trimesh.visual.ColorVisuals(plate, vertex_colors=np.tile([150, 150, 150, 255], (8, 1)))
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.04)
    sun = Light("directional", np.zeros(3), np.asarray(sun_direction, dtype=np.float64), np.ones(3), 3.0)
    items = [("plate", np.eye(3), [0.0, 0.0, 0.7], 0), ("sphere", np.eye(3), [0.0, 0.0, sphere_z], 1)]
    return K, plate, sphere, sun, items


def test_a_clustered_caster_casts_the_shadow_of_the_whole_mesh(monkeypatch):
    """The shadow a scanned-size mesh casts from its clustered copy covers the pixels its full mesh's shadow does,
    but for the shadow's rim (a room-sized plate: texels of 5.6 mm, clustered at 3.9 mm)."""
    import synth.shadow_casters as sc
    from synth.scene import Lighting

    K, plate, sphere, sun, items = _sphere_over_plate(4.0, 5, 0.5, [0.3, 0.2, 1.0])
    with Renderer() as r:
        r.add_mesh("plate", plate)
        r.add_mesh("sphere", sphere)
        lit = r.render(items, K, 640, 480, Lighting(np.full(3, 0.1), (sun,), shadows=True), amodal=False)
        assert any(v is not None for v in r._entry("sphere").shadow.values())  # drawn from its clustered copy
        r._entry("sphere").shadow = None
        monkeypatch.setattr(sc, "MIN_FACES", 10**9)
        full = r.render(items, K, 640, 480, Lighting(np.full(3, 0.1), (sun,), shadows=True), amodal=False)
        assert all(v is None for v in r._entry("sphere").shadow.values())  # drawn as it is
        flat = r.render(items, K, 640, 480, Lighting(np.full(3, 0.1), (sun,), shadows=False), amodal=False)
    on_plate = lit.labels == 0
    shade = [(flat.rgb.astype(int).sum(-1) - x.rgb.astype(int).sum(-1) > 30) & on_plate for x in (lit, full)]
    assert shade[1].sum() > 500  # the sphere shadows the plate
    assert (shade[0] & shade[1]).sum() / (shade[0] | shade[1]).sum() > 0.9


def test_a_shadow_mesh_is_drawn_instead_and_casts_the_same_shadow():
    """add_mesh(shadow_mesh=...): the shadow maps draw the caller's copy of the same surface (a box cut into 4.7k
    triangles for its colours, drawn as its 12), with the same shadow; a copy of other bounds is refused."""
    from synth.errors import UserError
    from synth.geometry import intrinsics_matrix
    from synth.room_geometry import UNCUT, grid_box
    from synth.scene import Light, Lighting

    K = intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)
    plate = trimesh.creation.box((1.0, 1.0, 0.01))
    lo, hi = (-0.05, -0.04, -0.03), (0.05, 0.04, 0.03)
    box, uncut = grid_box(lo, hi, 0.004), grid_box(lo, hi, UNCUT)
    sun = Light("directional", np.zeros(3), np.array([0.4, 0.3, 1.0]), np.ones(3), 3.0)
    items = [("plate", np.eye(3), [0.0, 0.0, 0.7], 0), ("box", np.eye(3), [0.0, 0.0, 0.55], 1)]
    lighting = Lighting(np.full(3, 0.1), (sun,), shadows=True)
    images = {}
    for name, shadow_mesh in (("copy", uncut), ("mesh", None)):
        with Renderer() as r:
            r.add_mesh("plate", plate)
            r.add_mesh("box", box, shadow_mesh=shadow_mesh)
            images[name] = r.render(items, K, 640, 480, lighting, amodal=False).rgb.astype(int)
            if name == "mesh":
                images["no box"] = r.render(items[:1], K, 640, 480, lighting, amodal=False).rgb.astype(int)
            drawn = r._entry("box").shadow_primitives(0.004)
            assert sum(len(p.indices) for p in drawn) == (12 if shadow_mesh is not None else len(box.faces))
            with pytest.raises(UserError, match="'moved'.*bounds differ from the mesh's by 0.01 m"):
                r.add_mesh("moved", box, shadow_mesh=uncut.copy().apply_translation((0.0, 0.0, 0.01)))
            with pytest.raises(UserError, match="'odd'.*shadow_mesh must be a trimesh.Trimesh"):
                r.add_mesh("odd", box, shadow_mesh="box")
            assert "moved" not in r.mesh_keys and "odd" not in r.mesh_keys
    shade = {k: images["no box"].sum(-1) - images[k].sum(-1) > 30 for k in ("copy", "mesh")}
    assert shade["mesh"].sum() > 2000  # the box shadows the plate
    assert (shade["copy"] ^ shade["mesh"]).sum() <= 0.01 * shade["mesh"].sum()
    assert np.abs(images["copy"] - images["mesh"]).max() <= 2 and (images["copy"] != images["mesh"]).mean() < 1e-3


def _shadowed_plate(shadows: bool = True) -> np.ndarray:
    """RGB (480, 640, 3) of a sphere over a plate under a low sun, in a fresh renderer (fresh shader programs)."""
    from synth.scene import Lighting

    K, plate, sphere, sun, items = _sphere_over_plate(1.0, 3, 0.6, [0.5, 0.3, 1.0])
    with Renderer() as r:
        r.add_mesh("plate", plate)
        r.add_mesh("sphere", sphere)
        res = r.render(items, K, 640, 480, Lighting(np.full(3, 0.1), (sun,), shadows=shadows), amodal=False)
        assert res.labels[240, 320] == 1
    return res.rgb.astype(int)


def test_gathered_pcf_gives_the_nine_tap_filter(monkeypatch):
    """The shadow maps' PCF (synth.render_deferred): 4 gathers of a 4 x 4 texel block with the 9 bilinear taps'
    weights. The same weights over the same 16 comparisons: the gathered and the sampled filter's images agree but
    for a last bit here and there, and both shade the plate where the sphere hides the sun."""
    import synth.render_deferred as rd

    with Renderer() as r:
        r._enter()  # its context current
        if not rd.gathered_shadows():
            pytest.skip("this GL context has no GLSL 4.00 (textureGather of shadow maps): the 9 taps are used")
    gathered = _shadowed_plate()
    monkeypatch.setattr(rd, "gathered_shadows", lambda: False)
    sampled = _shadowed_plate()
    unshadowed = _shadowed_plate(shadows=False)
    diff = np.abs(gathered - sampled)
    assert diff.max() <= 1 and (diff > 0).mean() < 1e-3
    shade = unshadowed.sum(-1) - gathered.sum(-1) > 30
    assert shade.sum() > 500
    soft = (unshadowed.sum(-1) - gathered.sum(-1) > 5) & ~shade  # the filter's penumbra: a rim, not a step
    assert soft.sum() > 0.05 * shade.sum()

