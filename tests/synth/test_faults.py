"""Bad input and faults (issue 18, part B): a one-line error or a warning, and nothing written half-way."""

from __future__ import annotations

from pathlib import Path

import pytest

from synth.config import ConfigError, load_config

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"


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
