"""The ``s2r`` command line: the dispatcher, at the top of the import graph.

Every package contributes its sub-commands through a ``register(subparsers)`` function, and this module
imports each provider (posemodels -> eval -> synth, nothing upward) when it builds the parser. The CLI, not the
library, reads environment variables: ``PYOPENGL_PLATFORM`` defaults to ``egl`` here, and configs'
``${BOP_PATH}`` expands from the environment.
"""

from __future__ import annotations

import _thread
import argparse
import importlib
import os
import shlex
import signal
import sys
import tempfile
import threading
import traceback
from importlib import metadata
from pathlib import Path

from synth.errors import UserError

# The providers, in the order their sub-commands are listed in ``s2r --help``. Imported by :func:`build_parser`
# (not at this module's import) so that a Ctrl-C during their second of imports is the dispatcher's to handle.
PROVIDERS = ("synth.cli", "synth.label_cli", "synth.validate", "synth.realism_cli", "eval.cli", "eval.gap_cli",
             "eval.show_cli", "posemodels.cli", "posemodels.workflow", "posemodels.demo",
             "synth.bop_params_cli")

# One example per sub-command, shown at the end of its --help.
EXAMPLES: dict[str, str] = {
    "generate": "s2r generate smoke --out out/smoke --split test\n"
                "  s2r generate scenes/lmo_like.yaml --out out/lmo --set num_scenes=4 --set camera.distance=[0.5,1.0]",
    "info": "s2r info out/smoke",
    "label": "s2r label $BOP_PATH/lmo --split test --out out/lmo_labels",
    "validate": "s2r validate out/smoke --strict",
    "evaluate": "s2r evaluate bop out/smoke results/g2l_smoke-test.csv --split test --out out/eval",
    "train": "s2r train g2l --data out/lmo --out runs/g2l --epochs 40",
    "predict": "s2r predict runs/g2l --data out/lmo --split test --out results/g2l_lmo-test.csv",
    "study": "s2r study intrinsics --config scenes/intrinsics.yaml --model runs/g2l --out out/intrinsics",
    "demo": "s2r demo --out out/demo",
    "fit-camera": "s2r fit-camera $BOP_PATH/lmo --split test",
    "calibrate-sensor": "s2r calibrate-sensor $BOP_PATH/lmo --split test --model kinect_v1 --out sensor.yaml",
    "gap": "s2r gap out/lmo_real $BOP_PATH/lmo --out out/gap",
    "fit-crowding": "s2r fit-crowding lmo_desk $BOP_PATH/lmo --out out/fit_crowding\n"
                    "  s2r fit-crowding lmo_desk $BOP_PATH/lmo --key objects.distractors --values [1,2] [2,4] \\\n"
                    "    --out out/fit_d",
    "show": "s2r show out/lmo_real --split train --out out/show\n"
            "  s2r show $BOP_PATH/lmo --results g2l=results/g2l_lmo-test.csv --worst 20 --out out/show_g2l",
    "zoo": "s2r zoo list\n  s2r predict zoo:NAME --data out/lmo --split test --out results/NAME_lmo-test.csv",
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps epilog line breaks and appends ``(default: X)`` to options whose help does not say it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" not in text
            and default not in (None, False, argparse.SUPPRESS)
            and default != []
            and action.option_strings
            and action.nargs != 0
        ):
            text += " (default: %(default)s)"
        return text


def _style(parser: argparse.ArgumentParser, name: str | None = None) -> None:
    """Give ``parser`` and every sub-command below it the shared formatter and, where known, an example."""
    parser.formatter_class = HelpFormatter
    if name in EXAMPLES and not parser.epilog:
        parser.epilog = "example:\n  " + EXAMPLES[name]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                _style(sub, sub_name if parser.prog == "s2r" else None)


