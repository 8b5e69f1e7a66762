"""List the modules and functions that outgrow one sitting: modules over 600 lines, functions over 80.

    python tools/code_size.py                          # synth/, eval/ and posemodels/, the default limits
    python tools/code_size.py eval --max-function 60   # one package, another limit
    python tools/code_size.py --check                  # exit 1 when anything is over (for a hook or CI)

A module's size is its line count; a function's (or method's) is from its ``def`` line to its last line, the
docstring included and the decorators not. Nested functions count on their own and inside their parent.
Standard library only, so it runs with any python3.
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("synth", "eval", "posemodels")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


@dataclass(frozen=True)
class Oversize:
    """One module or function over its limit: ``path`` relative to the root, ``name`` '' for a module."""

    path: str
    name: str
    line: int
    lines: int


def _functions(tree: ast.AST, prefix: str = ""):
    """``(qualified name, def line, line count)`` of every function and method in ``tree``, nested included."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            name = prefix + node.name
            yield name, node.lineno, node.end_lineno - node.lineno + 1
            yield from _functions(node, name + ".")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, prefix + node.name + ".")
        else:
            yield from _functions(node, prefix)


def oversize(paths: list[Path], root: Path, max_module: int = MAX_MODULE_LINES,
             max_function: int = MAX_FUNCTION_LINES) -> list[Oversize]:
    """The modules over ``max_module`` lines and the functions over ``max_function`` lines under ``paths``
    (files or folders of ``.py`` files), modules first, each group largest first."""
    files = sorted({f for p in paths for f in ([p] if p.is_file() else p.rglob("*.py"))})
    modules, functions = [], []
    for f in files:
        text = f.read_text(encoding="utf-8")
        rel = f.resolve().relative_to(root.resolve()).as_posix() if f.resolve().is_relative_to(root.resolve()) \
            else f.as_posix()
        n = len(text.splitlines())
        if n > max_module:
            modules.append(Oversize(rel, "", 1, n))
        for name, line, size in _functions(ast.parse(text, filename=str(f))):
            if size > max_function:
                functions.append(Oversize(rel, name, line, size))
    return sorted(modules, key=lambda o: -o.lines) + sorted(functions, key=lambda o: -o.lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="*", help=f"files or folders (default: {' '.join(PACKAGES)} under the repo root)")
    ap.add_argument("--max-module", type=int, default=MAX_MODULE_LINES, help="module limit in lines (default 600)")
    ap.add_argument("--max-function", type=int, default=MAX_FUNCTION_LINES,
                    help="function limit in lines (default 80)")
    ap.add_argument("--check", action="store_true", help="exit 1 when anything is over its limit")
    args = ap.parse_args(argv)
    paths = [Path(p) for p in args.paths] or [ROOT / p for p in PACKAGES]
    for p in paths:
        if not p.exists():
            ap.error(f"{p}: no such file or folder")
    found = oversize(paths, ROOT, args.max_module, args.max_function)
    for o in found:
        what = "module" if not o.name else f"function {o.name}"
        print(f"{o.path}:{o.line}: {what}: {o.lines} lines (limit "
              f"{args.max_module if not o.name else args.max_function})")
    n_mod = sum(not o.name for o in found)
    print(f"{n_mod} module(s) over {args.max_module} lines, {len(found) - n_mod} function(s) over "
          f"{args.max_function} lines", file=sys.stderr)
    return 1 if args.check and found else 0


if __name__ == "__main__":
    sys.exit(main())
