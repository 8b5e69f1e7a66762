"""The occlusion study notes the set's band hit rate, overall and per band."""

from pathlib import Path

from eval.studies.conditions import FrameCondition
from posemodels.workflow import band_hit_rate


def _cond(value: str, hit: bool, im_id: int) -> FrameCondition:
    return FrameCondition(Path("."), "test", 0, im_id, 0, "occlusion_band", value, 0, target_gt=0, in_band=hit)


def test_band_hit_rate_counts_frames_in_their_band():
    conds = [_cond("[0, 0.5]", True, 0), _cond("[0, 0.5]", False, 1), _cond("[0.5, 1]", True, 2),
             _cond("[0.5, 1]", True, 3)]
    line = band_hit_rate(conds, ["[0, 0.5]", "[0.5, 1]"])
    assert line == ("occlusion: band hit rate 3/4 = 0.750 of the frames in their requested band "
                    "(per band [0, 0.5]: 1/2, [0.5, 1]: 2/2)")
