"""Bad input and faults (issue 18, part B): a one-line error or a warning, and nothing written half-way."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from synth import bop
from synth.config import ConfigError, config_from_dict, load_config
from synth.generate import generate

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# ------------------------------------------------------------------ config files (item 11)


@pytest.mark.parametrize("text", ["", "# only a comment\n", "{}\n"], ids=["empty", "comment", "braces"])
def test_empty_config_file_is_an_error_naming_the_file(tmp_path, text):
    p = tmp_path / "empty.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"empty.yaml: the config file is empty"):
        load_config(p)


def test_duplicate_yaml_key_is_an_error_naming_file_key_and_lines(tmp_path):
    p = tmp_path / "dup.yaml"
    p.write_text(SMOKE.read_text() + "\nseed: 99\n")
    first = next(i for i, line in enumerate(SMOKE.read_text().splitlines(), 1) if line.startswith("seed:"))
    with pytest.raises(ConfigError, match=rf"dup.yaml: key 'seed' appears twice in one mapping \(line {first} and"):
        load_config(p)


def test_duplicate_nested_key_is_an_error(tmp_path):
    p = tmp_path / "dup.yaml"
    p.write_text("num_scenes: 1\ncamera:\n  width: 160\n  width: 200\n")
    with pytest.raises(ConfigError, match=r"key 'width' appears twice in one mapping \(line 3 and line 4\)"):
        load_config(p)


# ------------------------------------------------------------------ permissions (item 8)


@pytest.fixture
def umask():
    """Set the process umask for one test and restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_written_files_follow_the_umask(tmp_path, umask, mask):
    from synth.assets import load_library, write_bop_models

    umask(mask)
    bop.write_json(tmp_path / "a.json", {"x": 1})
    bop.write_mask(tmp_path / "m.png", np.ones((4, 4), bool))
    write_bop_models(load_library("builtin")[:1], tmp_path / "models")
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE((tmp_path / "m.png").stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE((tmp_path / "models").stat().st_mode) == 0o777 & ~mask
    for f in (tmp_path / "models").iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o666 & ~mask, f


# ------------------------------------------------------------------ split names (item 2)


@pytest.mark.parametrize(
    "split,why",
    [("../../escaped", "not a plain folder name"), ("a/b", "not a plain folder name"), ("..", "not a plain"),
     (".tmp-1", "not a plain"), ("", "non-empty"), ("models", "reserved name"), ("models_eval", "reserved name")],
)
def test_unsafe_split_names_are_refused_before_anything_is_written(tmp_path, split, why):
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match=rf"split: .*{why}"):
        load_config(SMOKE, overrides={"split": split})
    with pytest.raises(ValueError, match=why):
        bop.BopDataset(tmp_path).scene_ids(split)
    assert not out.exists()


def test_plain_split_names_are_accepted():
    for split in ("train", "test", "train_pbr", "val-2"):
        assert load_config(SMOKE, overrides={"split": split}).split == split


# ------------------------------------------------------------------ checks before anything is written (item 5)


def _smoke_cfg(**changes) -> dict:
    d = yaml.safe_load(SMOKE.read_text())
    d.update(num_scenes=1, frames_per_scene=1)
    for k, v in changes.items():
        d[k] = v
    return d


def _cli(*argv: str) -> int:
    from posemodels.commands import main

    return main(list(argv))


def test_flat_mesh_is_refused_before_anything_is_written(tmp_path, capsys):
    plate = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], [[0, 1, 2], [0, 2, 3]])
    plate.export(tmp_path / "plate.ply")
    cfg = _smoke_cfg(assets={"source": "files", "path": str(tmp_path / "plate.ply"), "unit": "m"},
                     objects={"targets": [1, 1], "distractors": [0, 0]})
    (tmp_path / "flat.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    assert _cli("generate", str(tmp_path / "flat.yaml"), "--out", str(out), "--quiet") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("s2r generate: error: plate: mesh is flat") and "\n" not in err
    assert not out.exists()
    with pytest.raises(ValueError, match=r"plate: mesh is flat \(its vertices span no volume"):
        generate(config_from_dict(cfg), out, progress=False)
    assert not out.exists()


def test_targets_larger_than_the_library_are_refused_before_anything_is_written(tmp_path):
    cfg = _smoke_cfg(objects={"targets": [2, 5], "distractors": [0, 0]})
    cfg["assets"] = {**cfg["assets"], "obj_ids": [1, 2, 3]}
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=r"objects.targets asks for up to 5 distinct objects but the library has 3"):
        generate(config_from_dict(cfg), out, progress=False)
    assert not out.exists()


