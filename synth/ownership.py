"""What this project wrote, proven before anything is replaced or removed: the one owner of that rule.

No command removes, empties or replaces a file or folder it cannot prove it wrote (a user's README in
``models/``, their scans, the meshes ``assets.path`` points at, a folder of theirs under a scene's name):

- temporaries of killed runs are removed only by the exact names their writers give them
  (:func:`remove_temporaries`, with each writer's pattern);
- a folder is replaced only when every entry in it is one its writer proves its own (:func:`check_only_ours`);
  anything else is refused with a :class:`~synth.errors.UserError`, and stays as it was;
- a folder is written under a temporary name and renamed into place (:func:`staged_folder`), so a killed run
  leaves a temporary (which :func:`remove_temporaries` knows by name), never a half-written folder.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from synth.errors import UserError

NOT_OURS = "{folder} holds files that sim2real-pose did not write ({names}); refusing to replace it; {hint}"
NOT_A_FOLDER = "{folder} is {kind}, not a folder sim2real-pose wrote; refusing to replace it; {hint}"


def check_only_ours(folder: str | os.PathLike, ours: Callable[[Path], bool], hint: str) -> None:
    """UserError unless every entry of ``folder`` is one that ``ours`` proves this project wrote.

    The guard before anything replaces or empties a folder. An empty folder passes; a symlink, or a file
    where the folder should be, is refused.

    Args:
        folder: the folder about to be replaced.
        ours: entry -> True when it is provably one this project wrote (by name and content).
        hint: what the user can do, ending the message (``"move them away, or use another --out"``).
    """
    folder = Path(folder)
    if folder.is_symlink() or not folder.is_dir():
        kind = "a symlink" if folder.is_symlink() else "a file"
        raise UserError(NOT_A_FOLDER.format(folder=folder, kind=kind, hint=hint))
    foreign = sorted(p.name for p in folder.iterdir() if not ours(p))
    if foreign:
        names = ", ".join(foreign[:5]) + (f", ... ({len(foreign)} in all)" if len(foreign) > 5 else "")
        raise UserError(NOT_OURS.format(folder=folder, names=names, hint=hint))


def remove_temporaries(folder: str | os.PathLike, pattern: re.Pattern[str], *, folders: bool,
                       keep: Callable[[Path], bool] | None = None) -> list[Path]:
    """Remove the entries of ``folder`` whose whole name matches ``pattern`` (a writer's temporaries) -> them.

    Args:
        folder: where the writer puts its temporaries (nothing happens when it does not exist).
        pattern: the exact names the writer gives them (``re.fullmatch``); nothing else is touched.
        folders: the temporaries are folders (removed with their contents) or else plain files. An entry of
            the other kind, or a symlink, is not the writer's and stays.
        keep: entry -> True to leave it (e.g. the temporary of a process still alive).
    """
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for p in sorted(folder.iterdir()):
        kind_ok = p.is_dir() if folders else p.is_file()
        if not pattern.fullmatch(p.name) or p.is_symlink() or not kind_ok:
            continue
        if keep is not None and keep(p):
            continue
        if folders:
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed


@contextlib.contextmanager
def staged_folder(tmp: str | os.PathLike, final: str | os.PathLike,
                  move: Callable[[Path, Path], None] = os.replace) -> Iterator[Path]:
    """Fill the temporary folder ``tmp`` (the caller names and creates it), then ``move(tmp, final)`` it into place.

    The one "temporary folder, then rename" step of the project's writers (scenes, ``models/``, sample caches).
    On any error, in the block or in ``move``, ``tmp`` is removed and the error goes on: nothing is left
    half-written under ``final``.

    Args:
        tmp: the temporary folder, beside ``final`` (same file system, so the rename is atomic).
        final: where the finished folder goes.
        move: renames ``tmp`` to ``final`` (default :func:`os.replace`, which replaces only an empty folder);
            a writer passes its own to check or swap an existing ``final``.
    """
    tmp, final = Path(tmp), Path(final)
    try:
        yield tmp
        move(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


__all__ = ["NOT_A_FOLDER", "NOT_OURS", "check_only_ours", "remove_temporaries", "staged_folder"]
