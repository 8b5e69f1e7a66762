"""What a user can fix, told apart from what is a bug: the one owner of the project's error types.

Every input check in the project (configs, command-line values, datasets, meshes, checkpoints, results files)
raises :class:`UserError`, or :class:`ConfigError` for a scene config, with one line that names what is wrong
and what is allowed. The ``s2r`` dispatcher (``posemodels.commands``) prints such an error as
``s2r CMD: error: ...`` and exits 2. Anything else that escapes a command is a bug of ours: the dispatcher says
so in one line, writes the traceback to a file it names (or prints it under ``--debug``) and exits 1.

Both subclass :class:`ValueError`, so library callers that catch ``ValueError`` keep working.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input that the user can correct: the message names the input, the value and what is allowed."""


class ConfigError(UserError):
    """A scene config (YAML file, preset or ``--set`` override) that cannot be used as given."""
