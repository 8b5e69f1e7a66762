"""A learning rate that makes training diverge (``s2r train --lr 1e6``, issue 27): one line naming the epoch and
the learning rate, a UserError (exit 2), and the checkpoints of the last finite epoch left as they were."""

from __future__ import annotations

import pytest
import torch

from posemodels.loop import Loop, run_epochs
from synth.errors import UserError


def _loop(tmp_path, lr: float) -> Loop:
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    opt = torch.optim.SGD(model.parameters(), lr=lr)
    x = torch.randn(64, 3) * 10
    y = x.sum(1, keepdim=True)

    def forward(batch):
        loss = ((model(batch[0]) - batch[1]) ** 2).mean()
        return loss, {}, 1.0

    def validate(epoch):
        with torch.no_grad():
            return {"score": -float(((model(x) - y) ** 2).mean())}

    return Loop(model=model, optimizer=opt, scheduler=torch.optim.lr_scheduler.LambdaLR(opt, lambda e: 1.0),
                out=tmp_path, epochs=3, batches=lambda e: [(x[i:i + 8], y[i:i + 8]) for i in range(0, 64, 8)],
                forward=forward, validate=validate, best_key="score",
                checkpoint=lambda e: {"format": "toy", "model": model.state_dict()},
                describe=lambda rec: f"epoch {rec['epoch']}", progress=False)


def test_a_diverging_lr_is_a_user_error_naming_epoch_and_lr(tmp_path):
    loop = _loop(tmp_path, lr=1e6)
    with pytest.raises(UserError, match=r"^loss non-finite at epoch 1 \(lr 1e\+06\): the training diverged; try a "
                                        r"smaller --lr \(nothing of this epoch was saved; no checkpoint written\)"):
        run_epochs(loop, 0, 3, [], -1.0)
    assert not (tmp_path / "last.pt").exists() and not (tmp_path / "best.pt").exists()


def test_divergence_after_a_good_epoch_leaves_last_pt_at_that_epoch(tmp_path):
    loop = _loop(tmp_path, lr=1e-4)
    history: list[dict] = []
    best = run_epochs(loop, 0, 1, history, -1.0)
    saved = torch.load(tmp_path / "last.pt", weights_only=True)
    for group in loop.optimizer.param_groups:
        group["lr"] = 1e6
    with pytest.raises(UserError, match=r"non-finite at epoch 2 \(lr 1e\+06\).*last\.pt keeps epoch 1"):
        run_epochs(loop, 1, 3, history, best)
    after = torch.load(tmp_path / "last.pt", weights_only=True)
    assert after["epoch"] == 1 == saved["epoch"]
    assert all(torch.isfinite(v).all() for v in after["model"].values())
    assert len(history) == 1


def test_weights_that_overflow_in_the_last_step_are_not_saved(tmp_path):
    loop = _loop(tmp_path, lr=1e-4)
    step = loop.optimizer.step

    def poisoned_step(*a, **kw):  # the epoch's last step leaves an inf weight, the loss of every batch was finite
        out = step(*a, **kw)
        with torch.no_grad():
            loop.model.weight[0, 0] = float("inf")
        return out

    loop.optimizer.step = poisoned_step
    loop.batches = lambda e: [(torch.ones(2, 3), torch.ones(2, 1))]
    with pytest.raises(UserError, match=r"^weights non-finite at epoch 1 \(lr 0\.0001\)"):
        run_epochs(loop, 0, 1, [], -1.0)
    assert not (tmp_path / "last.pt").exists()


def test_a_kabsch_svd_on_diverged_outputs_is_named_as_divergence(tmp_path):
    # s2r train g2l --lr 1e6: the weights stayed finite, the bf16 validation outputs did not, and Kabsch's SVD raised
    loop = _loop(tmp_path, lr=1e-4)
    loop.scheduler = torch.optim.lr_scheduler.StepLR(loop.optimizer, step_size=1, gamma=0.5)

    def validate(epoch):
        torch.linalg.svd(torch.full((3, 3), float("nan")))
        return {}

    loop.validate = validate
    with pytest.raises(UserError, match=r"^validation outputs non-finite at epoch 1 \(lr 0\.0001\)"):
        run_epochs(loop, 0, 1, [], -1.0)  # the lr of the epoch, not the scheduler's next one
    assert not (tmp_path / "last.pt").exists()


def test_a_non_finite_validation_loss_is_divergence(tmp_path):
    loop = _loop(tmp_path, lr=1e-4)
    loop.validate = lambda epoch: {"score": 0.0, "val_loss": float("nan")}
    with pytest.raises(UserError, match=r"^validation loss non-finite at epoch 1"):
        run_epochs(loop, 0, 1, [], -1.0)
    assert not (tmp_path / "last.pt").exists()


def test_other_linalg_errors_are_not_taken_for_divergence(tmp_path):
    loop = _loop(tmp_path, lr=1e-4)

    def validate(epoch):
        torch.linalg.inv(torch.zeros(3, 3))  # singular, finite: a bug, not the user's learning rate
        return {}

    loop.validate = validate
    with pytest.raises(torch.linalg.LinAlgError):
        run_epochs(loop, 0, 1, [], -1.0)
