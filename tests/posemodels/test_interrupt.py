"""Ctrl-C in ``s2r train`` (with data-loader worker processes) and ``s2r predict``: exit 130, one 'interrupted'
line with how to go on, no traceback from any process, and what is on disk lets the next run complete."""

from __future__ import annotations

import multiprocessing
import multiprocessing.util
import os
import signal
import sys
from pathlib import Path

import pytest
import torch

from posemodels import commands
from posemodels.commands import main as s2r
from tests.cli_interrupt import assert_clean_interrupt, interrupt, marker_prelude
from tests.posemodels.test_checkpoint_errors import OPTS, small_run  # noqa: F401  (module fixture)


@pytest.mark.slow
def test_ctrl_c_in_train_with_loader_workers_then_resume(smoke_root, tmp_path):
    run = tmp_path / "run"
    args = ["train", "g2l", "--data", str(smoke_root), "--out", str(run), "--epochs", "200", "--workers", "2", *OPTS]
    r = interrupt(args, lambda: (run / "log.jsonl").is_file(), tmp_path)
    assert_clean_interrupt(r, "train", "resume with: s2r train g2l")
    done = int(torch.load(run / "last.pt", weights_only=True)["epoch"])
    assert 1 <= done < 200
    resume = [a if a != "200" else str(done + 1) for a in args] + ["--resume"]
    assert s2r(resume) == 0
    assert int(torch.load(run / "last.pt", weights_only=True)["epoch"]) == done + 1


@pytest.mark.slow
def test_ctrl_c_in_predict_writes_nothing(small_run, smoke_root, tmp_path):  # noqa: F811
    marker, out = tmp_path / "predicted", tmp_path / "r.csv"
    args = ["predict", str(small_run), "--data", str(smoke_root), "--split", "train", "--out", str(out)]
    r = interrupt(args, marker.exists, tmp_path,
                  prelude=marker_prelude("posemodels.predict", "write_results", marker))  # after the predictions
    assert_clean_interrupt(r, "predict", "nothing was written half-way; run again: s2r predict")
    assert not out.exists()


class _Token:
    """What the after-fork handler below is registered on: while it lives, every fork runs the handler."""


def _sigint_self(_token: _Token) -> None:
    """An after-fork handler: sends the new child SIGINT in its start-up."""
    os.kill(os.getpid(), signal.SIGINT)


def _child(path: str, interrupt_in_target: bool) -> None:
    if interrupt_in_target:
        os.kill(os.getpid(), signal.SIGINT)  # raises KeyboardInterrupt here, in the target, as before
    Path(path).write_text("ran")


def test_ctrl_c_reaching_a_forked_worker_in_its_start_up_is_left_to_the_parent(tmp_path, capfd):
    """A data-loader worker forked just as Ctrl-C reaches the process group used to raise the dispatcher's
    KeyboardInterrupt inside multiprocessing's fork handlers, which printed 'Process Process-N: Traceback'
    (the flake of test_ctrl_c_in_train_with_loader_workers_then_resume); the start-up now lets it pass, and a
    child's own target still gets it."""
    ctx = multiprocessing.get_context("fork")
    token = _Token()
    multiprocessing.util.register_after_fork(token, _sigint_self)  # held weakly: gone with the token
    try:
        with commands._Sigint():
            p = ctx.Process(target=_child, args=(str(tmp_path / "a"), False))
            p.start()
            p.join(20)
            q = ctx.Process(target=_child, args=(str(tmp_path / "b"), True))
            q.start()
            q.join(20)
    finally:
        del token  # later forks of this test process (data-loader workers) must not get the SIGINT
    assert not any(f is _sigint_self for _, _, f in multiprocessing.util._afterfork_registry)
    err = capfd.readouterr().err
    assert p.exitcode == 0 and (tmp_path / "a").read_text() == "ran", err
    assert q.exitcode == 1 and not (tmp_path / "b").exists() and "KeyboardInterrupt" in err
    assert err.count("Traceback") == 1  # the target's, not a start-up's


class _Disposition(torch.utils.data.Dataset):
    """Each item: whether SIGINT is ignored in the process that loads it."""

    def __len__(self) -> int:
        return 2

    def __getitem__(self, i: int) -> bool:
        from posemodels.train_data import worker_excepthook

        return signal.getsignal(signal.SIGINT) is signal.SIG_IGN and sys.excepthook is worker_excepthook


def test_data_loader_workers_leave_ctrl_c_to_the_main_process():
    from posemodels.train_data import loader_worker_init

    before = signal.getsignal(signal.SIGINT)
    loader = torch.utils.data.DataLoader(_Disposition(), batch_size=None, num_workers=2,
                                         worker_init_fn=loader_worker_init)
    assert list(loader) == [True, True]  # in each worker
    assert signal.getsignal(signal.SIGINT) is before  # not in this process
    plain = torch.utils.data.DataLoader(_Disposition(), batch_size=None, num_workers=2)
    assert list(plain) == [False, False]


def test_a_worker_keeps_quiet_about_a_dropped_connection_only(capsys):
    from posemodels.train_data import worker_excepthook

    for e in (ConnectionResetError(104, "Connection reset by peer"), BrokenPipeError(32, "Broken pipe"),
              EOFError()):  # the main process connected to the fd-sharing thread, then was stopped before asking
        worker_excepthook(type(e), e, None)
    assert capsys.readouterr().err == ""
    worker_excepthook(ValueError, ValueError("a real error"), None)
    assert "ValueError: a real error" in capsys.readouterr().err


@pytest.mark.parametrize("quiet", [True, False])
def test_the_fd_sharing_thread_closed_on_before_a_request_reports_through_the_hook(quiet, capfd, monkeypatch):
    """The race behind a traceback after Ctrl-C in training with loader workers: the main process connects to a
    worker's fd-sharing thread and is stopped before it sends its request; the thread reports the EOFError
    through ``sys.excepthook``, which the worker's hook keeps quiet (and Python's own would print)."""
    from multiprocessing import connection, process, resource_sharer

    from posemodels.train_data import worker_excepthook

    if quiet:
        monkeypatch.setattr(sys, "excepthook", worker_excepthook)
    r, w = os.pipe()
    try:
        shared = resource_sharer.DupFd(r)  # starts this process's sharing thread
        address, _key = shared._id
        client = connection.Client(address, authkey=process.current_process().authkey)
        client.close()  # connected, never asked
        os.close(shared.detach())  # a real request after it: the thread has dealt with the closed one
    finally:
        resource_sharer._resource_sharer.stop()
        os.close(r), os.close(w)
    err = capfd.readouterr().err
    assert (err == "") if quiet else ("EOFError" in err), err