# ------------------------------------------------------------------ scenes without a manifest (item 1)


@pytest.mark.parametrize(
    "argv,differ",
    [([], None), (["--seed", "5"], "master seed"),
     (["--set", "camera.intrinsics.width=200", "--set", "camera.intrinsics.height=150"], "image size 160x120")],
    ids=["same-config", "other-seed", "other-size"],
)
def test_scenes_without_a_manifest_are_refused_naming_what_differs(smoke_2x1, tmp_path, capsys, argv, differ):
    out = _copy(smoke_2x1, tmp_path / "data")
    (out / "manifest.json").unlink()
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    code = _cli("generate", str(SMOKE), "--out", str(out), "--quiet", "--set", "num_scenes=3",
                "--set", "frames_per_scene=1", *argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert "split 'train' already holds 2 complete scenes that no manifest.json records" in err
    if differ:
        assert f"they differ from this config in: {differ}" in err
    else:
        assert "differ" not in err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # nothing written


# ------------------------------------------------------------------ filesystem faults (item 6)


def _one_line_error(capsys, cmd: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"s2r {cmd}: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_generate_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "out.txt"
    f.write_text("x")
    assert _cli("generate", str(SMOKE), "--out", str(f), "--quiet") == 2
    assert f"--out {f} is a file, not a folder" in _one_line_error(capsys, "generate")
    assert _cli("generate", str(SMOKE), "--out", str(f / "sub"), "--quiet") == 2
    assert f"{f} is a file, not a folder" in _one_line_error(capsys, "generate")
    assert f.read_text() == "x"


def test_generate_on_a_read_only_filesystem(tmp_path, capsys, monkeypatch):
    real_access = os.access
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: Path(p) != ro and real_access(p, mode, **kw))
    assert _cli("generate", str(SMOKE), "--out", str(ro / "out"), "--quiet") == 2
    assert f"{ro} is not writable (read-only filesystem" in _one_line_error(capsys, "generate")
    assert list(ro.iterdir()) == []


def test_disk_full_gives_one_line_naming_the_file_and_leaves_no_temp_files(tmp_path, capsys, monkeypatch):
    real_fdopen = os.fdopen

    def full(fd, mode="r", *a, **kw):  # every atomic write lands on /dev/full: ENOSPC at flush
        os.close(fd)
        return real_fdopen(os.open("/dev/full", os.O_WRONLY), mode, *a, **kw)

    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    monkeypatch.setattr(bop.os, "fdopen", full)
    out = tmp_path / "out"
    assert _cli("generate", str(SMOKE), "--out", str(out), "--quiet", "--set", "num_scenes=1",
                "--set", "frames_per_scene=1") == 2
    err = _one_line_error(capsys, "generate")
    assert f"{out}/" in err and "No space left on device (ENOSPC)" in err
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".tmp-")]


# ------------------------------------------------------------------ messages (item 12)


def test_missing_bop_asset_folder_is_named(tmp_path):
    from synth.assets import load_library

    with pytest.raises(ValueError, match=rf"BOP models folder {tmp_path / 'nope'} does not exist"):
        load_library("bop", path=str(tmp_path / "nope"))


# ------------------------------------------------------------------ validate: models_info vs meshes (item 4)


