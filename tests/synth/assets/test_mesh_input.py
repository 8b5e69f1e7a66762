"""Mesh files a user can give: each defect is one line naming the file and the cause (issue 27's probe).

A PLY face index out of range was a traceback; 3 points, a coordinate of 1e30 and a stray vertex got messages
about flatness or a wrong unit; an OBJ whose texture is missing rendered grey without a word; and the exact
diameter of a mesh whose hull has many vertices (a 330k-face sphere) took 150 s.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh

from synth.assets.io import load_mesh, missing_textures
from synth.assets.model import _farthest_pair_all, _farthest_pair_pruned, mesh_diameter
from synth.errors import UserError

BOX_MM = trimesh.creation.box((50.0, 40.0, 30.0))


def _ascii_ply(path: Path, vertices, faces) -> Path:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x", "property float y",
             "property float z", f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{x:.9g}" for x in v) for v in vertices]
    lines += ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_face_index_out_of_range_names_file_face_and_index(tmp_path):
    faces = np.array(BOX_MM.faces)
    faces[3] = [0, 1, 99]
    p = _ascii_ply(tmp_path / "badidx.ply", BOX_MM.vertices, faces)
    with pytest.raises(UserError, match=r"badidx.ply: face 3 refers to vertex 99, but the mesh has 8 vertices"):
        load_mesh(p, "mm")


def test_negative_face_index_is_refused(tmp_path):
    faces = np.array(BOX_MM.faces)
    faces[0] = [0, 1, -2]
    p = _ascii_ply(tmp_path / "neg.ply", BOX_MM.vertices, faces)
    with pytest.raises(UserError, match=r"neg.ply: face 0 refers to vertex -2"):
        load_mesh(p, "mm")


def test_three_points_are_named_as_too_few_vertices(tmp_path):
    p = _ascii_ply(tmp_path / "three.ply", [[0, 0, 0], [50, 0, 0], [0, 50, 0]], [[0, 1, 2]])
    with pytest.raises(UserError, match=r"three.ply: mesh has only 3 vertices .* at least 4 vertices"):
        load_mesh(p, "mm")


def test_one_absurd_coordinate_is_named_not_blamed_on_the_unit(tmp_path):
    v = np.array(BOX_MM.vertices)
    v[5] = [0.0, 1e30, 0.0]
    p = _ascii_ply(tmp_path / "huge.ply", v, BOX_MM.faces)
    with pytest.raises(UserError, match=r"huge.ply: vertex 5 at \(0, 1e\+30, 0\) mm .* corrupt or misplaced") as e:
        load_mesh(p, "mm")
    assert "unit" not in str(e.value).split("(not a unit")[0]


def test_a_whole_mesh_in_the_wrong_unit_still_gets_the_unit_hint(tmp_path):
    p = _ascii_ply(tmp_path / "metres.ply", BOX_MM.vertices / 1000.0, BOX_MM.faces)
    with pytest.raises(UserError, match=r"try unit='m'"):
        load_mesh(p, "mm")


def test_stray_vertex_is_named(tmp_path):
    v = np.vstack([BOX_MM.vertices, [[5000.0, 5000.0, 5000.0]]])
    p = _ascii_ply(tmp_path / "stray.ply", v, BOX_MM.faces)
    with pytest.raises(UserError, match=r"stray.ply: 1 vertices are used by no face \(first: vertex 8 at "
                                        r"\(5000, 5000, 5000\) mm\)"):
        load_mesh(p, "mm")


def test_a_stray_vertex_inside_the_plausible_size_is_refused_too(tmp_path):
    # 0.3 m away: the diameter would stay plausible and every ADD threshold would silently grow
    v = np.vstack([BOX_MM.vertices, [[300.0, 0.0, 0.0]]])
    p = _ascii_ply(tmp_path / "stray2.ply", v, BOX_MM.faces)
    with pytest.raises(UserError, match="used by no face"):
        load_mesh(p, "mm")


def _textured_obj(folder: Path, mtl: str | None, texture: str | None) -> Path:
    uv = np.random.default_rng(0).random((len(BOX_MM.vertices), 2))
    lines = ([f"mtllib {mtl}", "usemtl mat0"] if mtl else [])
    lines += [f"v {x} {y} {z}" for x, y, z in BOX_MM.vertices] + [f"vt {u} {v}" for u, v in uv]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in BOX_MM.faces]
    (folder / "box.obj").write_text("\n".join(lines) + "\n")
    if mtl and texture:
        (folder / mtl).write_text(f"newmtl mat0\nKd 0.8 0.2 0.2\nmap_Kd -s 1 1 1 {texture}\n")
    return folder / "box.obj"


def test_obj_with_a_missing_texture_warns_naming_it(tmp_path, caplog):
    p = _textured_obj(tmp_path, "box.mtl", "wood.png")
    with caplog.at_level(logging.WARNING, logger="synth"):
        load_mesh(p, "mm")
    assert any("box.obj" in r.getMessage() and "texture wood.png (named by box.mtl) not found" in r.getMessage()
               for r in caplog.records)


def test_obj_with_a_missing_material_file_warns_naming_it(tmp_path, caplog):
    p = _textured_obj(tmp_path, "gone.mtl", None)
    with caplog.at_level(logging.WARNING, logger="synth"):
        load_mesh(p, "mm")
    assert any("material file gone.mtl" in r.getMessage() for r in caplog.records)


def test_obj_with_its_texture_present_gives_no_warning(tmp_path, caplog):
    import cv2

    p = _textured_obj(tmp_path, "box.mtl", "wood.png")
    cv2.imwrite(str(tmp_path / "wood.png"), np.full((4, 4, 3), 90, np.uint8))
    assert missing_textures(p) == []
    with caplog.at_level(logging.WARNING, logger="synth"):
        load_mesh(p, "mm")
    assert not [r for r in caplog.records if "not found" in r.getMessage()]


def test_gltf_with_a_missing_image_is_listed(tmp_path):
    p = tmp_path / "m.gltf"
    p.write_text('{"asset": {"version": "2.0"}, "images": [{"uri": "albedo.png"}, {"uri": "data:image/png;base64,"}]}')
    assert missing_textures(p) == ["texture albedo.png (named by images)"]


# ------------------------------------------------------------------ diameter of many hull vertices


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["sphere", "noisy_sphere", "ellipsoid", "cylinder", "gaussian"])
def test_pruned_farthest_pair_is_the_all_pairs_one(shape):
    rng = np.random.default_rng(3)
    v = {
        "sphere": lambda: trimesh.creation.icosphere(5, 0.05).vertices,
        "noisy_sphere": lambda: trimesh.creation.icosphere(5, 0.05).vertices + rng.normal(size=(10242, 3)) * 1e-5,
        "ellipsoid": lambda: trimesh.creation.icosphere(5, 1.0).vertices * [0.05, 0.04, 0.03],
        "cylinder": lambda: trimesh.creation.cylinder(0.03, 0.1, sections=2500).vertices,
        "gaussian": lambda: rng.normal(size=(6000, 3)) * [0.02, 0.01, 0.005],
    }[shape]()
    v = np.asarray(v, dtype=np.float64)
    sq = np.einsum("ij,ij->i", v, v)
    assert _farthest_pair_pruned(v, sq) == _farthest_pair_all(v, sq)


def test_diameter_of_a_sphere_with_40k_hull_vertices_is_exact():
    sphere = trimesh.creation.icosphere(6, 0.05)  # 40,962 vertices, all on the hull
    assert mesh_diameter(sphere.vertices) == pytest.approx(0.1, rel=1e-9)


def test_label_says_which_mesh_it_reads_on_first_use(tmp_path, capsys, monkeypatch):
    from posemodels.commands import main as s2r
    from synth.config import load_config
    from synth.generate import generate

    smoke = Path(__file__).resolve().parents[3] / "scenes" / "smoke.yaml"
    generate(load_config(smoke), tmp_path / "ds", progress=False)
    monkeypatch.setattr("synth.assets.io.MESH_CACHE_DIR", tmp_path / "cache")  # a first use
    assert s2r(["label", str(tmp_path / "ds"), "--out", str(tmp_path / "labels"), "--quiet"]) == 0
    assert "first use" not in capsys.readouterr().err  # --quiet: warnings only
    monkeypatch.setattr("synth.assets.io.MESH_CACHE_DIR", tmp_path / "cache2")
    assert s2r(["label", str(tmp_path / "ds"), "--out", str(tmp_path / "labels2")]) == 0
    err = capsys.readouterr().err
    assert "ply: " in err and "faces" in err and "first use" in err, err
