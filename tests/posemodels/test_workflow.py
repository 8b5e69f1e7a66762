"""``s2r study`` / ``s2r demo`` wiring: registration, argument errors, stress-set config helpers (no training)."""

from __future__ import annotations

from pathlib import Path

import pytest

from posemodels import demo, workflow
from posemodels.commands import main
from posemodels.demo import _demo_config
from posemodels.workflow import _camera_override, prepare_stress_set, run_label


def register(subparsers) -> None:
    """The study and demo providers, as the s2r dispatcher registers them (posemodels.commands.PROVIDERS)."""
    workflow.register(subparsers)
    demo.register(subparsers)


def test_study_and_demo_arguments():
    import argparse

    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(["study", "intrinsics", "--config", "x.yaml", "--model", "r1", "--model", "r2", "--out", "o"])
    assert a.model == ["r1", "r2"] and a.max_drop == 0.05 and a.reference is None
    assert p.parse_args(["demo"]).out == "out/demo"


def test_study_argument_errors_are_one_line(capsys, tmp_path):
    # through the s2r dispatcher: registered once (synth.cli no longer defines demo itself)
    assert main(["study", "intrinsics", "--out", str(tmp_path)]) == 2
    assert "give at least one --model" in capsys.readouterr().err
    assert main(["study", "intrinsics", "--model", "r", "--out", str(tmp_path)]) == 2
    assert "needs --config scenes/X.yaml (to generate the stress set) or --data D" in capsys.readouterr().err
    assert main(["study", "sim2real", "--model", "r", "--out", str(tmp_path)]) == 2
    assert "--real" in capsys.readouterr().err


def test_stress_set_needs_variations_or_cameras(tmp_path):
    cfg = _demo_config("test", 1, 0)
    with pytest.raises(ValueError, match="no 'variations:' section"):
        prepare_stress_set(cfg, tmp_path, "intrinsics")
    with pytest.raises(ValueError, match="sweeps"):
        prepare_stress_set(_demo_config("test", 1, 0, ("linemod", "tudl")), tmp_path, "occlusion")
    with pytest.raises(ValueError, match="--cameras is for"):
        prepare_stress_set(cfg, tmp_path, "noise", cameras=["linemod"])


def test_camera_override_keeps_the_image_size():
    d = _camera_override(_demo_config("test", 1, 0), "ycbv_uw")
    assert d["camera"]["intrinsics"] == {"preset": "ycbv_uw", "width": 320, "height": 240}
    v = _demo_config("test", 1, 0, ("linemod", "tudl"))["variations"]
    size = {"width": 320, "height": 240}
    assert v == {"factor": "camera", "values": [{"preset": c, **size} for c in ("linemod", "tudl")]}


def test_run_labels_are_unique():
    taken: set[str] = set()
    assert [run_label(r, taken) for r in ("a/g2l", "b/g2l", Path("c/ppn/best.pt"))] == ["g2l", "g2l-2", "ppn"]


def test_reference_is_checked_against_the_sweep_with_spaces_ignored():
    from types import SimpleNamespace

    from posemodels.workflow import check_reference

    conds = [SimpleNamespace(value=v, index=i) for i, v in enumerate(["[0.0,0.2]", "[0.8,1.0]"])]
    assert check_reference("[0.8, 1.0]", conds) == "[0.8,1.0]"
    assert check_reference(None, conds) is None
    with pytest.raises(ValueError, match=r"--reference '\[0.4, 0.6\]' is not among the factor values"):
        check_reference("[0.4, 0.6]", conds)


def test_demo_cache_options_resolve_as_s2r_trains(tmp_path, sample_cache_dir, capsys):
    import argparse

    from posemodels.options import cache_dir_from_args

    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command", required=True))
    assert cache_dir_from_args(p.parse_args(["demo"])) == sample_cache_dir  # $S2R_CACHE_DIR (the tests' conftest)
    assert cache_dir_from_args(p.parse_args(["demo", "--cache-dir", str(tmp_path)])) == tmp_path
    assert cache_dir_from_args(p.parse_args(["demo", "--no-cache"])) is None
    # refused before any work: no data set is generated
    assert main(["demo", "--out", str(tmp_path / "d"), "--no-cache", "--cache-dir", str(tmp_path)]) == 2
    assert "--cache-dir and --no-cache contradict" in capsys.readouterr().err and not (tmp_path / "d").exists()


def test_demo_training_reads_the_cache_and_trains_the_same_weights(smoke_root, tmp_path, monkeypatch, capsys,
                                                                    one_torch_thread):
    import argparse

    import torch

    from posemodels.cli_logging import info_to_stdout
    from posemodels.demo import _train_brief
    from posemodels.options import cache_dir_from_args
    from posemodels.sample_cache import dataset_cache_dir

    monkeypatch.setenv("S2R_CACHE_DIR", str(tmp_path / "cache"))  # a fresh one: no other test's cache counts
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command", required=True))
    cached_dir = cache_dir_from_args(p.parse_args(["demo"]))
    with info_to_stdout("posemodels.demo"):  # as s2r demo shows what it logs
        runs = [_train_brief("g2l", smoke_root, tmp_path / name, epochs=1, cache_dir=c, seed=4)
                for name, c in (("plain", None), ("cached", cached_dir))]
    caches = list(dataset_cache_dir(tmp_path / "cache", smoke_root).glob("train-*"))
    assert len(caches) == 1 and f"g2l: sample cache: built {caches[0]}" in capsys.readouterr().out
    hist = [[{k: v for k, v in h.items() if k != "seconds"} for h in r.history] for r in runs]
    assert hist[0] == hist[1] and len(hist[0]) == 1
    sa, sb = runs[0].model.state_dict(), runs[1].model.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
