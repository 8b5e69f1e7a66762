"""Precision: CPU detection, what 'auto' picks, autocast of the forward pass only, bf16 training and predict."""

from __future__ import annotations

import pytest
import torch

from posemodels.precision import autocast_forward, cpu_bf16_matmul, cpu_flags, resolve_precision
from posemodels.train import TrainConfig, load_checkpoint, train


def test_cpu_flags_and_bf16_detection(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU\nflags\t\t: fpu sse avx512f amx_tile amx_bf16\n\n"
                    "processor\t: 1\nflags\t\t: fpu\n")
    assert cpu_flags(info) == {"fpu", "sse", "avx512f", "amx_tile", "amx_bf16"}  # the first processor's
    assert cpu_flags(tmp_path / "missing") == set()
    assert cpu_bf16_matmul(set()) is False and cpu_bf16_matmul({"avx2", "fma"}) is False


def test_resolve_precision_choices_and_errors():
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    assert resolve_precision("auto", "cpu") == ("bf16" if cpu_bf16_matmul() else "fp32")
    with pytest.raises(ValueError, match=r"precision='fp64': allowed \['auto', 'fp32', 'bf16', 'fp16'\]"):
        resolve_precision("fp64", "cpu")
    with pytest.raises(ValueError, match="precision='fp16' is for CUDA devices; on the CPU use 'bf16'"):
        resolve_precision("fp16", "cpu")
    with pytest.raises(ValueError, match=r"precision='half': allowed"):
        TrainConfig(precision="half")


class _Net(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(16, 8)

    def forward(self, x):
        y = self.lin(x)
        return {"y": y, "dtype_inside": str(y.dtype), "n": 3}


def test_autocast_forward_runs_linear_layers_in_bf16_and_returns_fp32():
    torch.manual_seed(0)
    net, x = _Net(), torch.randn(4, 16)
    ref = net(x)["y"]
    keys = list(net.state_dict())
    autocast_forward(net, "bf16", "cpu")
    out = net(x)
    assert out["dtype_inside"] == "torch.bfloat16" and out["y"].dtype == torch.float32 and out["n"] == 3
    assert torch.allclose(out["y"], ref, rtol=0.05, atol=0.02) and not torch.equal(out["y"], ref)
    assert list(net.state_dict()) == keys  # the checkpoint format is unchanged
    autocast_forward(net, "fp32", "cpu")  # undo
    assert torch.equal(net(x)["y"], ref) and net(x)["dtype_inside"] == "torch.float32"
    with pytest.raises(ValueError, match="resolve it first"):
        autocast_forward(net, "auto", "cpu")


def test_bf16_training_records_its_precision_and_keeps_losses_finite(smoke_root, tmp_path):
    res = train("g2l", smoke_root, tmp_path / "run", model_config={"width": "small"}, progress=False,
                train_config=TrainConfig(epochs=2, batch_size=8, lr=3e-3, threads=1,
                                                             precision="bf16"))
    ck = load_checkpoint(res.run_dir / "last.pt")
    assert ck["precision"] == "bf16" and ck["train_config"]["precision"] == "bf16"
    assert all(torch.isfinite(torch.tensor(h["loss"])) for h in res.history)
    assert all(v.dtype == torch.float32 for v in ck["model"].values() if v.is_floating_point())  # fp32 master weights