def test_validate_recomputes_diameters_and_boxes_from_the_meshes(smoke_2x1, tmp_path):
    from synth.validate import validate_dataset

    assert not [p for p in validate_dataset(smoke_2x1, render=False) if p.check == "models-info-mismatch"]
    out = _copy(smoke_2x1, tmp_path / "data")
    info_path = out / "models" / "models_info.json"
    info = json.loads(info_path.read_text())
    k = sorted(info)[0]
    info[k]["diameter"] *= 2
    info[k]["size_y"] += 1.0
    info_path.write_text(json.dumps(info))
    bad = [p for p in validate_dataset(out, render=False) if p.check == "models-info-mismatch"]
    assert len(bad) == 1 and bad[0].level == "error" and bad[0].file == "models/models_info.json"
    assert bad[0].message.startswith(f"object {k}: diameter ") and "size_y" in bad[0].message
    assert "min_x" not in bad[0].message
    # models_eval/models_info.json (what evaluate scores with) is checked against the models/ meshes
    assert (out / "models_eval" / "models_info.json").is_file()  # generated datasets have models_eval/
    shutil.copy(smoke_2x1 / "models" / "models_info.json", info_path)
    ev = out / "models_eval" / "models_info.json"
    ev.write_text(json.dumps({**info, k: {**info[k], "size_y": info[k]["size_y"] - 1.0}}))
    (bad,) = [p for p in validate_dataset(out, render=False) if p.check == "models-info-mismatch"]
    assert bad.file == "models_eval/models_info.json" and "models/obj_" in bad.message


# ------------------------------------------------------------------ incomplete splits (item 9)


def test_validate_and_info_report_a_split_with_fewer_scenes_than_the_manifest_expects(smoke_2x1, tmp_path):
    from synth.info import dataset_summary
    from synth.validate import validate_dataset

    assert not [p for p in validate_dataset(smoke_2x1, render=False) if p.check == "incomplete-split"]
    assert "incomplete" not in dataset_summary(smoke_2x1)
    out = _copy(smoke_2x1, tmp_path / "data")
    shutil.rmtree(out / "train" / "000001")  # a killed run: no .tmp left, manifest says 2 scenes
    m = json.loads((out / "manifest.json").read_text())
    m["splits"]["train"]["completed"] = [0]
    (out / "manifest.json").write_text(json.dumps(m))
    (p,) = [p for p in validate_dataset(out, render=False) if p.check == "incomplete-split"]
    expected = "split 'train' is incomplete: 1 of 2 scenes complete (the manifest's num_scenes), missing 1"
    assert p.level == "error" and p.message.startswith(expected)
    assert f"WARNING: {expected}" in dataset_summary(out)


# ------------------------------------------------------------------ memory estimate (item 7)


def test_memory_estimate_grows_with_pixels_and_objects():
    from synth.memory import estimate_memory

    small = estimate_memory(load_config(SMOKE))
    big = estimate_memory(load_config(SMOKE, sets=["camera.intrinsics.width=1600", "camera.intrinsics.height=1200"]))
    more = estimate_memory(load_config(SMOKE, sets=["objects.distractors=[0,5]"]))
    assert (small.width, small.height, small.objects) == (160, 120, 3)
    assert big.render == 100 * small.render and big.canvas == 9 * big.render * 13 // 112
    assert more.arrays > small.arrays and more.render == small.render
    # measured peak RSS at 1600x1200 with 3 objects: 0.68 GiB; the estimate is an upper bound, not far off
    assert 0.68 < big.per_worker / 2**30 < 1.2


def test_config_that_cannot_fit_in_memory_is_refused_with_the_estimate(tmp_path):
    cfg = load_config(SMOKE, sets=["camera.intrinsics.width=8192", "camera.intrinsics.height=8192"])
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=r"estimated memory 35\.\d GiB \(2 worker\(s\) x 17\.\d\d GiB for 8192x8192 "
                                         r"frames with up to 3 objects: render buffers .* exceeds the 16\.0 GiB"):
        generate(cfg, out, workers=2, progress=False, available_memory_bytes=16 * 2**30)
    assert not out.exists()


def test_cli_passes_meminfo_and_refuses_in_one_line(tmp_path, capsys, monkeypatch):
    import synth.cli

    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       24683532 kB\nMemAvailable:    1048576 kB\n")
    assert synth.cli.read_meminfo_available(str(meminfo)) == 2**30
    assert synth.cli.read_meminfo_available(str(tmp_path / "none")) is None
    monkeypatch.setattr(synth.cli, "read_meminfo_available", lambda: 2**30)
    out = tmp_path / "out"
    assert _cli("generate", str(SMOKE), "--out", str(out), "--quiet", "--set", "camera.intrinsics.width=4096",
                "--set", "camera.intrinsics.height=4096") == 2
    assert "exceeds the 1.0 GiB available" in _one_line_error(capsys, "generate")
    assert not out.exists()