def _version() -> str:
    try:
        return metadata.version("sim2real-pose")
    except metadata.PackageNotFoundError:  # running from a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="s2r", description="sim2real-pose: synthetic RGB-D scenes and 6D pose evaluation")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    p.add_argument("--debug", action="store_true",
                   help="print the full traceback of an unexpected error instead of writing it to a file")
    sub = p.add_subparsers(dest="command", required=True)
    for name in PROVIDERS:
        importlib.import_module(name).register(sub)
    _style(p)
    return p


# The one line a bug gets (tests match it); the traceback goes to the file it names.
BUG_LINE = "s2r {command}: this is a bug in sim2real-pose, not in your input: {error}"
BUG_FILE_LINE = "s2r {command}: the traceback is in {path} (run with --debug to print it); please report it"
INTERRUPTED_LINE = "s2r {command}: interrupted; {hint}"
EXIT_USER, EXIT_BUG, EXIT_INTERRUPTED = 2, 1, 130


def _resume_hint(command: str, argv: list[str]) -> str:
    """How to go on after Ctrl-C: what was written is already consistent, so the hint is a command."""
    again = "s2r " + shlex.join(argv)
    if command == "train":
        return f"resume with: {again}" + ("" if "--resume" in argv else " --resume")
    if command in ("generate", "label"):
        return f"resume with: {again} (finished scenes are kept, the rest is completed)"
    return f"nothing was written half-way; run again: {again}"


def _write_traceback(command: str, e: BaseException) -> Path:
    """The traceback of ``e`` in a new file under the temp folder (never in the user's data)."""
    fd, name = tempfile.mkstemp(prefix=f"s2r-{command}-bug-", suffix=".txt")
    with os.fdopen(fd, "w") as f:
        f.write(f"s2r {_version()}, python {sys.version.split()[0]}, argv: {shlex.join(sys.argv)}\n\n")
        f.write("".join(traceback.format_exception(e)))
    return Path(name)


class _Sigint:
    """The dispatcher's SIGINT handler while ``main`` runs (main thread only; the previous one is restored).

    Ctrl-C raises KeyboardInterrupt, as Python's own handler does, and is also noted in :attr:`received`: some
    libraries swallow KeyboardInterrupt (trimesh's optional imports catch BaseException) and then fail on what
    they left half-done, or go on, so the dispatcher looks at the note, not only at the exception. While
    :attr:`deferred` (the providers' imports) it is only noted, and acted on once the imports are done.
    A KeyboardInterrupt that lands where Python cannot raise it (a fork handler when a data-loader worker
    starts, a ``__del__``) would print "Exception ignored ... Traceback": the unraisable hook keeps those
    quiet and deliver the interrupt again a moment later, where it can be raised; so does the thread hook
    for helper threads that fail once the worker processes they serve are gone. A forked child inherits the
    handler: Ctrl-C that reaches it (the whole process group gets it) while multiprocessing is still starting
    it, before its target runs, is dropped there (raised, multiprocessing prints it as a traceback), since the
    parent gets the same signal and stops its workers.
    """

    def __init__(self) -> None:
        self.received = False
        self.deferred = False
        self._pid = os.getpid()
        self._previous = None
        self._previous_hook = None
        self._previous_thread_hook = None

    def __enter__(self) -> _Sigint:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
            self._previous_hook, sys.unraisablehook = sys.unraisablehook, self._unraisable
            self._previous_thread_hook, threading.excepthook = threading.excepthook, self._thread_exception
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            sys.unraisablehook = self._previous_hook
            threading.excepthook = self._previous_thread_hook

    def _thread_exception(self, args) -> None:
        """After Ctrl-C, a helper thread that fails because its peer process stopped (torch's file-descriptor
        sharing with data-loader workers: ConnectionResetError) is a consequence of the interrupt, not news."""
        if not (self.received and issubclass(args.exc_type, (OSError, EOFError, KeyboardInterrupt))):
            self._previous_thread_hook(args)

    def _unraisable(self, unraisable) -> None:
        if not self.received:
            self._previous_hook(unraisable)
            return
        if not issubclass(unraisable.exc_type, KeyboardInterrupt):
            return  # a finaliser of what the interrupt left half-built (a data-loader iterator's __del__): not news
        # swallowed where it landed: deliver it again shortly, out of the fork handler or finaliser
        timer = threading.Timer(0.05, _thread.interrupt_main)
        timer.daemon = True
        timer.start()

    def _handle(self, signum, frame) -> None:
        if os.getpid() != self._pid and _starting_child(frame):
            return  # a forked worker not yet running its target: the parent stops it
        self.received = True
        if not self.deferred:
            raise KeyboardInterrupt


