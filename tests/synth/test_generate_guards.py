"""``s2r generate`` refuses, before anything is written, what cannot work, and says what it is preparing.

- disk: a run whose scenes cannot fit the free space of ``--out`` is refused naming need and free (issue 27:
  ``num_scenes=10000000`` started writing 2 TB into 73 GB, silently); the estimate bounds the real output;
- config values that could only fail late (``output.depth_scale`` below the scene's depths) are refused at load;
  a frame that still exceeds it names the scene, the frame and the key, not a ``.tmp-`` file; and a failed run
  that kept no scene does not block the corrected re-run;
- assets keys that the source ignores (``--set assets.path=...`` with the builtin source) are refused;
- ``models_eval/`` regenerated alone has the bytes of a fresh run;
- a full disk names the file being written, never "(path unknown)".
"""

from __future__ import annotations

import errno
import json
import shutil
from pathlib import Path

import pytest
import yaml

from posemodels.commands import main as s2r
from synth.config import ConfigError, config_from_dict
from synth.disk import estimate_disk
from synth.errors import UserError
from synth.generate import generate, tree_hashes

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"


def _smoke(**sections) -> dict:
    d = yaml.safe_load(SMOKE.read_text())
    for key, value in sections.items():
        d[key] = {**d.get(key, {}), **value} if isinstance(value, dict) else value
    return d


def _run(capsys, *argv: str) -> tuple[int, str]:
    rc = s2r(["generate", *argv])
    return rc, capsys.readouterr().err


# ------------------------------------------------------------------ disk


def test_disk_estimate_refuses_a_run_that_cannot_fit_before_writing(tmp_path):
    cfg = config_from_dict(_smoke(num_scenes=10_000_000))
    out = tmp_path / "ds"
    with pytest.raises(UserError, match=r"estimated disk space .* TB .*10,000,000 scenes.* exceeds the 73 GB free"):
        generate(cfg, out, progress=False, available_disk_bytes=73 * 10**9)
    assert not out.exists()


