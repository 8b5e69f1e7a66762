"""Exclusive locks on what a command writes, so two processes never write one dataset split, one dataset's
shared files or one training run at once: the one owner of the project's locks.

A lock is ``fcntl.flock`` on a file inside the folder it guards (``D/.s2r-generate-train.lock``,
``RUN/.s2r-train.lock``). The kernel releases it when its holder dies, SIGKILL included, so a killed run
never blocks the next one. While held, the file names its holder (pid, host, command, start time), so a
refusal can say which process has it; it is removed on release. Worker processes forked by a holder close
their copy of the lock at once: the lock lives and dies with the process that took it.

Two kinds of use:

- a run that must be alone (:func:`exclusive` with ``wait=False``): a second one is refused with a
  :class:`~synth.errors.UserError` that names the other process;
- a short read-modify-write of shared files (``wait=True``): the second one waits for the first.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shlex
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from synth.errors import UserError

LOCK_HELD = "{what} is in use by another process ({holder}); {hint}"
WAITING = "waiting for {what}, in use by another process ({holder})"

_HELD: set[int] = set()  # file descriptors of the locks this process holds


@dataclass(frozen=True)
class Holder:
    """Who holds a lock, as its lock file says."""

    pid: int | None
    host: str
    command: str
    since: str

    def describe(self) -> str:
        if self.pid is None:
            return "pid unknown: its lock file names no holder"
        return f"pid {self.pid} on {self.host}, since {self.since}: {self.command}"


def _command_line() -> str:
    """This process's command line, for a refusal to name (``s2r generate smoke --out D``, ``python -c ...``)."""
    argv = list(sys.argv) or [""]
    first = ["python", argv[0]] if argv[0] in ("-c", "-m", "") else [Path(argv[0]).name]
    return shlex.join([*first, *argv[1:]])


def read_holder(path: str | os.PathLike) -> Holder:
    """The holder recorded in lock file ``path`` (pid None when it names none: just created, or unreadable)."""
    for attempt in range(20):  # a holder writes its name just after taking the lock
        try:
            rec = json.loads(Path(path).read_text(encoding="utf-8"))
            return Holder(int(rec["pid"]), str(rec.get("host", "?")), str(rec.get("command", "?")),
                          str(rec.get("since", "?")))
        except (OSError, ValueError, KeyError, TypeError):
            if attempt < 19:
                time.sleep(0.025)
    return Holder(None, "?", "?", "?")


def _same_file(fd: int, path: Path) -> bool:
    """``fd`` is still the file at ``path`` (a releasing holder unlinks it, then a new one may be created)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (own.st_dev, own.st_ino) == (st.st_dev, st.st_ino)


def _missing_ancestors(folder: Path) -> list[Path]:
    """The folders that creating ``folder`` would create, innermost first."""
    out = []
    while not folder.exists() and folder.parent != folder:
        out.append(folder)
        folder = folder.parent
    return out


NO_LOCKS = "{path}: cannot lock it ({error}): its filesystem does not support file locks (flock); use a local folder"


class _NoLocks(UserError):
    """The filesystem of a lock file does not support flock."""


def _flock(fd: int, flags: int, path: Path) -> None:
    """``fcntl.flock``; BlockingIOError when held; a filesystem without locks is a UserError naming ``path``."""
    try:
        fcntl.flock(fd, flags)
    except BlockingIOError:
        raise
    except OSError as e:
        if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            raise _NoLocks(NO_LOCKS.format(path=path, error=e.strerror or e)) from None
        raise


def _flock_within(fd: int, seconds: float, path: Path) -> bool:
    """Try to take the lock on ``fd`` for up to ``seconds`` -> taken."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            _flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB, path)
            return True
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)


def _acquire(path: Path, what: str, hint: str, wait: bool, log: Callable[[str], None] | None,
             quiet_s: float) -> int:
    said = False
    for _ in range(10_000):  # each retry follows a holder's release racing with this open (after a wait)
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except FileNotFoundError:  # the folder was removed by a holder releasing it
            continue
        try:
            try:
                _flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB, path)
            except BlockingIOError:
                if not wait:
                    raise UserError(LOCK_HELD.format(what=what, holder=read_holder(path).describe(),
                                                     hint=hint)) from None
                if not _flock_within(fd, quiet_s, path):  # a short wait (the holder's brief update) goes unsaid
                    if log is not None and not said:
                        log(WAITING.format(what=what, holder=read_holder(path).describe()))
                        said = True
                    _flock(fd, fcntl.LOCK_EX, path)
            if _same_file(fd, path):
                return fd
        except _NoLocks:
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(path)  # a file nobody can lock is nobody's lock
            raise
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
    raise OSError(f"could not take the lock {path}: it was replaced 10000 times while waiting")


@contextlib.contextmanager
def exclusive(path: str | os.PathLike, what: str, hint: str = "wait for it to finish", *, wait: bool = False,
              log: Callable[[str], None] | None = None, quiet_s: float = 2.0) -> Iterator[Path]:
    """Hold the lock file ``path`` for the ``with`` block.

    Args:
        path: the lock file, inside the folder it guards (created with its folders when missing; folders
            created here and still empty on release are removed again, so a refused run leaves nothing).
        what: what the lock guards, for messages (``"split 'train' of out/"``).
        hint: what the user can do when it is held (``"wait for it to finish, or use another --out"``).
        wait: wait for the holder to release it; False: refuse.
        log: told once, when the wait lasts longer than ``quiet_s`` seconds, whom this run waits for.

    Raises:
        UserError: ``wait=False`` and another process (or another ``with`` in this one) holds it; the message
            names the holder's pid, host, command and start time.
    """
    path = Path(path)
    created = _missing_ancestors(path.parent)
    try:
        fd = _acquire(path, what, hint, wait, log, quiet_s)
    except BaseException:
        _remove_empty(created)
        raise
    _HELD.add(fd)
    try:
        rec = {"pid": os.getpid(), "host": socket.gethostname(), "command": _command_line(),
               "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(rec) + "\n").encode("utf-8"), 0)
        yield path
    finally:
        if _same_file(fd, path):  # (not when someone deleted it meanwhile and another run made a new one)
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)  # while still held: a waiter finds the file gone and takes a new one
        _HELD.discard(fd)
        os.close(fd)
        _remove_empty(created)


def _remove_empty(folders: list[Path]) -> None:
    """Remove ``folders`` (innermost first) while they are empty; a folder something was written into stays."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            break


def _close_in_child() -> None:
    """A forked child closes its copies of the parent's locks (the parent's death must release them)."""
    for fd in list(_HELD):
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD.clear()


os.register_at_fork(after_in_child=_close_in_child)

__all__ = ["LOCK_HELD", "NO_LOCKS", "WAITING", "Holder", "exclusive", "read_holder"]
