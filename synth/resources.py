"""Run-time data shipped inside the package: the scene presets.

The presets live in ``synth/presets/*.yaml`` (package data, so they are in the wheel; the checkout's
top-level ``scenes/`` is a link to that folder). A config argument may name a preset (``smoke`` or
``smoke.yaml``) or be a path; a path that exists wins.
"""

from __future__ import annotations

import os
from pathlib import Path

from synth.errors import UserError

PRESETS_DIR = Path(__file__).resolve().parent / "presets"


def preset_names() -> list[str]:
    """Names of the shipped scene presets (file stems), sorted."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.yaml"))


def resolve_config_path(config: str | os.PathLike) -> Path:
    """A config argument as a file: an existing path as given, else a shipped preset of that name.

    Raises:
        UserError: neither a path nor a preset; the message says both and lists the presets. A path that
            exists but is no file (a folder, a device) is returned as given, for
            :func:`synth.yaml_input.read_yaml_file` to refuse by name.
    """
    path = Path(config)
    if path.exists():  # a folder or a device is refused by the reader (synth.yaml_input), in those words
        return path
    name = str(config)
    looks_like_name = "/" not in name and os.sep not in name
    if looks_like_name:
        stem = name[:-5] if name.endswith(".yaml") else name
        if (PRESETS_DIR / f"{stem}.yaml").is_file():
            return PRESETS_DIR / f"{stem}.yaml"
    raise UserError(f"config file not found: {config} (and no shipped preset of that name; presets: "
                     f"{preset_names()})")
