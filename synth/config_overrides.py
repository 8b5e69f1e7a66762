"""Overrides of a scene config before it is validated: ``--set KEY=VALUE``, ``${NAME}`` variables, and the
difference of two configs in words (what a resumed run would change).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from synth.errors import ConfigError
from synth.params import to_plain
from synth.yaml_input import MAX_DEPTH, load_yaml

_VARIABLE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")
BOP_PATH_HINT = ("BOP_PATH is the folder that holds your BOP datasets (bop_toolkit's convention): "
                 "export BOP_PATH=/path/to/bop, so that e.g. $BOP_PATH/lmo/models exists")


def expand_variables(data: Any, variables: Mapping[str, str] | None, key: str = "") -> Any:
    """``data`` with every ``${NAME}`` in its strings replaced by ``variables[NAME]``.

    Raises:
        ConfigError: a string names a variable that ``variables`` lacks (the message names the key,
            the variable and, for ``BOP_PATH``, what it should point at).
    """
    if isinstance(data, Mapping):
        return {k: expand_variables(v, variables, f"{key}.{k}" if key else str(k)) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [expand_variables(v, variables, f"{key}[{i}]") for i, v in enumerate(data)]
    if not isinstance(data, str) or "${" not in data:
        return data

    def sub(m: re.Match) -> str:
        name = m.group(1)
        if variables is None or not variables.get(name):
            hint = f"; {BOP_PATH_HINT}" if name == "BOP_PATH" else f"; set the environment variable {name}"
            raise ConfigError(f"{key} = {data!r} uses ${{{name}}}, which is not set{hint}")
        return str(variables[name])

    return _VARIABLE.sub(sub, data)


_MISSING = object()


def config_diff(old: Any, new: Any, key: str = "", limit: int = 5) -> list[str]:
    """The dotted keys whose values differ between two plain configs (``SceneConfig.to_dict()`` forms).

    Each entry reads ``key: old -> new`` (``(absent)`` for a key one side lacks); at most ``limit`` entries,
    in key order, with a last ``... and N more`` when there are more. Empty when the two are equal.
    """
    out: list[str] = []

    def walk(a: Any, b: Any, k: str) -> None:
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            for name in sorted(set(map(str, a)) | set(map(str, b))):
                walk(a.get(name, _MISSING), b.get(name, _MISSING), f"{k}.{name}" if k else name)
        elif a != b:
            show = ["(absent)" if v is _MISSING else repr(v)[:60] for v in (a, b)]
            out.append(f"{k}: {show[0]} -> {show[1]}")

    walk(old, new, key)
    if len(out) > limit:
        out = [*out[:limit], f"... and {len(out) - limit} more"]
    return out


def apply_sets(data: Mapping[str, Any], sets: Sequence[str]) -> dict:
    """``data`` with ``KEY=VALUE`` overrides applied (``camera.distance=[0.5,1.0]``; VALUE is YAML).

    Nested keys are dotted; missing sections are created. The result still goes through the same
    validation as the file, so an unknown key or a bad value gets the same message.

    Raises:
        ConfigError: an item without ``=``, an empty key, a VALUE that is not YAML, or a key path through
            a value that is not a section.
    """
    out = to_plain(data)  # a deep copy as dicts and lists: overrides never touch the original
    for item in sets:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE (e.g. camera.distance=[0.5,1.0])")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError(f"--set {item!r}: empty key; expected KEY=VALUE with a dotted KEY like camera.distance")
        if len(parts) > MAX_DEPTH:
            raise ConfigError(f"--set {item[:80]!r}...: a key {len(parts)} levels deep; allowed: at most {MAX_DEPTH}")
        try:
            value = load_yaml(text, f"--set {item!r}") if text.strip() else None
        except ConfigError as e:  # the same limits as a file; the message keeps its old wording
            raise ConfigError(str(e).replace(": not valid YAML", ": value is not valid YAML", 1)) from None
        node = out
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                where = ".".join(parts[: i + 1])
                raise ConfigError(f"--set {item!r}: {where} is {nxt!r}, not a section with keys")
            node = nxt
        node[parts[-1]] = value
    return out
