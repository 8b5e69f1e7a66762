"""eval.visibility_aim: the aimed against the achieved visibility, on a hand-written dataset with known values."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from eval.visibility_aim import aim_statistics, format_table
from synth.errors import UserError

IDS = [1, 5, 10]
AIMS = [0.4, 0.9, 0.5]
# per frame the achieved visib_fract of objects 1, 5, 10 (frame 2: all alike, no rank to compare)
ACHIEVED = [[0.6, 0.85, 0.2], [0.45, 0.5, 0.5], [0.7, 0.7, 0.7]]


def _write_scene(d: Path, achieved: list[list[float]], aims: list, removed: list | None = None) -> None:
    d.mkdir(parents=True)
    cam = {str(i): {"cam_K": [500.0, 0, 320, 0, 500, 240, 0, 0, 1], "depth_scale": 1.0} for i in range(len(achieved))}
    gt = {str(i): [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 1000], "obj_id": o}
                   for o in IDS] for i in range(len(achieved))}
    info = {str(i): [{"bbox_obj": [0, 0, 10, 10], "bbox_visib": [0, 0, 10, 10], "px_count_all": 100,
                      "px_count_valid": 100, "px_count_visib": round(100 * v), "visib_fract": v} for v in vis]
            for i, vis in enumerate(achieved)}
    cond = {str(i): {"physics": {"removed": removed or [], "crowding": {"visib_aim": aims}}}
            for i in range(len(achieved))}
    for name, doc in (("scene_camera", cam), ("scene_gt", gt), ("scene_gt_info", info), ("scene_conditions", cond)):
        (d / f"{name}.json").write_text(json.dumps(doc))


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    _write_scene(tmp_path / "test" / "000000", ACHIEVED, AIMS + [None])  # a distractor's null aim last
    # a target fell off the table: its aims cannot be paired with the GT instances
    _write_scene(tmp_path / "test" / "000001", ACHIEVED[:1], AIMS + [0.3],
                 removed=[{"obj_id": 12, "annotated": True, "reason": "off the table"}])
    return tmp_path


def test_aims_pair_with_the_achieved_visibility_frame_by_frame(dataset):
    s = aim_statistics(dataset, "test")
    assert (s["frames"], s["instances"], s["skipped_scenes"]) == (3, 9, 1)
    errors = [v - a for vis in ACHIEVED for v, a in zip(vis, AIMS, strict=True)]
    assert s["abs_error"] == pytest.approx(sum(map(abs, errors)) / 9)  # 1.7 / 9
    assert s["near_share"] == pytest.approx(3 / 9)  # 0.05, 0.05, 0.0
    # Spearman per frame: frame 0 ranks (1, 3, 2) against (2, 3, 1): 0.5; frame 1 (1, 3, 2) against
    # (1, 2.5, 2.5): 1.5 / sqrt(3); frame 2 is constant and left out
    assert s["ranked_frames"] == 2
    assert s["rank_correlation"] == pytest.approx((0.5 + 1.5 / math.sqrt(3)) / 2)
    one = s["per_object"][1]
    assert one["instances"] == 3 and one["aim"] == pytest.approx(0.4)
    assert one["achieved"] == pytest.approx((0.6 + 0.45 + 0.7) / 3)
    assert one["error"] == pytest.approx((0.2 + 0.05 + 0.3) / 3)
    assert s["per_object"][10]["abs_error"] == pytest.approx((0.3 + 0.0 + 0.2) / 3)
    table = format_table(s)
    assert "1 scenes left out" in table and "+0.683" in table


def test_a_dataset_without_aims_or_split_is_refused_by_name(tmp_path):
    _write_scene(tmp_path / "train" / "000000", ACHIEVED[:1], [])
    with pytest.raises(UserError, match="no frame records an aimed visibility"):
        aim_statistics(tmp_path, "train")
    with pytest.raises(UserError, match=r"no split 'test'; splits there: \['train'\]"):
        aim_statistics(tmp_path, "test")
