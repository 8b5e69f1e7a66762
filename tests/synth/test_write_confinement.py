"""No content of a dataset makes a command write outside the dataset or its --out (symlinked folders)."""

from __future__ import annotations

import shutil

import pytest

from posemodels.commands import main as s2r
from synth import bop
from synth.errors import UserError


def _lmo_copy(lmo_root, dst):
    """A writable one-frame LM-O dataset at ``dst``: JSON copied, models and images linked (read-only)."""
    scene = dst / "test" / "000002"
    scene.mkdir(parents=True)
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        shutil.copy(lmo_root / "test" / "000002" / name, scene / name)
    for folder in ("depth", "rgb"):
        (scene / folder).symlink_to(lmo_root / "test" / "000002" / folder)
    (dst / "models").symlink_to(lmo_root / "models_eval")  # reading through a link is fine
    shutil.copy(lmo_root / "camera.json", dst / "camera.json")
    return scene


def test_confined_path_follows_links(tmp_path):
    root, outside = tmp_path / "ds", tmp_path / "elsewhere"
    (root / "inner").mkdir(parents=True)
    outside.mkdir()
    (root / "ok").symlink_to(root / "inner")
    (root / "leaves").symlink_to(outside)
    assert bop.confined_path(root, root / "ok" / "a.png") == root / "ok" / "a.png"
    assert bop.confined_path(root, root / "new" / "b.png") == root / "new" / "b.png"
    with pytest.raises(UserError, match="through the symlink .*leaves.*outside"):
        bop.confined_path(root, root / "leaves" / "a.png")
    with pytest.raises(UserError, match="outside"):
        bop.confined_path(root, root / ".." / "elsewhere" / "a.png")


def test_label_refuses_a_symlinked_labels_folder_that_leaves_the_dataset(lmo_root, tmp_path, capsys):
    scene = _lmo_copy(lmo_root, tmp_path / "ds")
    outside = tmp_path / "outside"
    outside.mkdir()
    (scene / "labels").symlink_to(outside)
    capsys.readouterr()
    assert s2r(["label", str(tmp_path / "ds"), "--split", "test", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "labels" in err and "outside" in err and len(err.strip().splitlines()) == 1
    assert list(outside.iterdir()) == []


def test_label_refuses_a_symlink_inside_out_that_leaves_it(lmo_root, tmp_path, capsys):
    out, outside = tmp_path / "out", tmp_path / "outside"
    outside.mkdir()
    out.mkdir()
    (out / "test").symlink_to(outside)
    capsys.readouterr()
    assert s2r(["label", str(lmo_root), "--split", "test", "--out", str(out), "--quiet"]) == 2
    assert "outside" in capsys.readouterr().err
    assert list(outside.iterdir()) == []


SMALL = ["--quiet", "--set", "num_scenes=1", "--set", "frames_per_scene=1", "--set", "camera.intrinsics.width=80",
         "--set", "camera.intrinsics.height=60"]


@pytest.mark.parametrize("linked", ["train", "models", "train/000000"])
def test_generate_refuses_a_folder_of_out_that_links_out_of_it(tmp_path, capsys, linked):
    out, outside = tmp_path / "d", tmp_path / "outside"
    outside.mkdir()
    (outside / "theirs.txt").write_text("a user's file that a stale-file sweep must not touch\n")
    (out / linked).parent.mkdir(parents=True, exist_ok=True)
    (out / linked).symlink_to(outside)
    capsys.readouterr()
    assert s2r(["generate", "smoke", "--out", str(out), *SMALL]) == 2
    err = capsys.readouterr().err
    assert "outside" in err and linked.split("/")[-1] in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in outside.iterdir()) == ["theirs.txt"]
    assert not (out / "manifest.json").exists()  # refused before anything is written


def test_show_refuses_an_img_folder_of_out_that_links_out_of_it(tmp_path, capsys):
    ds, out, outside = tmp_path / "d", tmp_path / "page", tmp_path / "outside"
    assert s2r(["generate", "smoke", "--out", str(ds), *SMALL]) == 0
    outside.mkdir()
    out.mkdir()
    (out / "img").symlink_to(outside)
    capsys.readouterr()
    assert s2r(["show", str(ds), "--out", str(out)]) == 2
    assert "img" in capsys.readouterr().err and list(outside.iterdir()) == []
    assert not (out / "index.html").exists()


def test_a_plot_replaces_a_symlink_in_out_instead_of_writing_through_it(tmp_path):
    from eval.report import plot_curves

    victim = tmp_path / "victim.txt"
    victim.write_text("a user's file\n")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "recall.png").symlink_to(victim)
    plot_curves(tmp_path / "out" / "recall.png", "t", "x", "y", {"a": ([0, 1], [0, 1])})
    assert victim.read_text() == "a user's file\n"
    assert not (tmp_path / "out" / "recall.png").is_symlink()
