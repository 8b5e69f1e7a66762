"""tools/import_graph.py: no import circle and no private name imported across modules in the packages, and
the tool finds what it should (planted circles through lazy imports and registries, private names)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "import_graph.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=120)


def test_the_packages_have_no_circle_and_no_private_import():
    res = _run("synth", "eval", "posemodels", "benchmarks")
    assert res.returncode == 0, res.stdout
    assert "0 circles, 0 private names" in res.stderr


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        f = tmp_path / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return tmp_path


@pytest.mark.parametrize("b_text", [
    "from pkg.a import x\n",  # top-level
    "def f():\n    from pkg import a\n    return a\n",  # lazy, inside a function
    "REGISTRY = {'a': 'pkg.a:build'}\n",  # a registry string imported by name
])
def test_a_circle_is_found_however_the_edge_is_made(tmp_path, b_text):
    root = _tree(tmp_path, {"pkg/__init__.py": "", "pkg/a.py": "import pkg.b\nx = 1\n", "pkg/b.py": b_text})
    res = _run("pkg", "--root", str(root))
    assert res.returncode == 1 and "circle of 2 modules: pkg.a -> pkg.b -> pkg.a" in res.stdout


def test_type_checking_and_main_blocks_are_no_edges(tmp_path):
    root = _tree(tmp_path, {
        "pkg/__init__.py": "", "pkg/a.py": "import pkg.b\n",
        "pkg/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import a\n"
                    "if __name__ == '__main__':\n    from pkg.a import main\n",
    })
    res = _run("pkg", "--root", str(root))
    assert res.returncode == 0, res.stdout


def test_a_private_name_from_another_module_is_found(tmp_path):
    root = _tree(tmp_path, {"pkg/__init__.py": "from pkg.a import _own\n", "pkg/a.py": "_own = 1\n",
                            "pkg/b.py": "from pkg.a import _own\nfrom .a import __doc__\n"})
    res = _run("pkg", "--root", str(root))
    assert res.returncode == 1
    assert res.stdout.count("private name") == 1 and "pkg.b imports _own from pkg.a" in res.stdout