def test_cli_refuses_ten_million_scenes_naming_need_and_free(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("synth.cli.free_disk_bytes", lambda path: 73 * 10**9)
    out = tmp_path / "ds"
    rc, err = _run(capsys, str(SMOKE), "--out", str(out), "--set", "num_scenes=10000000", "--quiet")
    assert rc == 2
    assert "estimated disk space" in err and "73 GB free" in err and str(out) in err
    assert not out.exists()


def test_disk_estimate_bounds_what_smoke_writes(tmp_path):
    cfg = config_from_dict(_smoke())
    out = tmp_path / "ds"
    generate(cfg, out, progress=False, available_disk_bytes=10**12)
    written = sum(p.stat().st_size for p in (out / "train").rglob("*") if p.is_file())
    frames = cfg.num_scenes * cfg.images_per_scene
    est = estimate_disk(cfg)
    assert written / frames <= est.per_frame
    assert est.per_frame < 10 * written / frames  # an upper bound, not an absurd one


@pytest.mark.slow
def test_generate_says_what_it_prepares(tmp_path, capsys):
    rc, err = _run(capsys, str(SMOKE), "--out", str(tmp_path / "ds"))
    assert rc == 0
    assert "2 of 2 scenes to write" in err and "on disk" in err
    assert "loading the object library" in err and "models_eval" in err
    rc, err = _run(capsys, str(SMOKE), "--out", str(tmp_path / "ds2"), "--quiet")
    assert rc == 0 and "scenes to write" not in err


# ------------------------------------------------------------------ late failures


def test_depth_scale_below_the_scene_depth_is_refused_at_load(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"output.depth_scale = 0.0001: .* 0.006554 m.* allowed: depth_scale >="):
        config_from_dict(_smoke(output={"depth_scale": 0.0001}))
    out = tmp_path / "ds"
    rc, err = _run(capsys, str(SMOKE), "--out", str(out), "--set", "output.depth_scale=0.0001", "--quiet")
    assert rc == 2 and "output.depth_scale" in err and ".tmp-" not in err
    assert not out.exists()


def test_a_camera_beyond_the_far_plane_is_refused_at_load():
    # the renderer draws nothing beyond 10 m: these frames were written empty (every visib_fract 0), without a word
    d = _smoke(camera={"distance": [12.0, 12.5]}, output={"depth_scale": 0.5})
    with pytest.raises(ConfigError, match=r"camera.distance = \[12.0, 12.5\]: .* beyond the 10 m the renderer draws"):
        config_from_dict(d)


def test_a_frame_beyond_depth_scale_names_the_key_and_the_corrected_rerun_goes_on(tmp_path, capsys):
    # walls 8 m away pass the config check (it knows the table, not the room) and exceed 1.3 m in the first frame
    room = "background={wall_distance_m: [8, 8], desk_clutter: 0, floor_clutter: 0}"
    out = tmp_path / "ds"
    rc, err = _run(capsys, str(SMOKE), "--out", str(out), "--set", room, "--set", "output.depth_scale=0.02", "--quiet")
    assert rc == 2
    assert "scene 0 frame" in err and "output.depth_scale = 0.02" in err and ".tmp-" not in err
    rc, err = _run(capsys, str(SMOKE), "--out", str(out), "--set", room, "--set", "output.depth_scale=0.5", "--quiet")
    assert rc == 0, err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["splits"]["train"]["completed"] == [0, 1]
    assert manifest["splits"]["train"]["config"]["output"]["depth_scale"] == 0.5
    assert json.loads((out / "camera.json").read_text())["depth_scale"] == 0.5


def test_a_changed_config_is_still_refused_once_a_scene_is_kept(tmp_path, capsys):
    out = tmp_path / "ds"
    assert _run(capsys, str(SMOKE), "--out", str(out), "--quiet")[0] == 0
    rc, err = _run(capsys, str(SMOKE), "--out", str(out), "--set", "output.depth_scale=0.5", "--quiet")
    assert rc == 2 and "different config" in err


# ------------------------------------------------------------------ silently ignored keys


@pytest.mark.parametrize(("assets", "key"), [
    ({"source": "builtin", "path": "/data/lmo/models"}, "assets.path"),
    ({"source": "builtin", "unit": "m"}, "assets.unit"),
    ({"source": "bop", "path": "/data/lmo/models", "categories": ["mug"]}, "assets.categories"),
])
def test_assets_keys_the_source_ignores_are_refused(assets, key):
    d = _smoke(assets=assets)
    with pytest.raises(ConfigError, match=rf"{key} = .* is not used by assets.source {assets['source']!r}"):
        config_from_dict(d)


def test_cli_set_assets_path_with_builtin_source_is_refused(tmp_path, capsys):
    out = tmp_path / "ds"
    rc, err = _run(capsys, str(SMOKE), "--out", str(out), "--set", f"assets.path={tmp_path}", "--quiet")
    assert rc == 2 and "assets.path" in err and "assets.source" in err
    assert not out.exists()


# ------------------------------------------------------------------ models_eval


def test_models_eval_regenerated_alone_has_the_bytes_of_a_fresh_run(tmp_path):
    cfg = config_from_dict(_smoke())
    out = tmp_path / "ds"
    generate(cfg, out, progress=False)
    fresh = tree_hashes(out / "models_eval")
    shutil.rmtree(out / "models_eval")
    generate(cfg, out, progress=False)
    assert tree_hashes(out / "models_eval") == fresh


# ------------------------------------------------------------------ full disk


@pytest.mark.parametrize(("method", "where", "named"), [
    ("write_bytes", ".models.", "models/obj_000001.ply"),
    ("write_text", ".models.", "models/models_info.json"),
    ("write_bytes", ".models_eval.", "models_eval/obj_000001.ply"),
    ("write_text", ".models_eval.", "models_eval/models_info.json"),
])
def test_a_full_disk_names_the_file(tmp_path, capsys, monkeypatch, method, where, named):
    real = getattr(Path, method)

    def full(self, data, *args, **kwargs):  # what write() raises on a full filesystem: no file name
        if where in str(self):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data, *args, **kwargs)

    monkeypatch.setattr(Path, method, full)
    out = tmp_path / "ds"
    rc, err = _run(capsys, str(SMOKE), "--out", str(out), "--quiet")
    assert rc == 2
    assert "(path unknown)" not in err
    assert f"{out / named}: No space left on device (ENOSPC)" in err


def test_an_error_while_a_scene_is_written_names_its_final_folder(tmp_path, monkeypatch):
    from synth.scene_builder import SceneBuilder

    def fails(self, scene_index, folder):
        raise UserError(f"{folder / 'depth' / '000000.png'}: depth contains NaN, inf or negative values")

    monkeypatch.setattr(SceneBuilder, "build_and_write", fails)
    out = tmp_path / "ds"
    with pytest.raises(UserError) as e:
        generate(config_from_dict(_smoke()), out, progress=False)
    assert ".tmp-" not in str(e.value)
    assert str(out / "train" / "000000" / "depth" / "000000.png") in str(e.value)
