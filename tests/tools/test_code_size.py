"""tools/code_size.py: the modules and functions over their limits, nested ones and methods counted."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("code_size", REPO / "tools" / "code_size.py")
code_size = importlib.util.module_from_spec(_spec)
sys.modules["code_size"] = code_size  # its dataclass looks its module up
_spec.loader.exec_module(code_size)


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def test_oversize_names_modules_functions_methods_and_nested(tmp_path):
    body = [f"    x{i} = {i}" for i in range(5)]
    _write(tmp_path / "small.py", ["def f():", *body[:2]])
    _write(tmp_path / "big.py", ["class C:", "    def m(self):", *["    " + b for b in body], "",
                                 "def outer():", "    def inner():", *["    " + b for b in body], *body,
                                 *[f"# {i}" for i in range(10)]])
    found = code_size.oversize([tmp_path], tmp_path, max_module=20, max_function=5)
    assert [(o.path, o.name, o.line, o.lines) for o in found] == [
        ("big.py", "", 1, 30),
        ("big.py", "outer", 9, 12),
        ("big.py", "C.m", 2, 6),
        ("big.py", "outer.inner", 10, 6),
    ]
    assert code_size.oversize([tmp_path], tmp_path, max_module=100, max_function=100) == []


def test_check_exits_1_only_when_something_is_over(tmp_path, capsys):
    f = _write(tmp_path / "m.py", ["def f():", "    return 1"])
    assert code_size.main([str(f), "--check"]) == 0
    assert code_size.main([str(f), "--check", "--max-function", "1"]) == 1
    out = capsys.readouterr().out
    assert "function f: 2 lines (limit 1)" in out
