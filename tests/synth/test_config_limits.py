"""Config files and ``--set`` values that are not a config a user meant (issue 27): one line naming the input.

Alias bombs, deep nesting, recursive aliases, binary files and folders given as the config; and the dispatcher
reporting a bad config as the user's error (exit 2), not as a bug.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from posemodels.commands import main
from synth.config import apply_sets, load_config
from synth.errors import ConfigError, UserError
from synth.yaml_input import MAX_DEPTH, MAX_VALUES, load_yaml

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"


def _bomb(levels: int, width: int = 10) -> str:
    """A "billion laughs" document: ``width ** levels`` values once expanded, a few hundred bytes of text."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\nnum_scenes: 1\n"


def test_config_scalar_errors_are_user_errors():
    # synth.config had its own ConfigError(ValueError): the dispatcher took every bad config for a bug
    assert issubclass(ConfigError, UserError)
    with pytest.raises(UserError, match=r"num_scenes = -1 is out of range"):
        load_config(SMOKE, sets=["num_scenes=-1"])


def test_generate_with_a_bad_set_value_exits_2_naming_the_key(tmp_path, capsys):
    code = main(["generate", str(SMOKE), "--out", str(tmp_path / "d"), "--set", "num_scenes=-1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "s2r generate: error:" in err and "num_scenes = -1 is out of range" in err
    assert "bug" not in err
    assert not (tmp_path / "d").exists()


def test_alias_bomb_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "bomb.yaml"
    p.write_text(_bomb(levels=9))  # 10**10 values: before, loading grew past gigabytes
    assert p.stat().st_size < 1024
    with pytest.raises(ConfigError, match=rf"bomb.yaml: the YAML expands to more than {MAX_VALUES} values"):
        load_config(p)


def test_alias_bomb_in_a_set_value_is_refused():
    bomb = "{" + _bomb(levels=7).replace("\n", ", ").rstrip(", ") + "}"
    with pytest.raises(ConfigError, match=r"--set 'physics=.*expands to more than"):
        apply_sets({}, [f"physics={bomb}"])


def test_aliases_within_the_limit_still_load(tmp_path):
    p = tmp_path / "ok.yaml"
    p.write_text("num_scenes: 1\ncamera: {distance: &d [0.5, 0.6]}\nworkspace: {half_extent: *d}\n")
    cfg = load_config(p)
    assert cfg.workspace.half_extent == (0.5, 0.6)


def test_recursive_alias_is_refused(tmp_path):
    p = tmp_path / "loop.yaml"
    p.write_text("num_scenes: 1\nphysics: &p {inner: *p}\n")
    with pytest.raises(ConfigError, match=r"loop.yaml: alias \*p \(line 2\) refers to a collection that contains it"):
        load_config(p)


@pytest.mark.parametrize("style", ["flow", "block"])
def test_deep_nesting_is_refused_naming_the_file_not_a_recursion_error(tmp_path, style):
    p = tmp_path / "deep.yaml"
    n = 20_000 if style == "flow" else 2_000
    if style == "flow":
        p.write_text("num_scenes: 1\nphysics: " + "[" * n + "]" * n + "\n")
    else:
        p.write_text("num_scenes: 1\n" + "".join(f"{' ' * i}k{i}:\n" for i in range(n)) + " " * n + "v: 1\n")
    with pytest.raises(ConfigError, match=rf"deep.yaml: the YAML nests more than {MAX_DEPTH} levels deep \(line"):
        load_config(p)


def test_deep_expansion_through_chained_aliases_is_refused():
    # every anchor wraps the previous one: the text nests 2 levels, the value MAX_DEPTH + 10
    lines = ["a0: &a0 1"] + [f"a{i}: &a{i} [*a{i - 1}]" for i in range(1, MAX_DEPTH + 10)]
    with pytest.raises(ConfigError, match=r"chain: the YAML nests more than"):
        load_yaml("\n".join(lines), "chain")


def test_deep_set_key_is_refused():
    with pytest.raises(ConfigError, match=rf"levels deep; allowed: at most {MAX_DEPTH}"):
        apply_sets({}, [".".join(["k"] * 20_000) + "=1"])


def test_binary_config_names_the_file(tmp_path):
    p = tmp_path / "binary.yaml"
    p.write_bytes(b"num_scenes: 1\n\xff\xfe\x00\x89PNG")
    with pytest.raises(ConfigError, match=r"binary.yaml: not a text file \(byte 14 is not UTF-8\)"):
        load_config(p)


def test_folder_given_as_the_config_says_folder(tmp_path, capsys):
    folder = tmp_path / "scenes"
    folder.mkdir()
    with pytest.raises(ConfigError, match=r"config file .*scenes is a folder; allowed: a YAML file"):
        load_config(folder)
    code = main(["generate", str(folder), "--out", str(tmp_path / "d")])
    err = capsys.readouterr().err
    assert code == 2 and "is a folder" in err and "not found" not in err


def test_set_values_still_parse_as_yaml():
    out = apply_sets({"camera": {}}, ["camera.distance=[0.5,1.0]", "seed=3"])
    assert out == {"camera": {"distance": [0.5, 1.0]}, "seed": 3}


def test_rerun_with_another_num_scenes_names_the_key(tmp_path):
    from synth import bop
    from synth.config import config_from_dict
    from synth.generate import MANIFEST_FORMAT, config_hash, generate
    from synth.testing import tiny_scene_config

    old = config_from_dict(tiny_scene_config())
    out = tmp_path / "d"
    out.mkdir()
    bop.write_json(out / "manifest.json", {"format": MANIFEST_FORMAT, "splits": {"test": {
        "config_hash": config_hash(old), "config": old.to_dict(), "seed": 0, "completed": [0]}}})
    new = config_from_dict({**tiny_scene_config(), "num_scenes": 2, "camera": {
        **tiny_scene_config()["camera"], "lookat_jitter": 0.01}})
    with pytest.raises(UserError, match=r"split 'test' was generated from a different config "
                                        r"\(camera\.lookat_jitter: 0\.0 -> 0\.01; num_scenes: 1 -> 2\)"):
        generate(new, out, progress=False)


def test_config_diff_lists_keys_absent_on_one_side_and_caps_the_list():
    from synth.config_overrides import config_diff

    assert config_diff({"a": {"b": 1}}, {"a": {"b": 1}}) == []
    assert config_diff({"a": {"b": 1}}, {"a": {}, "c": 2}) == ["a.b: 1 -> (absent)", "c: (absent) -> 2"]
    many = config_diff({f"k{i}": 0 for i in range(8)}, {f"k{i}": 1 for i in range(8)}, limit=3)
    assert many == ["k0: 0 -> 1", "k1: 0 -> 1", "k2: 0 -> 1", "... and 5 more"]


def test_a_device_given_as_the_config_is_refused_without_reading_it(capsys, tmp_path):
    with pytest.raises(ConfigError, match=r"config file /dev/zero is not a regular file; allowed: a YAML file"):
        load_config("/dev/zero")
    assert main(["generate", "/dev/zero", "--out", str(tmp_path / "d")]) == 2
    assert "/dev/zero is not a regular file" in capsys.readouterr().err
