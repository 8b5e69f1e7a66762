"""Training loop: overfitting a tiny set, checkpoints (weights_only), reload = same predictions, resume, CLI."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from eval.results import read_bop_results
from posemodels.data import DataConfig, PosePointDataset
from posemodels.train import TrainConfig, load_checkpoint, load_model, train

SMALL = {"width": "small"}
DATA = DataConfig(num_points=64, box_source="jitter")


def _train(root, out, epochs: int, resume: bool = False, deterministic: bool = False, stop: int | None = None):
    return train(
        "g2l", root, out, model_config=SMALL, data_config=DATA, resume=resume, progress=False,
        stop_after_epoch=stop,
        train_config=TrainConfig(epochs=epochs, batch_size=8, lr=3e-3, threads=1, deterministic=deterministic),
    )


@pytest.fixture(scope="module")
def trained(smoke_root, tmp_path_factory):
    return _train(smoke_root, tmp_path_factory.mktemp("g2l_run") / "run", epochs=8)


def test_losses_decrease_when_overfitting_a_tiny_set(trained):
    h = trained.history
    assert len(h) == 8
    assert h[-1]["loss"] < 0.8 * h[0]["loss"]
    assert h[-1]["B_mm"] < h[0]["B_mm"] and h[-1]["seg"] < h[0]["seg"]
    assert all(0.0 <= r["add_s"] <= 1.0 for r in h)


def test_checkpoint_holds_config_seed_class_map_and_loads_weights_only(trained):
    ck = load_checkpoint(trained.run_dir / "last.pt")
    assert ck["model_name"] == "g2l" and ck["epoch"] == 8 and ck["seed"] == 0
    assert ck["model_config"]["width"] == "small" and ck["data_config"]["num_points"] == 64
    assert ck["class_map"] == sorted(ck["class_map"]) and ck["model_config"]["num_classes"] == len(ck["class_map"])
    assert (trained.run_dir / "best.pt").exists() and (trained.run_dir / "log.jsonl").read_text().count("\n") == 8
    assert not list(trained.run_dir.glob(".*.tmp"))


def test_trained_then_reloaded_model_predicts_identically(trained, smoke_root):
    model, ck = load_model(trained.run_dir / "last.pt")
    ds = PosePointDataset(smoke_root, "train", DataConfig.from_dict(ck["data_config"]).replace(box_source="gt"),
                          class_map=ck["class_map"])
    batch = torch.utils.data.default_collate([ds[i] for i in range(3)])
    a, b = trained.model.estimate(batch), model.estimate(batch)
    assert torch.equal(a["R"], b["R"]) and torch.equal(a["t"], b["t"])


def test_resume_gives_the_weights_of_an_uninterrupted_run(smoke_root, tmp_path):
    full = _train(smoke_root, tmp_path / "full", epochs=2, deterministic=True)
    _train(smoke_root, tmp_path / "part", epochs=2, deterministic=True, stop=1)  # interrupted after epoch 1
    resumed = _train(smoke_root, tmp_path / "part", epochs=2, resume=True, deterministic=True)
    torch.use_deterministic_algorithms(False)
    sa, sb = full.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_run_folder_errors(trained, smoke_root, tmp_path):
    with pytest.raises(ValueError, match="already holds a run"):
        _train(smoke_root, trained.run_dir, epochs=1)
    with pytest.raises(ValueError, match="no checkpoint"):
        _train(smoke_root, tmp_path / "empty", epochs=1, resume=True)
    with pytest.raises(ValueError, match="unknown pose model"):
        train("nope", smoke_root, tmp_path / "x")
    with pytest.raises(ValueError, match="no checkpoint"):
        load_checkpoint(tmp_path)


def test_cli_predict_writes_a_bop_results_csv(trained, smoke_root, tmp_path, capsys):
    from posemodels.commands import main

    out = tmp_path / "res.csv"
    assert main(["predict", str(trained.run_dir), "--data", str(smoke_root), "--split", "train", "--out", str(out),
                 "--refine", "1", "--threads", "1"]) == 0
    est = read_bop_results(out)
    assert len(est) > 0 and all(e.time > 0 for e in est)
    assert main(["predict", str(trained.run_dir), "--data", str(smoke_root), "--split", "nope", "--out",
                 str(out)]) == 2
    assert "split 'nope' not found" in capsys.readouterr().err
    plain, icp_out = tmp_path / "res_plain.csv", tmp_path / "res_icp.csv"
    for path, extra in ((plain, []), (icp_out, ["--icp-set", "iters=5"])):
        assert main(["predict", str(trained.run_dir), "--data", str(smoke_root), "--split", "train", "--out",
                     str(path), "--threads", "1", *extra]) == 0
    pairs = list(zip(read_bop_results(plain), read_bop_results(icp_out), strict=True))
    assert all((a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id) for a, b in pairs)
    assert any(not np.allclose(a.t, b.t) for a, b in pairs)  # ICP moved estimates
    assert main(["predict", str(trained.run_dir), "--data", str(smoke_root), "--split", "train", "--out",
                 str(tmp_path / "bad.csv"), "--icp-set", "iter=5"]) == 2
    assert "unknown icp parameter 'iter'" in capsys.readouterr().err and not (tmp_path / "bad.csv").exists()
    assert main(["predict", str(trained.run_dir), "--data", str(smoke_root), "--split", "train", "--out",
                 str(tmp_path / "bad.csv"), "--score-thresh", "0.2"]) == 2
    assert "--score-thresh apply to a detector; " in capsys.readouterr().err and not (tmp_path / "bad.csv").exists()
    assert main(["predict", str(trained.run_dir), "--data", str(smoke_root), "--split", "train", "--out",
                 str(tmp_path / "bad.csv"), "--voting", "tau=0.007"]) == 2
    assert "voting settings apply to PointPoseNet" in capsys.readouterr().err and not (tmp_path / "bad.csv").exists()
    # --out FOLDER: METHOD_DATASET-SPLIT.csv, the name bop_toolkit's scripts parse
    from eval.result_names import method_name

    assert main(["predict", str(trained.run_dir), "--data", str(smoke_root), "--split", "train", "--out",
                 str(tmp_path / "folder"), "--threads", "1"]) == 0
    named = tmp_path / "folder" / f"{method_name(str(trained.run_dir))}_{smoke_root.name}-train.csv"
    assert [p.name for p in (tmp_path / "folder").iterdir()] == [named.name]
    assert len(read_bop_results(named)) == len(read_bop_results(plain))


def test_cli_train_runs_and_reports_bad_options(smoke_root, tmp_path, capsys):
    from posemodels.commands import main

    run = tmp_path / "cli_run"
    args = ["train", "g2l", "--data", str(smoke_root), "--out", str(run), "--epochs", "1", "--batch-size", "4",
            "--threads", "1", "--quiet", "--set", "width=small", "--data-set", "num_points=32"]
    assert main(args) == 0
    assert load_checkpoint(run)["data_config"]["num_points"] == 32
    assert main([*args[:5], str(tmp_path / "bad"), "--set", "widht=small"]) == 2
    assert "unknown config keys ['widht']" in capsys.readouterr().err


def test_estimates_are_pose_estimates_and_the_csv_times_are_per_image(trained, smoke_root, tmp_path):
    from eval.results import PoseEstimate
    from posemodels.predict import Estimate, predict, write_results

    est = predict(trained.run_dir, smoke_root, "train", min_visib_fract=0.0)
    assert est and all(isinstance(e, Estimate) and isinstance(e, PoseEstimate) for e in est)
    assert all(e.gt_index >= 0 and 0 <= e.visib_fract <= 1 for e in est)
    write_results(est, tmp_path / "r.csv")
    per_image = {}
    for e in est:
        per_image[(e.scene_id, e.im_id)] = per_image.get((e.scene_id, e.im_id), 0.0) + e.time
    rows = read_bop_results(tmp_path / "r.csv")
    assert len(rows) == len(est)
    assert all(abs(r.time - per_image[(r.scene_id, r.im_id)]) < 1e-5 for r in rows)


def test_study_predictions_with_icp_add_a_labelled_second_model(trained, smoke_root, tmp_path):
    from posemodels.workflow import predict_runs

    preds, notes = predict_runs([trained.run_dir], [smoke_root], "train", tmp_path, icp=True)
    name = trained.run_dir.name
    assert sorted(preds) == sorted([name, f"{name}+icp"])
    plain, refined = preds[name][str(smoke_root)], preds[f"{name}+icp"][str(smoke_root)]
    assert len(plain) == len(refined) > 0
    assert any(not np.allclose(a.t, b.t) for a, b in zip(plain, refined, strict=True))
    assert (tmp_path / "predictions" / f"{name}+icp").is_dir() and any("depth ICP" in n for n in notes)
    # the study scores its results file, as read back (what s2r evaluate add reads)
    back = read_bop_results(tmp_path / "predictions" / name / f"00_{smoke_root.name}.csv")
    assert [(e.scene_id, e.im_id, e.obj_id, e.score, e.R.tobytes(), e.t.tobytes()) for e in plain] == \
        [(e.scene_id, e.im_id, e.obj_id, e.score, e.R.tobytes(), e.t.tobytes()) for e in back]


def _refs(obj_ids: list[int], per_frame: int):
    return [type("R", (), {"scene_id": i // per_frame, "im_id": 0, "obj_id": o})() for i, o in enumerate(obj_ids)]


def test_object_weights_draw_each_object_that_many_times_per_epoch():
    from posemodels.train import FrameGroupedBatches, object_copies

    refs = _refs([1, 9, 5] * 400, per_frame=3)
    copies = object_copies(refs, {9: 2.5, 5: 0}, np.random.default_rng(0))
    by_obj = {o: copies[[r.obj_id == o for r in refs]] for o in (1, 5, 9)}
    assert (by_obj[1] == 1).all() and (by_obj[5] == 0).all()  # not in the mapping: once; 0: left out
    assert set(by_obj[9].tolist()) == {2, 3} and abs(by_obj[9].mean() - 2.5) < 0.06  # 2 + a draw of p = 0.5
    assert np.array_equal(copies, object_copies(refs, {9: 2.5, 5: 0}, np.random.default_rng(0)))  # seeded

    n = len(refs)
    batches = list(FrameGroupedBatches(refs, 4, torch.Generator().manual_seed(3), drop_last=False, copies=copies))
    drawn = np.concatenate([np.asarray(b) for b in batches])
    assert np.array_equal(np.bincount(drawn % n, minlength=n), copies)  # each object exactly its copies
    assert len(set(drawn.tolist())) == len(drawn)  # every copy its own dataset index i + r n
    frames = [refs[i % n].scene_id for i in drawn]
    assert sum(a != b for a, b in zip(frames, frames[1:], strict=False)) == len(set(frames)) - 1  # frames together
    # all weights 1 gives the unweighted epoch, batch for batch
    plain = list(FrameGroupedBatches(refs, 4, torch.Generator().manual_seed(3), drop_last=True))
    ones = list(FrameGroupedBatches(refs, 4, torch.Generator().manual_seed(3), drop_last=True,
                                    copies=np.ones(n, dtype=np.int64)))
    assert plain == ones
    with pytest.raises(ValueError, match="one count per sample"):
        FrameGroupedBatches(refs, 4, torch.Generator(), drop_last=True, copies=copies[:-1])


def test_a_copy_of_a_sample_is_the_same_object_with_its_own_draws(smoke_root):
    ds = PosePointDataset(smoke_root, "train", DATA)
    n = len(ds)
    a, again, copy = ds[1], ds[1], ds[1 + 2 * n]
    assert torch.equal(torch.as_tensor(a["points"]), torch.as_tensor(again["points"]))
    assert torch.equal(torch.as_tensor(a["one_hot"]), torch.as_tensor(copy["one_hot"]))
    assert torch.equal(torch.as_tensor(a["R"]), torch.as_tensor(copy["R"]))
    assert not torch.equal(torch.as_tensor(a["points"]), torch.as_tensor(copy["points"]))
    with pytest.raises(IndexError, match="out of range"):
        ds[-1]


def test_object_weights_are_recorded_and_bad_ones_fail_before_anything_is_written(smoke_root, tmp_path):
    from posemodels.train import split_scenes

    train_scenes, _ = split_scenes(smoke_root, "train", TrainConfig().val_fraction)  # what train() holds out
    obj_ids = sorted({int(r.obj_id) for r in PosePointDataset(smoke_root, "train", DATA, scene_ids=train_scenes).refs})

    def run(out, weights, epochs=1):
        return train("g2l", smoke_root, out, model_config=SMALL, data_config=DATA, progress=False,
                     train_config=TrainConfig(epochs=epochs, batch_size=8, lr=3e-3, threads=1,
                                                                  object_weights=weights))

    res = run(tmp_path / "w", {obj_ids[0]: 2})
    assert load_checkpoint(res.run_dir / "last.pt")["train_config"]["object_weights"] == {obj_ids[0]: 2}
    present = re.escape(str(obj_ids))
    with pytest.raises(ValueError, match=rf"obj_id\(s\) \[999\] have no training object.*present: {present}"):
        run(tmp_path / "unknown", {999: 2})
    with pytest.raises(ValueError, match="no training object left in epoch 0"):
        run(tmp_path / "none", dict.fromkeys(obj_ids, 0))
    for bad in ({obj_ids[0]: -1}, {obj_ids[0]: "two"}, {str(obj_ids[0]): 1}, {obj_ids[0]: float("inf")}):
        with pytest.raises(ValueError, match=r"object_weights=.*need \{obj_id \(int\): weight"):
            TrainConfig(object_weights=bad)
    assert not (tmp_path / "unknown").exists()
    assert not (tmp_path / "none" / "last.pt").exists()


def test_cli_object_weight(smoke_root, tmp_path, capsys):
    from posemodels.commands import main

    base = ["train", "g2l", "--data", str(smoke_root), "--epochs", "1", "--batch-size", "4", "--threads", "1",
            "--quiet", "--set", "width=small", "--data-set", "num_points=32"]
    obj = sorted({int(r.obj_id) for r in PosePointDataset(smoke_root, "train", DATA).refs})[0]
    assert main([*base, "--out", str(tmp_path / "ok"), "--object-weight", f"{obj}=0.5"]) == 0
    assert load_checkpoint(tmp_path / "ok")["train_config"]["object_weights"] == {obj: 0.5}
    assert main([*base, "--out", str(tmp_path / "bad"), "--object-weight", "duck=2"]) == 2
    assert "expected OBJ_ID=WEIGHT with an integer obj_id" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # refused while parsing (synth.cli_types.key_number), before any work
        main([*base, "--out", str(tmp_path / "bad2"), "--object-weight", f"{obj}=-1"])
    assert e.value.code == 2
    assert f"argument --object-weight: '{obj}=-1': VALUE '-1' is out of range" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists() and not (tmp_path / "bad2").exists()


def test_resume_with_other_settings_is_refused_naming_the_key_and_both_values(smoke_root, tmp_path, capsys):
    """Issue 27: ``--resume --set width=thesis`` on a ``small`` run kept ``small`` without a word; so did any other
    model, data or training setting. The same values pass (the run continues)."""
    from posemodels.commands import main

    run = tmp_path / "run"
    args = ["train", "g2l", "--data", str(smoke_root), "--out", str(run), "--batch-size", "4", "--threads", "1",
            "--quiet", "--no-cache", "--set", "width=small", "--data-set", "num_points=32", "--val-max", "4"]
    assert main([*args, "--epochs", "1"]) == 0
    before = (run / "last.pt").read_bytes()
    for extra, named in (
        (["--set", "width=thesis"], "--set width='thesis' but the run has width='small'"),
        (["--data-set", "num_points=64"], "--data-set num_points=64 but the run has num_points=32"),
        (["--lr", "0.01"], "train config lr=0.01 but the run has lr=0.001"),
        (["--lr-schedule", "step"], "train config lr_schedule='step' but the run has lr_schedule='cosine'"),
        (["--box-source", "gt"], "--data-set box_source='gt' but the run has box_source='jitter'"),
        (["--seed", "5"], "--seed seed=5 but the run has seed=0"),
    ):
        assert main([*args, *extra, "--epochs", "2", "--resume"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"s2r train: error: --resume {run}: {named}" in err, err
        assert (run / "last.pt").read_bytes() == before  # nothing trained
    assert main([*args, "--epochs", "2", "--resume"]) == 0  # the run's own settings given again: it continues
    assert load_checkpoint(run / "last.pt")["epoch"] == 2
    with pytest.raises(ValueError, match=r"--set width='thesis' but the run has width='small'"):
        train("g2l", smoke_root, run, model_config={"width": "thesis"}, resume=True, progress=False)


def test_init_from_another_pipeline_names_both(trained, smoke_root, tmp_path, capsys):
    from posemodels.commands import main

    rc = main(["train", "pointposenet", "--data", str(smoke_root), "--out", str(tmp_path / "p"), "--epochs", "1",
               "--threads", "1", "--quiet", "--no-cache", "--init-from", str(trained.run_dir)])
    err = capsys.readouterr().err
    assert rc == 2 and f"--init-from {trained.run_dir}: a 'g2l' run, and this trains 'pointposenet'" in err, err
