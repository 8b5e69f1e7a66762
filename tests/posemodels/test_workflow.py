"""``s2r study`` / ``s2r demo`` wiring: registration, argument errors, stress-set config helpers (no training)."""

from __future__ import annotations

from pathlib import Path

import pytest

from posemodels.commands import main
from posemodels.workflow import _camera_override, _demo_config, prepare_stress_set, register, run_label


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
    assert "needs --config" in capsys.readouterr().err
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
