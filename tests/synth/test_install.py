"""What a new user on a fresh machine gets: shipped presets, ${BOP_PATH}, --set, per-split seeds, the CLI's
conventions, and a wheel that runs outside the checkout."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from posemodels.commands import main as s2r
from synth.config import ConfigError, apply_sets, expand_variables, load_config
from synth.generate import generate, read_manifest
from synth.resources import PRESETS_DIR, preset_names, resolve_config_path
from synth.seeds import master_seed, split_seed

REPO = Path(__file__).resolve().parents[2]
SMOKE = PRESETS_DIR / "smoke.yaml"


# ---------------------------------------------------------------- shipped data, no workspace paths


def test_presets_ship_inside_the_package_and_resolve_by_name():
    assert {"smoke", "lmo_like", "occlusion", "intrinsics", "illumination", "noise", "category"} <= set(preset_names())
    assert resolve_config_path("smoke") == SMOKE == resolve_config_path("smoke.yaml")
    assert resolve_config_path(str(SMOKE)) == SMOKE  # a path that exists is used as it is
    with pytest.raises(ValueError, match=r"config file not found: nope \(and no shipped preset of that name"):
        resolve_config_path("nope")
    # the checkout's scenes/ and assets/ are links to the shipped folders, not copies
    assert (REPO / "scenes").resolve() == PRESETS_DIR and (REPO / "assets" / "manifest.yaml").resolve().is_file()


def test_no_file_of_the_package_or_the_presets_names_the_workspace():
    offenders = []
    for pkg in ("synth", "eval", "posemodels"):
        for f in (REPO / pkg).rglob("*"):
            if f.is_file() and f.suffix in (".py", ".yaml", ".yml", ".json", ".md", ".txt"):
                text = f.read_text(errors="replace")
                if "shared/real" in text or "../shared" in text:
                    offenders.append(str(f.relative_to(REPO)))
    assert offenders == [], f"workspace paths in shipped files: {offenders}"


def test_bop_path_expands_and_an_unset_variable_is_named():
    cfg = load_config(PRESETS_DIR / "lmo_like.yaml", variables={"BOP_PATH": "/data/bop"})
    assert cfg.assets.path == "/data/bop/lmo/models"
    with pytest.raises(ConfigError) as e:
        load_config(PRESETS_DIR / "lmo_like.yaml", variables={})
    msg = str(e.value)
    assert "assets.path = '${BOP_PATH}/lmo/models' uses ${BOP_PATH}, which is not set" in msg
    assert "export BOP_PATH=" in msg
    with pytest.raises(ConfigError, match=r"x\.y\[1\] = 'a\$\{OTHER\}' uses \$\{OTHER\}, which is not set; set the "
                                          r"environment variable OTHER"):
        expand_variables({"x": {"y": ["ok", "a${OTHER}"]}}, {"BOP_PATH": "/b"})
    assert expand_variables({"p": "${A}/${A}-x", "n": 3}, {"A": "q"}) == {"p": "q/q-x", "n": 3}


def test_unset_bop_path_is_one_line_from_the_cli(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("BOP_PATH", raising=False)
    assert s2r(["generate", "lmo_like", "--out", str(tmp_path / "d"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "uses ${BOP_PATH}, which is not set" in err and "Traceback" not in err
    assert not (tmp_path / "d").exists()  # nothing written


# ---------------------------------------------------------------- --set KEY=VALUE


def test_set_overrides_any_key_through_the_same_validation():
    cfg = load_config(SMOKE, sets=["camera.distance=[0.5, 1.0]", "num_scenes=1", "physics.max_time_s=1.5",
                                   "output.depth_scale=1"])
    assert cfg.camera.distance == (0.5, 1.0) and cfg.num_scenes == 1 and cfg.physics["max_time_s"] == 1.5
    assert cfg.output.depth_scale == 1.0
    with pytest.raises(ConfigError, match=r"smoke.yaml: unknown camera parameter 'focal'; allowed: \['intrinsics'"):
        load_config(SMOKE, sets=["camera.focal=3"])
    with pytest.raises(ConfigError, match=r"camera.distance = \[1.0, 0.5\] has low > high"):
        load_config(SMOKE, sets=["camera.distance=[1.0, 0.5]"])
    with pytest.raises(ConfigError, match=r"--set 'camera.distance': expected KEY=VALUE"):
        load_config(SMOKE, sets=["camera.distance"])
    with pytest.raises(ConfigError, match=r"--set 'seed.x=1': seed is 0, not a section with keys"):
        load_config(SMOKE, sets=["seed.x=1"])
    with pytest.raises(ConfigError, match=r"--set 'a..b=1': empty key"):
        load_config(SMOKE, sets=["a..b=1"])
    with pytest.raises(ConfigError, match=r"--set 'x=\[1': value is not valid YAML"):
        load_config(SMOKE, sets=["x=[1"])
    data = {"camera": {"distance": [0.4, 0.5]}}
    assert apply_sets(data, ["camera.distance=[1, 2]"])["camera"]["distance"] == [1, 2]
    assert data == {"camera": {"distance": [0.4, 0.5]}}  # the original is not touched


def test_set_on_the_cli_changes_what_is_generated(tmp_path):
    out = tmp_path / "d"
    assert s2r(["generate", "smoke", "--out", str(out), "--quiet", "--set", "num_scenes=1",
                "--set", "frames_per_scene=1", "--set", "camera.intrinsics.width=80",
                "--set", "camera.intrinsics.height=60"]) == 0
    cam = json.loads((out / "train" / "000000" / "scene_camera.json").read_text())
    assert list(cam) == ["0"]
    entry = read_manifest(out)["splits"]["train"]
    assert entry["config"]["num_scenes"] == 1 and entry["config"]["camera"]["intrinsics"]["width"] == 80


# ---------------------------------------------------------------- seeds per split


def test_split_seeds_are_derived_from_config_seed_and_split_name():
    assert split_seed(0, "train") != split_seed(0, "test") != split_seed(1, "test")
    assert split_seed(0, "test") == split_seed(0, "test") == 3024354722  # stable across runs and machines
    assert master_seed(0, "test").origin == "derived"
    explicit = master_seed(0, "test", 7)
    assert (explicit.seed, explicit.origin) == (7, "explicit")
    with pytest.raises(ValueError, match="seed must be an integer >= 0, got -1"):
        master_seed(0, "test", -1)


def _tiny(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.yaml"
    text = SMOKE.read_text().replace("num_scenes: 2", "num_scenes: 1").replace("frames_per_scene: 2",
                                                                                "frames_per_scene: 1")
    p.write_text(text.replace("width: 160, height: 120", "width: 80, height: 60"))
    return p


def _scene_bytes(root: Path, split: str) -> dict[str, bytes]:
    d = root / split / "000000"
    return {str(f.relative_to(d)): f.read_bytes() for f in sorted(d.rglob("*")) if f.is_file()}


@pytest.mark.slow
def test_test_split_is_not_a_copy_of_train_unless_the_same_seed_is_asked(tmp_path):
    cfg = _tiny(tmp_path)
    out = tmp_path / "ds"
    for split in ("train", "test"):
        assert s2r(["generate", str(cfg), "--out", str(out), "--split", split, "--quiet"]) == 0
    assert _scene_bytes(out, "train")["rgb/000000.png"] != _scene_bytes(out, "test")["rgb/000000.png"]
    m = read_manifest(out)["splits"]
    assert m["test"]["seed"] == split_seed(0, "test") and m["test"]["seed_origin"]["origin"] == "derived"
    assert m["test"]["seed_origin"]["config_seed"] == 0
    # the same explicit --seed for two splits: the same scenes, as asked
    for split in ("a", "b"):
        assert s2r(["generate", str(cfg), "--out", str(out), "--split", split, "--seed", "5", "--quiet"]) == 0
    assert _scene_bytes(out, "a") == _scene_bytes(out, "b")
    assert read_manifest(out)["splits"]["a"]["seed_origin"] == {"seed": 5, "config_seed": 0, "split": "a",
                                                                "origin": "explicit"}


def test_resuming_with_another_seed_is_refused(tmp_path, capsys):
    cfg = _tiny(tmp_path)
    out = tmp_path / "ds"
    assert s2r(["generate", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert s2r(["generate", str(cfg), "--out", str(out), "--quiet"]) == 0  # same derived seed: nothing to do
    assert s2r(["generate", str(cfg), "--out", str(out), "--seed", "3", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"split 'train' was generated with master seed {split_seed(0, 'train')}, now 3 (explicit)" in err


@pytest.mark.slow
def test_a_manifest_from_before_split_seeds_completes_with_its_recorded_seed(tmp_path):
    cfg = load_config(_tiny(tmp_path), sets=["num_scenes=2"])
    out = tmp_path / "ds"
    generate(cfg, out, seed=cfg.seed, progress=False)  # what the old code did: master seed = config seed
    first = _scene_bytes(out, "train")
    m = json.loads((out / "manifest.json").read_text())
    del m["splits"]["train"]["seed_origin"]
    m["splits"]["train"]["completed"] = [0]
    (out / "manifest.json").write_text(json.dumps(m))
    shutil.rmtree(out / "train" / "000001")
    generate(cfg, out, progress=False)  # no seed given: the recorded one, not a derived one
    assert _scene_bytes(out, "train") == first
    ref = tmp_path / "ref"
    generate(cfg, ref, seed=cfg.seed, progress=False)
    d1, d2 = out / "train" / "000001", ref / "train" / "000001"
    assert (d1 / "rgb" / "000000.png").read_bytes() == (d2 / "rgb" / "000000.png").read_bytes()


# ---------------------------------------------------------------- CLI conventions


def test_version_help_defaults_and_examples(capsys):
    from importlib import metadata

    with pytest.raises(SystemExit) as e:
        s2r(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"s2r {metadata.version('sim2real-pose')}"
    from posemodels.commands import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        text = p.format_help()
        assert "example:\n  s2r " + name in text, f"s2r {name} --help has no example"
    gen = sub.choices["generate"].format_help()
    assert "--set KEY=VALUE" in gen and "(default: " in sub.choices["train"].format_help()
    assert "(default: [])" not in gen and "(default: None)" not in gen


# ---------------------------------------------------------------- the wheel, outside the checkout


def _site_packages(venv: Path) -> Path:
    return Path(sysconfig.get_path("purelib", vars={"base": str(venv), "platbase": str(venv)}))


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    """Build the wheel from a copy of the sources, install it into a fresh venv and generate with it.

    The wheel itself goes in with ``--no-deps``; its dependencies are borrowed read-only from the running
    (locked) environment through a ``.pth`` line added after the install, so the test needs no network and
    the package under test is the wheel's copy, never the checkout.
    """
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for pkg in ("synth", "eval", "posemodels"):
        shutil.copytree(REPO / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(wheels), str(src)], check=True, capture_output=True)
    (wheel,) = wheels.glob("sim2real_pose-*.whl")
    import zipfile

    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"synth/presets/smoke.yaml", "synth/presets/lmo_like.yaml", "synth/assets/manifest.yaml"} <= names
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True,
                   capture_output=True)
    (_site_packages(venv) / "borrowed_deps.pth").write_text(str(_site_packages(Path(sys.prefix))) + "\n")

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYOPENGL_PLATFORM"] = env.get("PYOPENGL_PLATFORM", "egl")
    where = subprocess.run([str(py), "-c", "import synth; print(synth.__file__)"], cwd=work, env=env, check=True,
                           capture_output=True, text=True).stdout.strip()
    assert Path(where).is_relative_to(venv), where
    exe = str(venv / "bin" / "s2r")
    run = subprocess.run([exe, "generate", "smoke", "--out", "ds", "--quiet", "--set", "num_scenes=1",
                          "--set", "frames_per_scene=1"], cwd=work, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    info = subprocess.run([exe, "info", "ds"], cwd=work, env=env, capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    assert "split 'train': 1 scenes, 1 frames" in info.stdout
    version = subprocess.run([exe, "--version"], cwd=work, env=env, capture_output=True, text=True)
    assert version.stdout.startswith("s2r ")
