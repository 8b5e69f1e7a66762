"""Files written safely and read strictly: atomic writes, permissions, confined output paths, JSON.

The one owner of "a killed run never leaves a half-written file" (:func:`atomic_write_bytes`: same-folder temporary
file, then rename), of "no dataset content makes a command write outside its root" (:func:`confined_path`), of
"refuse an output that cannot be written before the work" (:func:`check_writable_folder`,
:func:`check_writable_file`), and of JSON files as bop_toolkit writes them (:func:`write_json`) and as a user's
dataset may hold them (:func:`read_json`: every problem a one-line :class:`synth.errors.UserError`). The BOP
format (:mod:`synth.bop`) writes through these and re-exports them.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

from synth.errors import UserError


def current_umask() -> int:
    """The process's file-mode creation mask (read and restored at once: POSIX has no read-only call)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode(directory: bool = False) -> int:
    """Permission bits a plain ``open()`` / ``mkdir()`` would give now: 0o666 (0o777) less the umask."""
    return (0o777 if directory else 0o666) & ~current_umask()


@contextlib.contextmanager
def naming_os_errors(path: str | os.PathLike):
    """Re-raise an ``OSError`` that names no file with ``path`` as its file name.

    ``write()`` and ``close()`` errors (a full disk: ``ENOSPC``, a quota, an I/O error) carry no file name, and the
    CLI's one line (``posemodels.commands.os_error_line``) then read "(path unknown)". Every writer wraps its writes
    in this (or writes through :func:`atomic_write_bytes`, which does).
    """
    try:
        yield
    except OSError as e:
        if e.filename is None:
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (same-directory temporary file, then rename).

    The file gets the permissions a plain ``open()`` would give (0o666 less the umask), not
    ``mkstemp``'s private 0o600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, default_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        with naming_os_errors(path):  # write() errors (ENOSPC) name no file: name ours
            raise


def confined_path(root: str | os.PathLike, path: str | os.PathLike, what: str = "output") -> Path:
    """``path`` unchanged when it lies inside ``root`` once every symlink on the way is followed.

    The one guard of "no content of a dataset can make a command write outside the dataset or its ``--out``":
    every writer that composes a target from a dataset's folders (a symlinked ``labels/``, split or scene
    folder, ``models/``) passes the target through here before it writes or deletes. ``root`` itself may be a
    symlink (the user named it); links inside it may point anywhere inside it.

    Raises
    ------
    UserError
        ``path`` resolves outside ``root``: the message names the path, where it leads and the fix.
    """
    root_real = Path(root).resolve()
    target = Path(path).resolve()
    if target != root_real and root_real not in target.parents:
        link = next((q for q in (Path(path), *Path(path).parents) if q.is_symlink()), None)
        via = f" (through the symlink {link})" if link is not None else ""
        raise UserError(f"{what} {path} leads to {target}{via}, outside {root}; refusing to write there "
                        f"(replace the link by a folder, or write elsewhere with --out)")
    return Path(path)


def check_writable_folder(path: str | os.PathLike, what: str = "--out") -> None:
    """ValueError when ``path`` exists but is not a folder, or its nearest existing ancestor is not writable.

    Lets commands refuse an output they cannot create before doing any work (as root the permission
    bits do not stop writes, but a read-only filesystem still does).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{what} {p} is a file, not a folder")
    parent = next((q for q in p.parents if q.exists()), Path(".")) if not p.exists() else p
    if not parent.is_dir():
        raise UserError(f"{what} {p}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{what} {p}: {parent} is not writable (read-only filesystem or no permission)")


def check_writable_file(path: str | os.PathLike, what: str = "--out") -> None:
    """UserError when file ``path`` could not be written (:func:`atomic_write_bytes` creates its folders): it is a
    folder, an existing file that is not writable, or its nearest existing ancestor is a file or not writable.

    For commands that write one output file after their work (``s2r predict``, ``calibrate-sensor``): checked
    before the work, so a read-only ``--out`` is refused at once, not after minutes of computing.
    """
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{what} {p} is a folder, not a file")
    if p.exists() and not os.access(p, os.W_OK):
        raise UserError(f"{what} {p} is not writable (read-only file or filesystem, or no permission)")
    folder = next((q for q in p.parents if q.exists()), Path("."))
    if not folder.is_dir():
        raise UserError(f"{what} {p}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"{what} {p}: {folder} is not writable (read-only filesystem or no permission)")


def _fmt_json(obj: object) -> str:
    return json.dumps(obj, indent=1, sort_keys=False) + "\n"


def write_json(path: str | os.PathLike, obj: object) -> None:
    """Write a JSON file atomically, with the indentation bop_toolkit uses (stable bytes)."""
    atomic_write_bytes(path, _fmt_json(obj).encode("utf-8"))


def _no_duplicate_keys(path: Path):
    """A ``json`` object hook that refuses a key given twice in one object (Python keeps the last silently)."""

    def hook(pairs: list[tuple[str, object]]) -> dict:
        out: dict = {}
        for k, v in pairs:
            if k in out:
                raise UserError(f"{path}: key {k!r} appears twice in one JSON object")
            out[k] = v
        return out

    return hook


def read_json(path: str | os.PathLike, what: str = "BOP file") -> object:
    """The parsed content of a JSON file a user's dataset holds; every problem is a :class:`UserError`.

    A missing file, a folder, bytes that are not UTF-8, malformed JSON and a key given twice in one object
    are each one line naming ``what`` and ``path``.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"missing {what}: {path}" + (" (a folder)" if path.is_dir() else ""))
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise UserError(f"{path}: {what} is not text (byte {e.start} is not UTF-8)") from None
    try:
        return json.loads(text, object_pairs_hook=_no_duplicate_keys(path))
    except json.JSONDecodeError as e:
        raise UserError(f"{path}: {what} is not valid JSON ({e})") from None
    except RecursionError:
        raise UserError(f"{path}: {what} is nested too deeply to read") from None
