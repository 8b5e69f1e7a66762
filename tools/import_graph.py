"""Import circles and private names imported across modules, from the source (``ast``; nothing is imported).

::

    python tools/import_graph.py synth eval posemodels benchmarks   # exit 1 and one line per finding if any

Every ``import`` / ``from ... import`` statement of a module is an edge, wherever it stands: at the top or
inside a function (a lazy import runs when it is called and closes a circle all the same). Two kinds are not
edges, because they never run an import: statements under ``if TYPE_CHECKING:`` (annotations only), and the
implicit import of a parent package's ``__init__`` (``import a.b.c`` runs ``a/b/__init__.py``; counting it would
make every package that re-exports its modules a circle with them, which Python resolves by design).

Registries count too: a string constant that is exactly the name of a scanned module (``"posemodels.g2l"``, or
``"posemodels.g2l:build_model"``) is an edge, as ``importlib.import_module`` of it is the import the registry
makes (:data:`posemodels.commands.PROVIDERS`, :data:`posemodels.base.MODELS`). The body of an
``if __name__ == "__main__":`` block is no edge of the module: it runs only when the file is the script, as the
module ``__main__``, which no module imports (``python -m posemodels.cli`` imports ``posemodels.cli`` afresh).

``from pkg import name`` is an edge to ``pkg.name`` when that is a module of the scanned tree, else to ``pkg``.
Only modules of the scanned packages are nodes. A circle is reported as one strongly connected component
with one of its cycles spelled out; a private name is ``from mod import _name`` with ``mod`` another module of
the tree (``__future__``, dunders and the module's own package ``__init__`` re-exports are not private names).
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Iterable
from pathlib import Path


def module_files(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    """``{dotted module name: file}`` of every ``.py`` file under ``root/PACKAGE`` for each package."""
    out: dict[str, Path] = {}
    for pkg in packages:
        base = root / pkg
        if base.is_file() and base.suffix == ".py":
            out[base.stem] = base
            continue
        for f in sorted(base.rglob("*.py")):
            parts = f.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _is_main_block(test: ast.expr) -> bool:
    return (isinstance(test, ast.Compare) and isinstance(test.left, ast.Name) and test.left.id == "__name__"
            and len(test.comparators) == 1 and isinstance(test.comparators[0], ast.Constant)
            and test.comparators[0].value == "__main__")


def _imports(tree: ast.AST) -> Iterable[ast.Import | ast.ImportFrom | ast.Constant]:
    """Every import statement and string constant of ``tree`` except those in the body of an
    ``if TYPE_CHECKING:`` or ``if __name__ == "__main__":``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and (_is_type_checking(node.test) or _is_main_block(node.test)):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom) or (
                isinstance(node, ast.Constant) and isinstance(node.value, str)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def scan(files: dict[str, Path]) -> tuple[dict[str, set[str]], list[str]]:
    """The import graph ``{module: modules it imports}`` (scanned modules only) and the private-name findings
    (``"FILE:LINE: module imports _name from other"``)."""
    graph: dict[str, set[str]] = {m: set() for m in files}
    private: list[str] = []
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in _imports(tree):
            if isinstance(node, ast.Constant):  # a registry entry: "pkg.module" or "pkg.module:attr"
                name = node.value.split(":", 1)[0]
                if name in files and "." in name:
                    graph[mod].add(name)
                continue
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name in files:
                        graph[mod].add(alias.name)
                continue
            target = _absolute(mod, is_pkg, node)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in files:
                    graph[mod].add(sub)
                elif target in files:
                    graph[mod].add(target)
                    name = alias.name
                    own_package = is_pkg and target.startswith(mod + ".")
                    if name.startswith("_") and not name.startswith("__") and target != mod and not own_package:
                        private.append(f"{path}:{node.lineno}: {mod} imports {name} from {target}")
        graph[mod].discard(mod)
    return graph, private


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module, each sorted, in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def one_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """A shortest cycle through the first module of ``component`` (breadth-first inside the component)."""
    members, start = set(component), component[0]
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    return component


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("packages", nargs="+", help="package folders (or .py files) relative to --root")
    p.add_argument("--root", default=str(Path(__file__).resolve().parents[1]), help="repository root")
    args = p.parse_args(argv)
    root = Path(args.root)
    missing = [pkg for pkg in args.packages if not (root / pkg).exists()]
    if missing:
        p.error(f"not found under {root}: {', '.join(missing)}")
    graph, private = scan(module_files(root, args.packages))
    circles = strongly_connected(graph)
    for comp in circles:
        print(f"circle of {len(comp)} modules: {' -> '.join(one_cycle(graph, comp))}  (all: {', '.join(comp)})")
    for line in private:
        print(f"private name: {line}")
    n_edges = sum(len(v) for v in graph.values())
    print(f"{len(graph)} modules, {n_edges} imports: {len(circles)} circles, {len(private)} private names imported "
          "across modules", file=sys.stderr)
    return 1 if circles or private else 0


if __name__ == "__main__":
    sys.exit(main())
