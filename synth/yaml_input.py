"""YAML that a user wrote, read with limits: the one owner of parsing config files and ``--set`` values.

``yaml.safe_load`` runs no code, but it trusts the document's shape. Three shapes that a small input can
have are refused here, with a :class:`~synth.errors.ConfigError` naming where the YAML came from:

- *a key given twice* in one mapping (PyYAML keeps the last one silently);
- *too many values once aliases are expanded*: ``&a [x, x, ...]`` referred to by ``*a`` nine times over
  ("billion laughs") is 1 KB of text and 10^9 values for whoever walks the tree (copying, ``${...}``
  expansion, hashing). At most :data:`MAX_VALUES` values are allowed; an alias that refers to the collection
  containing it (a tree that never ends) is refused too;
- *nesting deeper than* :data:`MAX_DEPTH` (20,000 brackets would overflow the parser's recursion). A scene
  config nests five levels.

The limits are checked on PyYAML's node graph, before any Python object is built, and count a value once for
every place it appears: what a later walk of the loaded tree will visit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from synth.errors import ConfigError

MAX_DEPTH = 64  # collections inside collections; a scene config has 5
MAX_VALUES = 200_000  # scalars and collections, aliases expanded; a 1000-value camera sweep is about 20,000
MAX_BYTES = 16 * 1024 * 1024  # a config file; the largest shipped preset is 5 KB
MAX_WHERE = 100  # characters of a ``--set`` item shown in a message

DUPLICATE_KEY = "{where}: key {key!r} appears twice in one mapping (line {first} and line {line}); keep one"
TOO_DEEP = "{where}: the YAML nests more than {limit} levels deep (line {line}); allowed: at most {limit}"
TOO_MANY = ("{where}: the YAML expands to more than {limit} values once its aliases (*name) are expanded; "
            "allowed: at most {limit} (write the values out, or use fewer aliases)")
RECURSIVE = ("{where}: alias *{alias} (line {line}) refers to a collection that contains it, so the value never "
             "ends; allowed: aliases to finished values only")
NOT_TEXT = "{where}: not a text file (byte {byte} is not UTF-8); a config is YAML text"
TOO_BIG = "{where}: {size} bytes; allowed: a YAML config of at most {limit} bytes"


class _Refused(Exception):
    """Raised inside the loader; :func:`load_yaml` turns it into a ConfigError naming the input."""

    def __init__(self, template: str, **fields: Any):
        super().__init__(template)
        self.template, self.fields = template, fields


class _LimitedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys, deep nesting and alias expansion beyond the limits."""

    def __init__(self, stream: str):
        super().__init__(stream)
        self._depth = 0
        self._finished: set[int] = set()  # ids of the nodes whose composition is complete

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            target = self.anchors.get(event.anchor)
            if target is not None and id(target) not in self._finished:  # an alias inside its own anchor
                raise _Refused(RECURSIVE, alias=event.anchor, line=event.start_mark.line + 1)
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _Refused(TOO_DEEP, limit=MAX_DEPTH, line=self.peek_event().start_mark.line + 1)
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        self._finished.add(id(node))
        return node

    def compose_document(self) -> yaml.Node:
        node = super().compose_document()
        _check_expansion(node)
        return node


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def _check_expansion(root: yaml.Node) -> None:
    """Refuse a node graph whose expanded tree exceeds :data:`MAX_VALUES` or :data:`MAX_DEPTH`, or never ends.

    An iterative depth-first walk that measures each distinct node once (aliases share nodes), so the cost
    is that of the text, not of its expansion. The composer has refused aliases inside their own anchor, so
    the graph has no cycle.
    """
    size: dict[int, int] = {}
    depth: dict[int, int] = {}
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, finished = stack.pop()
        key = id(node)
        if finished:
            kids = _children(node)
            size[key] = 1 + sum(size[id(k)] for k in kids)
            depth[key] = 1 + max((depth[id(k)] for k in kids), default=0)
            if size[key] > MAX_VALUES:
                raise _Refused(TOO_MANY, limit=MAX_VALUES)
            if depth[key] > MAX_DEPTH:
                raise _Refused(TOO_DEEP, limit=MAX_DEPTH, line=node.start_mark.line + 1)
            continue
        if key in size:
            continue
        stack.append((node, True))
        stack.extend((k, False) for k in _children(node))


def _construct_unique_mapping(loader: _LimitedLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            continue  # the base constructor reports unhashable keys itself
        line = key_node.start_mark.line + 1
        if key in seen:
            raise _Refused(DUPLICATE_KEY, key=str(key), first=seen[key], line=line)
        seen[key] = line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_LimitedLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping)


def load_yaml(text: str, where: str | Path) -> Any:
    """Parse YAML text a user wrote, within the limits above.

    Parameters
    ----------
    text : the YAML document.
    where : what the text is, for messages: a file path, or ``--set 'KEY=VALUE'``.

    Raises
    ------
    ConfigError
        A duplicate key, nesting deeper than :data:`MAX_DEPTH`, more than :data:`MAX_VALUES` values with
        aliases expanded, a recursive alias, or text that is not YAML; the message names ``where``.
    """
    where = str(where) if len(str(where)) <= MAX_WHERE else str(where)[:MAX_WHERE] + "..."  # one readable line
    try:
        return yaml.load(text, Loader=_LimitedLoader)  # noqa: S506 - a SafeLoader subclass
    except _Refused as e:
        raise ConfigError(e.template.format(where=where, **e.fields)) from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: not valid YAML ({e})".replace("\n", " ")) from None


def read_yaml_file(path: str | Path, what: str = "config file") -> Any:
    """The parsed content of a YAML file a user gave (:func:`load_yaml`), or a ConfigError naming the file.

    A missing path, a folder, a file over :data:`MAX_BYTES` and bytes that are not UTF-8 are refused in
    words, each naming ``path``.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{what} {path} is a folder; allowed: a YAML file (or the name of a shipped preset)")
    if path.exists() and not path.is_file():  # a device or a pipe (/dev/zero would be read for ever)
        raise ConfigError(f"{what} {path} is not a regular file; allowed: a YAML file")
    if not path.is_file():
        raise ConfigError(f"{what} not found: {path}")
    size = path.stat().st_size
    if size > MAX_BYTES:
        raise ConfigError(TOO_BIG.format(where=path, size=size, limit=MAX_BYTES))
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(NOT_TEXT.format(where=path, byte=e.start)) from None
    return load_yaml(text, path)


__all__ = ["MAX_BYTES", "MAX_DEPTH", "MAX_VALUES", "load_yaml", "read_yaml_file"]
