"""Asset library: loaders, BOP models round trip, procedural set, category families, collision parts."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from synth.assets import (
    CATEGORIES,
    ObjectModel,
    builtin_instances,
    category_instance,
    collision_parts,
    load_bop_models,
    load_library,
    load_mesh,
    mesh_diameter,
    models_info_entry,
    write_bop_models,
)
from synth.assets import collision as collision_mod
from synth.assets.solids import box, place, to_trimesh
from synth.assets.symmetry import rotation_group
from synth.geometry import axis_angle_to_matrix, pose_matrix

SYM_TOL_M = 0.5e-3  # tessellation (chord) error of the revolved/cylindrical parts is below 0.2 mm


@pytest.fixture(scope="module")
def builtin() -> list[ObjectModel]:
    return builtin_instances()


def _box_model(obj_id: int = 1, size=(0.1, 0.2, 0.3), **kw) -> ObjectModel:
    mesh = trimesh.creation.box(size)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile([10, 20, 30, 255], (8, 1)))
    return ObjectModel(obj_id, f"box{obj_id}", mesh, **kw)


def _surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    return trimesh.proximity.closest_point(mesh, points)[1]


def _symmetry_transforms(model: ObjectModel) -> list[np.ndarray]:
    Ts = list(model.symmetries_discrete)
    for c in model.symmetries_continuous:
        for ang in (0.7, 2.1, 4.0):
            R = axis_angle_to_matrix(c["axis"], ang)
            Ts.append(pose_matrix(R, c["offset"] - R @ c["offset"]))
    return Ts


# ------------------------------------------------------------------ models_info and round trip


def test_models_info_entry_hand_computed():
    T = pose_matrix(axis_angle_to_matrix((0, 0, 1), np.pi), (0.01, 0.0, 0.0))
    m = _box_model(
        symmetries_discrete=(T,),
        symmetries_continuous=({"axis": np.array([0.0, 0.0, 1.0]), "offset": np.array([0.002, 0.0, 0.0])},),
    )
    e = models_info_entry(m)
    assert e["diameter"] == pytest.approx(1000 * np.sqrt(0.1**2 + 0.2**2 + 0.3**2))
    assert [e["size_x"], e["size_y"], e["size_z"]] == pytest.approx([100, 200, 300])
    assert [e["min_x"], e["min_y"], e["min_z"]] == pytest.approx([-50, -100, -150])
    assert len(e["symmetries_discrete"][0]) == 16
    assert e["symmetries_discrete"][0][3] == pytest.approx(10.0)  # translation row-major, mm
    assert e["symmetries_discrete"][0][0] == pytest.approx(-1.0)
    assert e["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": pytest.approx([2.0, 0.0, 0.0])}]
    assert "symmetries_discrete" not in models_info_entry(_box_model())  # BOP omits empty keys


def test_write_load_round_trip(tmp_path, builtin):
    T = pose_matrix(axis_angle_to_matrix((0, 0, 1), np.pi), (0.01, 0.0, 0.0))
    shifted = _box_model(40, symmetries_discrete=(T,))
    models = [*builtin[:3], builtin[-1], category_instance("mug", np.random.default_rng(3), 30), shifted]
    out = tmp_path / "ds" / "models"
    write_bop_models(models, out)
    write_bop_models(models, out)  # replacing an existing folder works too
    assert sorted(p.name for p in (tmp_path / "ds").iterdir()) == ["models"]  # no temporary leftovers
    info = json.loads((out / "models_info.json").read_text())
    assert sorted(info, key=int) == [str(m.obj_id) for m in models]
    assert info["40"]["symmetries_discrete"][0][3] == pytest.approx(10.0)

    back = load_bop_models(out.parent)  # a dataset root is accepted too
    assert [m.obj_id for m in back] == [m.obj_id for m in models]
    for a, b in zip(models, back, strict=True):
        assert b.name == a.name and b.category == a.category and b.concave == a.concave
        assert b.diameter == pytest.approx(a.diameter, abs=1e-6)
        np.testing.assert_allclose(b.extents, a.extents, atol=1e-6)
        np.testing.assert_allclose(b.mesh.vertices, a.mesh.vertices, atol=1e-6)  # float32 mm on disk
        np.testing.assert_array_equal(b.mesh.visual.vertex_colors, a.mesh.visual.vertex_colors)
        assert len(b.symmetries_discrete) == len(a.symmetries_discrete)
        for Ta, Tb in zip(a.symmetries_discrete, b.symmetries_discrete, strict=True):
            np.testing.assert_allclose(Tb, Ta, atol=1e-9)
        for ca, cb in zip(a.symmetries_continuous, b.symmetries_continuous, strict=True):
            np.testing.assert_allclose(cb["axis"], ca["axis"])
            np.testing.assert_allclose(cb["offset"], ca["offset"], atol=1e-12)
        if a.size is not None:
            np.testing.assert_allclose(b.size, a.size, atol=1e-9)
        e = info[str(a.obj_id)]
        assert e["diameter"] == pytest.approx(1000 * a.diameter, rel=1e-9)
        assert e["size_z"] == pytest.approx(1000 * a.extents[2], rel=1e-9)


def test_write_rejects_duplicate_ids(tmp_path):
    with pytest.raises(ValueError, match="duplicate obj_ids"):
        write_bop_models([_box_model(1), _box_model(1)], tmp_path / "models")


def test_lmo_models_load(lmo_root):
    t0 = time.perf_counter()
    models = load_library("bop", path=lmo_root / "models")
    assert time.perf_counter() - t0 < 10.0
    info = json.loads((lmo_root / "models" / "models_info.json").read_text())
    assert [m.obj_id for m in models] == [1, 5, 6, 8, 9, 10, 11, 12]
    for m in models:
        e = info[str(m.obj_id)]
        assert 1000 * m.diameter == pytest.approx(e["diameter"], rel=1e-3)
        np.testing.assert_allclose(1000 * m.extents, [e["size_x"], e["size_y"], e["size_z"]], rtol=1e-3)
        assert m.mesh.visual.vertex_colors.dtype == np.uint8
        assert len(m.symmetries_discrete) == len(e.get("symmetries_discrete", []))
    sym = {m.obj_id: m for m in models}[10].symmetries_discrete[0]  # translation converted mm -> m
    np.testing.assert_allclose(sym[:3, 3] * 1000, np.asarray(info["10"]["symmetries_discrete"][0]).reshape(4, 4)[:3, 3])


# ------------------------------------------------------------------ user meshes


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".stl", ".glb"])
def test_load_mesh_formats(tmp_path, suffix):
    mesh = trimesh.creation.box((80.0, 40.0, 20.0))  # millimetres
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile([200, 10, 10, 255], (8, 1)))
    path = tmp_path / f"part{suffix}"
    mesh.export(path)
    m = load_mesh(path, "mm")
    np.testing.assert_allclose(np.sort(m.extents), [0.02, 0.04, 0.08], atol=1e-9)
    rgba = m.visual.vertex_colors
    assert rgba.dtype == np.uint8 and rgba.shape == (len(m.vertices), 4)
    if suffix != ".stl":  # STL has no colour: default grey
        assert (rgba[:, 0] == 200).all()


def test_load_library_files(tmp_path):
    for i, size in enumerate([(0.05, 0.05, 0.05), (0.1, 0.02, 0.03)]):
        trimesh.creation.box(size).export(tmp_path / f"m{i}.stl")
    models = load_library("files", path=tmp_path, unit="m")
    assert [(m.obj_id, m.name) for m in models] == [(1, "m0"), (2, "m1")]
    assert [m.obj_id for m in load_library("files", path=str(tmp_path / "m*.stl"), unit="m", obj_ids=[2])] == [2]


# ------------------------------------------------------------------ bad inputs


def test_bad_inputs(tmp_path):
    good = tmp_path / "good.stl"
    trimesh.creation.box((50.0, 50.0, 50.0)).export(good)  # mm
    with pytest.raises(ValueError, match="unknown length unit 'inch'"):
        load_mesh(good, "inch")
    with pytest.raises(ValueError, match="mesh file not found"):
        load_mesh(tmp_path / "nope.ply", "mm")
    with pytest.raises(ValueError, match="unsupported mesh format '.fbx'"):
        load_mesh(tmp_path / "x.fbx", "mm")
    with pytest.raises(ValueError, match=r"unit is probably wrong \(try unit='mm'"):
        load_mesh(good, "m")  # 87 m diameter
    tiny = tmp_path / "tiny.stl"
    trimesh.creation.box((0.05, 0.05, 0.05)).export(tiny)  # metres
    with pytest.raises(ValueError, match=r"unit is probably wrong \(try unit='m'"):
        load_mesh(tiny, "mm")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(ValueError, match="empty|no triangle mesh|could not read"):
        load_mesh(tmp_path / "empty.obj", "mm")
    (tmp_path / "garbage.ply").write_bytes(b"\x00\x01garbage")
    with pytest.raises(ValueError, match="could not read mesh|empty|no triangle mesh"):
        load_mesh(tmp_path / "garbage.ply", "mm")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 10 0 0\nv 20 0 0\nv 30 0 0\nf 1 2 3\nf 2 3 4\n")
    with pytest.raises(ValueError, match="zero surface area"):
        load_mesh(tmp_path / "flat.obj", "mm")
    with pytest.raises(ValueError, match=r"unknown category 'chair'; allowed: \['bottle'"):
        category_instance("chair", np.random.default_rng(0), 1)
    with pytest.raises(ValueError, match="unknown asset source 'web'"):
        load_library("web")
    with pytest.raises(ValueError, match="needs path="):
        load_library("bop")
    with pytest.raises(ValueError, match="no models_info.json in"):
        load_bop_models(tmp_path)
    with pytest.raises(ValueError, match=r"unknown built-in obj_ids \[99\]"):
        builtin_instances([99])
    with pytest.raises(ValueError, match="unknown categories"):
        load_library("category", categories=["chair"])
    with pytest.raises(ValueError, match="obj_id must be a positive integer"):
        _box_model(0)


def test_manifest_errors_name_the_key(tmp_path):
    bad = tmp_path / "m.yaml"
    bad.write_text("objects:\n  - {name: a, obj_id: 1, generator: hex_nut, parameters: {across_flats: 80}}\n")
    with pytest.raises(ValueError, match=r"unknown parameters \['across_flats'\] for hex_nut"):
        builtin_instances(manifest=bad)
    bad.write_text("objects:\n  - {name: a, obj_id: 1, generator: teapot}\n")
    with pytest.raises(ValueError, match="unknown generator 'teapot'"):
        builtin_instances(manifest=bad)
    with pytest.raises(ValueError, match="do not span a finite group"):
        rotation_group([((0, 0, 1), 7.0)])


# ------------------------------------------------------------------ built-in procedural set


def test_builtin_set(builtin):
    assert len(builtin) >= 8
    assert len({m.name for m in builtin}) == len(builtin) == len({m.obj_id for m in builtin})
    for m in builtin:
        ext = m.extents
        assert 0.05 <= ext.max() <= 0.30 and ext.min() >= 0.01, (m.name, ext)
        np.testing.assert_allclose(m.mesh.bounds.sum(axis=0), 0.0, atol=1e-9)  # origin at bbox centre
        c = m.mesh.visual.vertex_colors
        assert c.dtype == np.uint8 and c.shape == (len(m.mesh.vertices), 4) and len(np.unique(c[:, :3], axis=0)) >= 1
        welded = m.mesh.copy()
        welded.merge_vertices()
        assert welded.is_watertight and len(welded.split(only_watertight=False)) == 1, m.name
    kinds = [(len(m.symmetries_discrete) > 0, len(m.symmetries_continuous) > 0) for m in builtin]
    assert kinds.count((True, False)) >= 2 and kinds.count((False, True)) >= 1 and kinds.count((False, False)) >= 3
    assert any(m.concave for m in builtin)
    # genuinely distinct shapes: a scale-free descriptor (sorted extent ratios, volume fill) differs
    desc = []
    for m in builtin:
        w = m.mesh.copy()
        w.merge_vertices()
        e = np.sort(m.extents)
        desc.append(np.array([e[0] / e[2], e[1] / e[2], w.volume / np.prod(e)]))
    for i in range(len(desc)):
        for j in range(i):
            assert np.abs(desc[i] - desc[j]).max() > 0.03, (builtin[i].name, builtin[j].name)


def test_builtin_deterministic(builtin):
    again = builtin_instances([builtin[0].obj_id, builtin[-1].obj_id])
    for a, b in zip([builtin[0], builtin[-1]], again, strict=True):
        np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
        np.testing.assert_array_equal(a.mesh.visual.vertex_colors, b.mesh.visual.vertex_colors)


def test_declared_symmetries_map_mesh_onto_itself(builtin):
    rng = np.random.default_rng(0)
    cats = [category_instance(c, rng, 1) for c in ("bottle", "bowl", "can")]
    checked = 0
    for m in [*builtin, *cats]:
        pts, _ = trimesh.sample.sample_surface(m.mesh, 400, seed=1)
        for T in _symmetry_transforms(m):
            moved = pts @ T[:3, :3].T + T[:3, 3]
            assert _surface_distance(m.mesh, moved).max() < SYM_TOL_M, m.name
            checked += 1
        if not m.is_symmetric:  # negative control: a quarter turn does not map an asymmetric object
            R = axis_angle_to_matrix((0, 0, 1), np.pi / 2)
            assert _surface_distance(m.mesh, pts @ R.T).max() > 5e-3, m.name
    assert checked >= 20
    assert len({m.name: m for m in builtin}["hex_nut"].symmetries_discrete) == 11  # dihedral D6 minus identity


@given(st.integers(2, 60), st.integers(0, 2**31 - 1))
@settings(max_examples=25, deadline=None)
def test_mesh_diameter_is_exact(n, seed):
    pts = np.random.default_rng(seed).normal(size=(n, 3))
    brute = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1).max())
    assert mesh_diameter(pts) == pytest.approx(brute, rel=1e-12)


# ------------------------------------------------------------------ category families


@pytest.mark.parametrize("category", CATEGORIES)
def test_category_instances_vary_and_are_deterministic(category):
    rng = np.random.default_rng(7)
    a, b = category_instance(category, rng, 1), category_instance(category, rng, 2)
    assert a.category == category and a.name != b.name
    assert np.abs(a.size - b.size).max() > 1e-3  # a new draw is a different instance
    again = category_instance(category, np.random.default_rng(7), 1)
    np.testing.assert_array_equal(a.mesh.vertices, again.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.visual.vertex_colors, again.mesh.visual.vertex_colors)
    np.testing.assert_allclose(a.size, a.extents, atol=1e-12)
    np.testing.assert_allclose(a.mesh.bounds.sum(axis=0), 0.0, atol=1e-9)  # origin at bbox centre
    assert 0.04 < a.size.max() < 0.45
    assert a.concave == (category in ("bowl", "mug", "laptop"))
    welded = a.mesh.copy()
    welded.merge_vertices()
    assert welded.is_watertight


def test_category_canonical_frame_y_up():
    rng = np.random.default_rng(11)
    for cat in ("bottle", "can", "bowl"):
        m = category_instance(cat, rng, 1)
        np.testing.assert_allclose(m.symmetries_continuous[0]["axis"], [0.0, 1.0, 0.0])
        np.testing.assert_allclose(m.size[0], m.size[2], rtol=1e-6)  # round in x-z
    assert np.argmax(category_instance("bottle", rng, 1).size) == 1  # tall along y
    for cat in ("bowl", "mug"):  # real open cavity: the axis above the inner bottom is empty, open at +y
        m = category_instance(cat, rng, 1)
        w = m.mesh.copy()
        w.merge_vertices()
        h = m.size[1]
        axis_pts = np.array([[0.0, y, 0.0] for y in np.linspace(-0.2 * h, 0.45 * h, 8)])
        assert not w.contains(axis_pts).any(), cat
        top = w.vertices[:, 1].max()
        assert not w.contains(np.array([[0.0, top - 1e-3, 0.0]]))[0]
    cam = category_instance("camera", rng, 1)  # lens towards +z: the front-most points are round glass
    front = cam.mesh.vertices[cam.mesh.vertices[:, 2] > cam.mesh.vertices[:, 2].max() - 1e-4]
    assert np.ptp(front[:, 0]) < 0.8 * cam.size[0]


def test_load_library_category_keyed_draws():
    two = load_library("category", categories=["can", "mug"], instances_per_category=2, seed=5)
    assert [(m.obj_id, m.category) for m in two] == [(1, "can"), (2, "can"), (3, "mug"), (4, "mug")]
    only_mug = load_library("category", categories=["mug"], instances_per_category=2, seed=5)
    np.testing.assert_array_equal(only_mug[1].mesh.vertices, two[3].mesh.vertices)
    assert not np.array_equal(two[0].size, two[1].size)


# ------------------------------------------------------------------ collision geometry


def test_convex_hull_for_convex_objects(builtin):
    m = {b.name: b for b in builtin}["soda_can"]
    (part,) = collision_parts(m)
    assert part.dtype == np.float64 and part.shape[1] == 3
    assert trimesh.convex.convex_hull(part).volume == pytest.approx(m.mesh.convex_hull.volume, rel=1e-9)


def test_coacd_decomposition_and_cache_hit(tmp_path, monkeypatch):
    col = (0.5, 0.5, 0.5, 1.0)
    u_shape = box((0.08, 0.04, 0.06), col) - place(box((0.06, 0.05, 0.05), col), t=(0.0, 0.0, 0.015))
    m = ObjectModel(1, "u_channel", to_trimesh(u_shape), concave=True)
    t0 = time.perf_counter()
    parts = collision_parts(m, tmp_path)
    t_first = time.perf_counter() - t0
    assert len(parts) >= 2  # the hull would fill the channel
    hull_vol = sum(trimesh.convex.convex_hull(p).volume for p in parts)
    assert hull_vol < 0.8 * m.mesh.convex_hull.volume
    lo, hi = m.mesh.bounds
    for p in parts:
        assert p.shape[1] == 3 and (p >= lo - 1e-3).all() and (p <= hi + 1e-3).all()
    assert len(list(tmp_path.glob("*.npz"))) == 1

    def fail(*_a, **_k):
        raise AssertionError("cache miss: CoACD ran again")

    monkeypatch.setattr(collision_mod, "_decompose", fail)
    t0 = time.perf_counter()
    again = collision_parts(m, tmp_path)
    assert time.perf_counter() - t0 < max(0.1, t_first / 5)
    for a, b in zip(parts, again, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(AssertionError, match="cache miss"):  # other parameters: another key
        collision_parts(m, tmp_path, threshold=0.1)


@pytest.mark.parametrize("clockwise", [False, True])
def test_cross_section_fills_either_winding(clockwise):
    """manifold3d 4 fills by the Positive rule (a clockwise contour would enclose nothing); 2.x/3.x by EvenOdd."""
    from synth.assets.solids import cross_section, extrude, revolve

    square = np.array([[0.0, 0.0], [0.02, 0.0], [0.02, 0.03], [0.0, 0.03]])  # 2 x 3 cm, counter-clockwise
    poly = square[::-1] if clockwise else square
    assert cross_section(poly).area() == pytest.approx(0.02 * 0.03)
    prism = extrude(poly, 0.01, (1.0, 0.0, 0.0, 1.0))
    assert prism.volume() == pytest.approx(0.02 * 0.03 * 0.01, rel=1e-9)
    ring = np.array([[0.01, 0.0], [0.02, 0.0], [0.02, 0.01], [0.01, 0.01]])  # r 1-2 cm, 1 cm high: a tube
    tube = revolve(ring[::-1] if clockwise else ring, (0.0, 1.0, 0.0, 1.0), segments=256)
    assert tube.volume() == pytest.approx(np.pi * (0.02**2 - 0.01**2) * 0.01, rel=1e-3)
    with pytest.raises(ValueError, match="polygon must have shape"):
        cross_section(np.zeros((2, 2)))
