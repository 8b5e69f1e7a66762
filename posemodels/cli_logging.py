"""How the ``s2r`` commands of posemodels show what the library logs: the library logs through
``logging.getLogger(__name__)`` and says nothing unless configured; a command configures the loggers it speaks
through while it runs (:func:`info_to_stdout`: INFO lines on stdout, as the commands printed them) and shows
warnings as ``s2r COMMAND: warning: ...`` on stderr (:func:`warnings_to_stderr`).
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator


class _StderrWarnings(logging.Handler):
    """Warnings of the ``posemodels`` loggers as ``s2r COMMAND: warning: ...`` on the current ``sys.stderr``."""

    def __init__(self, command: str) -> None:
        super().__init__(logging.WARNING)
        self.command = command

    def emit(self, record: logging.LogRecord) -> None:
        print(f"s2r {self.command}: warning: {record.getMessage()}", file=sys.stderr)


class _StdoutInfo(logging.Handler):
    """INFO messages of a ``posemodels`` logger printed on the current ``sys.stdout``, as they are."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno < logging.WARNING:  # warnings: warnings_to_stderr
            print(record.getMessage(), flush=True)


@contextlib.contextmanager
def info_to_stdout(*names: str) -> Iterator[None]:
    """While the block runs, print what loggers ``names`` log at INFO on stdout, one line each, as the commands
    printed them before they logged (``posemodels.train``'s run header, ``posemodels.loop``'s epoch lines,
    ``posemodels.sample_cache``'s built/used lines); afterwards the loggers are as they were (silent)."""
    loggers = [logging.getLogger(n) for n in names]
    saved = [(lg, lg.level, _StdoutInfo()) for lg in loggers]
    for lg, _, h in saved:
        lg.addHandler(h)
        lg.setLevel(logging.INFO)
    try:
        yield
    finally:
        for lg, level, h in saved:
            lg.removeHandler(h)
            lg.setLevel(level)


def warnings_to_stderr(command: str) -> None:
    """Show what the ``posemodels`` library logs as warnings (e.g. :mod:`posemodels.meshes`) on stderr, one line
    each; idempotent (one handler, the latest command's name)."""
    logger = logging.getLogger("posemodels")
    for h in [h for h in logger.handlers if isinstance(h, _StderrWarnings)]:
        logger.removeHandler(h)
    logger.addHandler(_StderrWarnings(command))