_PROCESS_PY = os.path.join("multiprocessing", "process.py")


def _starting_child(frame) -> bool:
    """Whether ``frame`` runs inside multiprocessing's ``BaseProcess._bootstrap`` but not inside the ``run`` it
    calls (a child's start-up: its fork handlers, stdio and finaliser set-up; or its exit)."""
    callee = None
    while frame is not None:
        code = frame.f_code
        if code.co_name == "_bootstrap" and code.co_filename.endswith(_PROCESS_PY):
            return callee is None or callee.f_code.co_name != "run"
        callee, frame = frame, frame.f_back
    return False


def _interrupted(command: str, argv: list[str]) -> int:
    """Print the one line of a Ctrl-C (with how to go on) and return the exit code 130."""
    sub_argv = argv[argv.index(command):] if command in argv else argv
    print(INTERRUPTED_LINE.format(command=command, hint=_resume_hint(command, sub_argv)), file=sys.stderr)
    return EXIT_INTERRUPTED


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    argv = list(sys.argv[1:] if argv is None else argv)
    with _Sigint() as sigint:
        sigint.deferred = True
        parser = build_parser()
        sigint.deferred = False
        if sigint.received:  # Ctrl-C while the providers were imported: nothing has started
            return _interrupted(next((a for a in argv if not a.startswith("-")), ""), argv)
        args = parser.parse_args(argv)
        try:
            code = int(args.func(args) or 0)
        except KeyboardInterrupt:  # Ctrl-C: every command leaves consistent state behind; say how to go on
            return _interrupted(args.command, argv)
        except Exception as e:
            if sigint.received:  # a library swallowed the KeyboardInterrupt, then failed on what it left half-done
                return _interrupted(args.command, argv)
            return _report_error(args, e)
        if sigint.received:  # a library swallowed the KeyboardInterrupt and the command went on to its end
            return _interrupted(args.command, argv)
        return code


def _report_error(args: argparse.Namespace, e: Exception) -> int:
    """The line (and exit code) of an exception that escaped command ``args.command``."""
    if isinstance(e, UserError):  # input the user can fix: one clear line, no traceback
        print(f"s2r {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USER
    if isinstance(e, BrokenPipeError):  # the reader went away (s2r ... | head): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush does not fail again
        return 0
    if isinstance(e, OSError):  # the filesystem refused (read-only, full, a file where a folder goes): say where
        print(f"s2r {args.command}: error: {os_error_line(e)}", file=sys.stderr)
        return EXIT_USER
    # anything else is ours to fix: say so, keep the traceback
    print(BUG_LINE.format(command=args.command, error=f"{type(e).__name__}: {e}".splitlines()[0][:300]),
          file=sys.stderr)
    if args.debug:
        traceback.print_exception(e)
    else:
        print(BUG_FILE_LINE.format(command=args.command, path=_write_traceback(args.command, e)), file=sys.stderr)
    return EXIT_BUG


def os_error_line(e: OSError) -> str:
    """One line for a filesystem error: what failed and on which path (``ENOSPC`` etc. by name)."""
    import errno

    name = errno.errorcode.get(e.errno, "") if e.errno is not None else ""
    what = e.strerror or str(e)
    where = f"{e.filename}" + (f" -> {e.filename2}" if e.filename2 else "") if e.filename else "(path unknown)"
    return f"{where}: {what}" + (f" ({name})" if name else "")


if __name__ == "__main__":
    sys.exit(main())
