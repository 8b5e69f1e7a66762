"""Multi-process data-parallel training: 2 processes under torchrun (gloo on CPU) on the smoke set.

One torchrun launch runs a probe in each process: ``python -m posemodels.cli train g2l --distributed``
(through runpy, exactly what ``torchrun -m posemodels.cli`` runs), then, through the library, the
same run interrupted after epoch 1 and resumed. Checked: the run completes with finite losses, only
rank 0 writes, the checkpoint loads, both ranks end with identical weights (parameters and BatchNorm
buffers), and the interrupted + resumed 2-process run equals the uninterrupted one bit for bit.

Not checked: equality with a single-process run of the same global batch; G2L's BatchNorm normalises
over each rank's share of the batch (SyncBatchNorm needs a GPU), so the two are close, not equal.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as tdist

from posemodels.train import DistConfig, FrameGroupedBatches, ShardedBatches, load_checkpoint, load_model

REPO = Path(__file__).resolve().parents[2]
EPOCHS, BATCH, POINTS = 3, 4, 64

PROBE = """
import os, runpy, sys
from pathlib import Path
import torch
import torch.distributed as tdist
import posemodels.train as T
from posemodels.base import build_model

data, work, epochs, batch, points = Path(sys.argv[1]), Path(sys.argv[2]), *map(int, sys.argv[3:6])
dist = T.DistConfig.from_env(os.environ)
tdist.init_process_group("gloo")  # torchrun's env; train() uses this group and leaves it open
opts = ["--epochs", str(epochs), "--batch-size", str(batch), "--lr", "3e-3", "--threads", "1", "--deterministic",
        "--quiet", "--set", "width=small", "--data-set", f"num_points={points}",
        "--precision", "fp32"]  # as the library run below (the CLI's default, auto, is bf16 on AMX CPUs)

models, _train = [], T.train
def recording_train(*a, **k):
    res = _train(*a, **k)
    models.append(res.model)
    return res
T.train = recording_train
sys.argv = ["posemodels.cli", "train", "g2l", "--data", str(data), "--out", str(work / "cli"), *opts, "--distributed"]
try:
    runpy.run_module("posemodels.cli", run_name="__main__", alter_sys=True)
except SystemExit as e:
    assert e.code == 0, f"s2r train exited with {e.code}"
T.train = _train
torch.save(models[0].state_dict(), work / f"cli_rank{dist.rank}.pt")

# the same run through the library, interrupted after epoch 1, then resumed
dc = build_model("g2l", {"num_classes": 1, "width": "small"}).default_data_config().replace(num_points=points)
tc = T.TrainConfig(epochs=epochs, batch_size=batch, lr=3e-3, threads=1, deterministic=True)
kw = dict(model_config={"width": "small"}, data_config=dc, train_config=tc, progress=False, dist=dist)
T.train("g2l", data, work / "part", stop_after_epoch=1, **kw)
res = T.train("g2l", data, work / "part", resume=True, **kw)
torch.save(res.model.state_dict(), work / f"resumed_rank{dist.rank}.pt")
tdist.barrier()
tdist.destroy_process_group()
"""


def _equal(a: dict, b: dict) -> list[str]:
    assert a.keys() == b.keys()
    return [k for k in a if not torch.equal(a[k], b[k])]


def test_sharded_batches_partition_every_global_batch():
    refs = [type("R", (), {"scene_id": i // 3, "im_id": 0})() for i in range(14)]
    glob = list(FrameGroupedBatches(refs, 4, torch.Generator().manual_seed(5), drop_last=True))
    shards = [list(ShardedBatches(FrameGroupedBatches(refs, 4, torch.Generator().manual_seed(5), drop_last=True),
                                  r, 2)) for r in range(2)]
    assert len(shards[0]) == len(shards[1]) == len(glob) == 3  # every rank takes the same number of steps
    for g, s0, s1 in zip(glob, *shards, strict=True):
        assert sorted(s0 + s1) == sorted(g) and not set(s0) & set(s1) and len(s0) == len(s1) == 2
    with pytest.raises(ValueError, match="cannot be split over 3"):
        list(ShardedBatches([[1, 2]], 0, 3))


def test_dist_config_from_torchrun_environment():
    assert DistConfig.from_env({}) is None
    d = DistConfig.from_env({"WORLD_SIZE": "2", "RANK": "1", "LOCAL_RANK": "1", "MASTER_ADDR": "10.0.0.1",
                             "MASTER_PORT": "1234"})
    assert (d.rank, d.world_size, d.local_rank, d.master_addr, d.master_port) == (1, 2, 1, "10.0.0.1", 1234)
    with pytest.raises(ValueError, match="not a valid process"):
        DistConfig.from_env({"WORLD_SIZE": "2", "RANK": "2"})
    with pytest.raises(ValueError, match="bad torchrun environment"):
        DistConfig.from_env({"WORLD_SIZE": "two"})


def test_cli_distributed_without_torchrun_says_how_to_start_it(smoke_root, tmp_path, monkeypatch, capsys):
    from posemodels.commands import main

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert main(["train", "g2l", "--data", str(smoke_root), "--out", str(tmp_path / "r"), "--distributed"]) == 2
    assert "torchrun --nproc-per-node" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.skipif(not (tdist.is_available() and tdist.is_gloo_available()),
                    reason="torch.distributed with the gloo backend is not available in this torch build")
def test_two_process_gloo_training_under_torchrun(smoke_root, tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    # torchrun is `python -m torch.distributed.run`; --standalone: a free rendezvous port on localhost
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", str(probe),
           str(smoke_root), str(tmp_path), str(EPOCHS), str(BATCH), str(POINTS)]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=150)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"torchrun did not finish in 150 s:\n{out.decode(errors='replace')[-3000:]}")
    text = out.decode(errors="replace")
    assert proc.returncode == 0, text[-4000:]

    run = tmp_path / "cli"
    ck = load_checkpoint(run / "last.pt")
    assert ck["epoch"] == EPOCHS and ck["world_size"] == 2 and len(ck["rng_ranks"]) == 2
    assert (run / "best.pt").exists() and not list(run.glob(".*.tmp"))
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == list(range(1, EPOCHS + 1))  # rank 0 alone wrote the log
    assert all(math.isfinite(r["loss"]) and math.isfinite(r["val_seg"]) for r in log)
    assert text.count("done: ") == 1 and "2 processes, global batch 4" in text

    r0, r1 = (torch.load(tmp_path / f"cli_rank{r}.pt", weights_only=True) for r in range(2))
    assert not _equal(r0, r1), "the two ranks ended with different weights"
    assert any("running_mean" in k for k in r0)  # BatchNorm buffers are compared too
    assert not _equal(r0, ck["model"])
    model, _ = load_model(run)
    assert all(torch.isfinite(v).all() for v in model.state_dict().values() if v.is_floating_point())

    s0, s1 = (torch.load(tmp_path / f"resumed_rank{r}.pt", weights_only=True) for r in range(2))
    assert not _equal(s0, s1)
    assert not _equal(s0, r0), "interrupted + resumed 2-process run differs from the uninterrupted one"
