"""Mesh fingerprints: a model used on a dataset of other meshes under its obj_ids is refused (or warned about under
``--allow-other-meshes``), a model that records none says so once, ``s2r zoo add`` records them.

Issue 27: ``s2r predict zoo:demo_g2l --data $BOP_PATH/lmo`` predicted without a word on LM-O's ape, can and cat
under the obj_ids 1, 5 and 6 of the built-in objects it was trained on.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest
import torch
import trimesh

from posemodels import meshes, zoo, zoo_catalog
from posemodels.commands import main
from posemodels.train import load_checkpoint
from synth import bop
from synth.errors import UserError


def _other_mesh(root: Path, dst: Path, obj_id: int, scale: float) -> Path:
    """A copy of dataset ``root`` whose object ``obj_id`` is another (scaled) mesh, with its models_info to match."""
    shutil.copytree(root, dst)
    for folder in ("models", "models_eval"):
        ply = dst / folder / f"obj_{obj_id:06d}.ply"
        mesh = trimesh.load(ply, process=False, force="mesh")
        mesh.apply_scale(scale)
        mesh.export(ply)
        info_path = dst / folder / "models_info.json"
        info = json.loads(info_path.read_text())
        e = info[str(obj_id)]
        for k in ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
            e[k] = e[k] * scale
        info_path.write_text(json.dumps(info, indent=1))
    return dst


def test_fingerprint_is_the_diameter_and_box_and_tolerates_rounding(smoke_root, tmp_path):
    ds = bop.BopDataset(smoke_root)
    fp = meshes.mesh_fingerprint(ds, [1, 2, 99])
    assert sorted(fp) == ["1", "2"]  # an obj_id without a model has no fingerprint
    info = ds.models_info()[2]
    assert fp["2"]["diameter_mm"] == pytest.approx(info.diameter * 1000, abs=1e-4)
    assert fp["2"]["size_xyz_mm"] == pytest.approx(list(info.size_xyz * 1000), abs=1e-4)
    resaved = {k: {**v, "min_xyz_mm": [x + 0.004 for x in v["min_xyz_mm"]]} for k, v in fp.items()}
    assert meshes.fingerprint_differences(fp, resaved) == {}  # float noise of the same mesh saved again
    other = meshes.mesh_fingerprint(bop.BopDataset(_other_mesh(smoke_root, tmp_path / "o", 2, 1.5)), [1, 2])
    diff = meshes.fingerprint_differences(fp, other)
    assert list(diff) == [2] and diff[2].startswith(f"diameter {fp['2']['diameter_mm']:.2f} mm trained, ")


def test_checkpoint_records_the_fingerprint_of_its_class_map(g2l_run, smoke_root):
    ck = load_checkpoint(g2l_run / "last.pt")
    assert ck["meshes"] == meshes.mesh_fingerprint(bop.BopDataset(smoke_root), ck["class_map"])


def test_predict_on_other_meshes_is_refused_or_warned_with_the_flag(g2l_run, smoke_root, tmp_path, capsys):
    other = _other_mesh(smoke_root, tmp_path / "other", 2, 1.5)
    out = tmp_path / "results"  # a folder: the file gets the name bop_toolkit parses (no warning about it)
    args = ["predict", str(g2l_run), "--data", str(other), "--split", "train", "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"s2r predict: error: {g2l_run} was trained on other meshes than those of " in err
    assert "under obj_ids [2] (obj 2: diameter " in err and "pass --allow-other-meshes" in err
    assert not out.exists()
    assert main([*args, "--allow-other-meshes"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "s2r predict: warning: " in err and "under obj_ids [2]" in err
    assert len(list(out.glob("*.csv"))) == 1
    assert main(["predict", str(g2l_run), "--data", str(smoke_root), "--split", "train", "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err  # its own meshes: not a word


def test_a_model_without_fingerprint_is_said_once(smoke_root, caplog, monkeypatch):
    monkeypatch.setattr(meshes, "_warned", set())
    ds = bop.BopDataset(smoke_root)
    with caplog.at_level(logging.WARNING, logger="posemodels.meshes"):
        for _ in range(2):
            meshes.check_meshes("zoo:old", None, ds, [1, 2])
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and said[0].startswith("zoo:old records no fingerprint of the meshes it was trained on")


@pytest.mark.slow
def test_zoo_demo_g2l_on_real_lmo_is_refused_naming_the_other_meshes(lmo_root, tmp_path, capsys, monkeypatch):
    # the demo models carry the fingerprint of the built-in objects they were trained on (added to the zoo with
    # the fingerprint of `s2r generate smoke`'s models/, not retrained); LM-O's ape, can, cat... share their obj_ids
    monkeypatch.setattr(meshes, "_warned", set())
    assert sorted(zoo.read_card("demo_g2l")["meshes"]) == ["1", "2", "3", "4", "5", "6"]
    out = tmp_path / "r.csv"
    rc = main(["predict", "zoo:demo_g2l", "--data", str(lmo_root), "--split", "test", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "was trained on other meshes than those of" in err and "--allow-other-meshes" in err, err
    assert not out.exists()
    rc = main(["predict", "zoo:demo_g2l", "--data", str(lmo_root), "--split", "test", "--out", str(out),
               "--allow-other-meshes"])
    assert rc == 0 and "warning" in capsys.readouterr().err and out.exists()


def test_zoo_add_records_the_fingerprint(g2l_run, smoke_root, tmp_path, monkeypatch):
    monkeypatch.setattr(zoo_catalog, "ZOO_DIR", tmp_path / "zoo")
    ck = load_checkpoint(g2l_run / "last.pt")
    card = json.loads(zoo.add(g2l_run, "fp", data={"command": "x"}, command="y").read_text())
    assert card["meshes"] == ck["meshes"] and load_checkpoint("zoo:fp")["meshes"] == ck["meshes"]
    old = {k: v for k, v in ck.items() if k != "meshes"}  # a run from before fingerprints
    torch.save(old, tmp_path / "old.pt")
    card = json.loads(zoo.add(tmp_path / "old.pt", "old", data={}, command="y", meshes_from=smoke_root).read_text())
    assert card["meshes"] == ck["meshes"]
    other = _other_mesh(smoke_root, tmp_path / "other", 3, 0.5)
    with pytest.raises(UserError, match=r"--meshes-from .*other meshes under obj_ids \[3\]"):
        zoo.add(g2l_run, "fp2", data={}, command="y", meshes_from=other)
    assert not (tmp_path / "zoo" / "fp2.json").exists()
