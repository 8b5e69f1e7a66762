"""A bad checkpoint (random bytes, empty, truncated, a pickle payload, NaN weights, another width) is one line
naming the file and the cause, for every command that loads one (predict, --init-from, --resume, zoo, detector)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch

from posemodels.commands import main as s2r
from posemodels.detector import Detector
from posemodels.train import load_checkpoint
from synth.errors import UserError

OPTS = ["--threads", "1", "--quiet", "--batch-size", "4", "--set", "width=small", "--data-set", "num_points=128"]


@pytest.fixture(scope="module")
def small_run(smoke_root, tmp_path_factory) -> Path:
    """A 1-epoch g2l run of width 'small' on the smoke scenes."""
    run = tmp_path_factory.mktemp("ck") / "run"
    assert s2r(["train", "g2l", "--data", str(smoke_root), "--out", str(run), "--epochs", "1", *OPTS]) == 0
    return run


class _RunsCode:
    """Unpickling it would call ``os.system``."""

    def __reduce__(self):
        return (os.system, ("touch /tmp/s2r-pwned",))


def _bad_checkpoint(run: Path, kind: str, dst: Path) -> Path:
    """A copy of ``run`` whose best.pt and last.pt are a checkpoint of ``kind``."""
    shutil.copytree(run, dst)
    good = (run / "best.pt").read_bytes()
    if kind == "random":
        data = os.urandom(4096)
    elif kind == "empty":
        data = b""
    elif kind == "truncated":
        data = good[: len(good) // 2]
    elif kind == "pickle":
        torch.save({"format": "x", "model": _RunsCode()}, dst / "best.pt")
        data = (dst / "best.pt").read_bytes()
    elif kind == "nan":
        ck = torch.load(run / "best.pt", weights_only=True)
        name = next(k for k, v in ck["model"].items() if v.is_floating_point() and v.numel() > 1)
        ck["model"][name][0] = float("nan")
        torch.save(ck, dst / "best.pt")
        data = (dst / "best.pt").read_bytes()
    else:
        raise AssertionError(kind)
    for n in ("best.pt", "last.pt"):
        (dst / n).write_bytes(data)
    return dst


CAUSES = {"random": "not a checkpoint", "empty": "empty", "truncated": "truncated",
          "pickle": "refused", "nan": "non-finite weights in layer "}


def _one_line(err: str, path: Path, cause: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(path) in lines[0] and cause in lines[0], lines[0]


@pytest.mark.parametrize("kind", sorted(CAUSES))
def test_predict_from_a_bad_checkpoint_is_one_line(small_run, smoke_root, tmp_path, capsys, kind):
    run = _bad_checkpoint(small_run, kind, tmp_path / "bad")
    capsys.readouterr()
    rc = s2r(["predict", str(run), "--data", str(smoke_root), "--split", "train", "--out", str(tmp_path / "r.csv")])
    _one_line(capsys.readouterr().err, run / "best.pt", CAUSES[kind])
    assert rc == 2 and not (tmp_path / "r.csv").exists() and not Path("/tmp/s2r-pwned").exists()


@pytest.mark.parametrize("kind", ["truncated", "nan"])
def test_resume_and_init_from_a_bad_checkpoint_are_one_line(small_run, smoke_root, tmp_path, capsys, kind):
    run = _bad_checkpoint(small_run, kind, tmp_path / "bad")
    capsys.readouterr()
    assert s2r(["train", "g2l", "--data", str(smoke_root), "--out", str(run), "--epochs", "2", "--resume",
                *OPTS]) == 2
    _one_line(capsys.readouterr().err, run / "last.pt", CAUSES[kind])
    assert s2r(["train", "g2l", "--data", str(smoke_root), "--out", str(tmp_path / "new"), "--epochs", "1",
                "--init-from", str(run), *OPTS]) == 2
    _one_line(capsys.readouterr().err, run / "best.pt", CAUSES[kind])


def test_init_from_a_checkpoint_of_another_width_names_both(small_run, smoke_root, tmp_path, capsys):
    capsys.readouterr()
    args = ["train", "g2l", "--data", str(smoke_root), "--out", str(tmp_path / "new"), "--epochs", "1",
            "--init-from", str(small_run), *OPTS, "--set", "width=thesis"]
    assert s2r(args) == 2
    _one_line(capsys.readouterr().err, small_run / "best.pt", "width 'small' checkpoint but the run asks for 'thesis'")


def test_a_checkpoint_whose_weights_do_not_fit_its_own_config_is_one_line(small_run, tmp_path):
    ck = torch.load(small_run / "best.pt", weights_only=True)
    name = next(k for k, v in ck["model"].items() if v.ndim == 2)
    ck["model"][name] = ck["model"][name][:, :1].clone()
    torch.save(ck, tmp_path / "cut.pt")
    from posemodels.train import load_model

    with pytest.raises(UserError, match=f"{tmp_path / 'cut.pt'}: .*{name}.*shape"):
        load_model(tmp_path / "cut.pt")


@pytest.mark.parametrize("kind", ["random", "empty", "truncated", "pickle"])
def test_detector_and_library_loaders_share_the_messages(small_run, tmp_path, kind):
    run = _bad_checkpoint(small_run, kind, tmp_path / "bad")
    with pytest.raises(UserError, match=CAUSES[kind]):
        Detector.read_checkpoint(run / "best.pt")
    with pytest.raises(UserError, match=CAUSES[kind]):
        load_checkpoint(run / "best.pt")
