"""Domain-gap report: zero distances against itself, a self-contained page that headless Chromium renders."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from eval.gap import STATISTICS, collect_statistics, compare, gap
from eval.gap_reference import w1
from synth.errors import UserError

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """Two 160x120 frames of built-in objects in a bin, Kinect depth (a few seconds)."""
    from synth.config import config_from_dict
    from synth.generate import generate
    from synth.testing import tiny_scene_config

    cfg = tiny_scene_config(seed=4)
    cfg.update(frames_per_scene=2, sensor={"depth": {"model": "kinect_v1"}})
    out = tmp_path_factory.mktemp("gap") / "tiny"
    report = generate(config_from_dict(cfg), out, progress=False)
    assert not report.scenes_failed
    return out


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.refs = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.refs += [(tag, k, v or "") for k, v in attrs if k in ("src", "href", "srcset", "data", "poster")]


def test_gap_of_a_dataset_against_itself_is_zero(tiny_dataset, tmp_path):
    paths = gap(tiny_dataset, tiny_dataset, tmp_path / "self")
    doc = json.loads(paths["json"].read_text())
    assert doc["format"] == "s2r-gap/1" and set(doc["statistics"]) == set(STATISTICS)
    for name, s in doc["statistics"].items():
        assert s["n"]["synthetic"] > 0, name  # every statistic measured on this dataset
        assert s["distance"] == 0.0, name
    assert any("little data" in n for n in doc["notes"])  # two frames
    for name in STATISTICS:
        assert (tmp_path / "self" / f"plot_{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = paths["html"].read_text()
    p = _Refs()
    p.feed(page)
    imgs = [r for r in p.refs if r[0] == "img"]
    plots = [v for _, _, v in imgs if v.startswith("data:image/png;base64,")]
    examples = [v for _, _, v in imgs if v.startswith("data:image/jpeg;base64,")]  # s2r show's GT outlines
    assert len(plots) == len(STATISTICS) and len(examples) == 2 and len(imgs) == len(plots) + len(examples)
    assert "s2r show" in page and (tmp_path / "self" / "examples_real.jpg").is_file()
    assert all(v.startswith("data:") for _, _, v in p.refs)  # nothing fetched
    assert not re.search(r"<(script|link|iframe)\b", page, re.I)


def test_w1_of_shifted_samples_is_the_shift():
    a = np.arange(100, dtype=np.float64)
    assert w1(a, a + 2.5) == pytest.approx(2.5)
    assert math.isnan(w1(a, np.zeros(0)))


def test_gap_against_real_lmo_is_positive(tiny_dataset, lmo_root):
    a = collect_statistics(tiny_dataset, residuals=False)
    b = collect_statistics(lmo_root, "test", residuals=False)
    assert b.frames == 24 and b.depth_frames == 1
    d = compare(a, b)
    assert d["valid_depth_fraction"]["distance"] > 0 and d["rgb_colour"]["distance"] > 0
    assert math.isnan(d["depth_residual"]["distance"])  # residuals skipped: no samples, no distance


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.mark.slow
def test_report_renders_in_headless_chromium(tiny_dataset, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("headless Chromium not found on PATH (apt-get install chromium) to render report.html")
    paths = gap(tiny_dataset, tiny_dataset, tmp_path / "page")
    shot = tmp_path / "page.png"
    args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1100,1400"]
    dom = subprocess.run([*args, "--dump-dom", paths["html"].as_uri()], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert "Domain gap" in dom.stdout and dom.stdout.count("<img") == len(STATISTICS) + 2  # + example frames
    res = subprocess.run([*args, f"--screenshot={shot}", paths["html"].as_uri()], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0 and shot.exists(), res.stderr[-2000:]
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1400, 1100)
    assert img.std() > 10  # text, the table and plots drawn, not a blank page


def test_gap_cli(tiny_dataset, tmp_path, capsys):
    from posemodels.commands import main

    assert main(["gap", str(tiny_dataset), str(tiny_dataset), "--out", str(tmp_path / "gap"), "--no-residuals"]) == 0
    assert "valid_depth_fraction" in capsys.readouterr().out
    doc = json.loads((tmp_path / "gap" / "gap.json").read_text())
    assert doc["statistics"]["depth_residual"]["distance"] is None  # skipped: no samples
    assert all(s["distance"] == 0.0 for k, s in doc["statistics"].items() if k != "depth_residual")


# ---------------------------------------------------------------- layout statistics (eval.gap_layout)


def _cube_ply(path, half_mm: float) -> None:
    import trimesh

    trimesh.creation.box(extents=[2 * half_mm] * 3).export(str(path))


def _hand_dataset(root):
    """A 16x12 two-frame BOP dataset written by hand: a 10 cm cube (obj 1) and a copy (obj 2) seen from straight
    above (model z towards the camera), table at z = 1.0 m; frame 0's bottom four rows see a floor at 1.3 m."""
    import cv2

    (root / "models").mkdir(parents=True)
    info = {}
    for o in (1, 2):
        _cube_ply(root / "models" / f"obj_{o:06d}.ply", 50.0)
        info[str(o)] = {"diameter": 173.2, "min_x": -50, "min_y": -50, "min_z": -50, "size_x": 100, "size_y": 100,
                        "size_z": 100}
    (root / "models" / "models_info.json").write_text(json.dumps(info))
    sc = root / "test" / "000000"
    (sc / "depth").mkdir(parents=True)
    (sc / "rgb").mkdir()
    K = [100.0, 0.0, 7.5, 0.0, 100.0, 5.5, 0.0, 0.0, 1.0]
    R = [1, 0, 0, 0, -1, 0, 0, 0, -1]  # model z -> camera -z: up is towards the camera
    depth0 = np.full((12, 16), 1000, np.uint16)
    depth0[8:] = 1300  # rows 8-11: 30 cm below the table
    depth1 = np.full((12, 16), 1000, np.uint16)
    depth1[:, :4] = 0  # no measurement in columns 0-3
    for im, d in ((0, depth0), (1, depth1)):
        cv2.imwrite(str(sc / "depth" / f"{im:06d}.png"), d)
        cv2.imwrite(str(sc / "rgb" / f"{im:06d}.png"), np.full((12, 16, 3), 128, np.uint8))
    cams = {str(im): {"cam_K": K, "depth_scale": 1.0} for im in (0, 1)}
    gt = {"0": [{"obj_id": 1, "cam_R_m2c": R, "cam_t_m2c": [0, 0, 950]},
                {"obj_id": 2, "cam_R_m2c": R, "cam_t_m2c": [100, 0, 950]}],
          "1": [{"obj_id": 1, "cam_R_m2c": R, "cam_t_m2c": [0, 0, 950]}]}

    def entry(v):
        return {"bbox_obj": [0, 0, 4, 4], "bbox_visib": [0, 0, 4, 4], "px_count_all": 16, "px_count_valid": 16,
                "px_count_visib": int(16 * v), "visib_fract": v}

    info_gt = {"0": [entry(0.5), entry(1.0)], "1": [entry(0.75)]}
    for name, doc in (("scene_camera", cams), ("scene_gt", gt), ("scene_gt_info", info_gt)):
        (sc / f"{name}.json").write_text(json.dumps(doc))
    return root


def test_off_surface_fraction_by_hand():
    from eval.gap_layout import SupportPlane, off_surface_fraction

    plane = SupportPlane(up=np.array([0.0, 0.0, -1.0]), offset=-1.0, centre=np.array([0.0, 0.0, 1.0]), refined=False)
    pts = np.array([[0.0, 0.0, 1.0],  # on the plane
                    [0.0, 0.0, 1.04],  # 4 cm below: still on the surface
                    [0.0, 0.0, 1.1],  # 10 cm below: off
                    [1.5, 0.0, 0.7],  # 30 cm above, 1.5 m from the centre along the plane: off (a wall)
                    [1.5, 0.0, 1.0],  # on the plane 1.5 m away: on (the desk reaches that far)
                    [0.5, 0.5, 0.7]])  # 30 cm above, 0.71 m away: on (something standing on the desk)
    assert off_surface_fraction(pts, plane) == pytest.approx(2 / 6)
    assert off_surface_fraction(np.zeros((0, 3)), plane) is None


def test_support_plane_touches_the_lowest_object_point():
    from eval.gap_layout import back_project, support_plane
    from synth.bop import GTPose

    cube = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)])
    R = np.diag([1.0, -1.0, -1.0])
    gts = [GTPose(1, R, np.array([0.0, 0.0, 0.95])), GTPose(1, R, np.array([0.1, 0.0, 0.90]))]
    p = support_plane(gts, {1: cube}, None)
    np.testing.assert_allclose(p.up, [0, 0, -1])
    assert p.offset == pytest.approx(-1.0) and not p.refined  # the first cube's bottom face, z = 1.0 m
    np.testing.assert_allclose(p.centre, [0.05, 0.0, 0.925])
    # refined on a depth image of a plane at z = 1.02 m seen straight on: the fit moves the plane there
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    q = support_plane(gts, {1: cube}, None, back_project(np.full((48, 64), 1.02), K, stride=2))
    assert q.refined and q.offset == pytest.approx(-1.02) and q.up @ np.array([0, 0, -1.0]) == pytest.approx(1.0)
    pts = back_project(np.array([[1.0, 0.0], [2.0, 1.0]]), np.array([[2.0, 0, 0.5], [0, 4.0, 0.5], [0, 0, 1]]), 1)
    np.testing.assert_allclose(pts, [[-0.25, -0.125, 1.0], [-0.5, 0.25, 2.0], [0.25, 0.125, 1.0]])  # row-major


def test_layout_statistics_of_a_hand_made_dataset(tmp_path):
    root = _hand_dataset(tmp_path / "hand")
    st = collect_statistics(root, residuals=False)
    np.testing.assert_array_equal(st.samples["objects_per_frame"], [2, 1])
    np.testing.assert_array_equal(st.samples["visibility_per_object"], [[1, 0.5], [2, 1.0], [1, 0.75]])
    # frame 0: the cubes' centres 10 cm apart along the table (the same depth); frame 1 holds one object: none
    np.testing.assert_allclose(st.samples["neighbour_per_object"], [[1, 0.1], [2, 0.1]], atol=1e-12)
    # stride 4 of 16x12: 4 x 3 samples; frame 0: row 8 of the three rows sees the floor at 1.3 m; frame 1: the
    # valid ones (columns 4, 8, 12) all see the table
    np.testing.assert_allclose(st.samples["off_surface_fraction"], [1 / 3, 0.0])
    d = compare(st, st)
    assert d["visibility_per_object"]["distance"] == 0.0 and set(d["visibility_per_object"]["per_object"]) == {"1", "2"}
    assert d["neighbour_per_object"]["distance"] == 0.0 and d["neighbour_per_object"]["median"]["real"] == 0.1


def test_a_frame_without_a_support_plane_normal_gives_no_neighbour_distances(tmp_path):
    from synth.layout_fit import fit_layout, neighbour_distances

    root = _hand_dataset(tmp_path / "hand")
    gt_path = root / "test" / "000000" / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    gt["0"][1]["cam_R_m2c"] = [1, 0, 0, 0, 1, 0, 0, 0, 1]  # obj 2 upside down: the two model z axes cancel out
    gt_path.write_text(json.dumps(gt))
    R = np.stack([np.diag([1.0, -1.0, -1.0]), np.eye(3)])
    with pytest.raises(UserError, match="cancel out"):
        neighbour_distances(R, np.array([[0.0, 0.0, 0.95], [0.1, 0.0, 0.95]]))
    st = collect_statistics(root, residuals=False)  # the frame's other statistics are still measured
    assert st.samples["neighbour_per_object"].shape == (0, 2) and len(st.samples["objects_per_frame"]) == 2
    fit = fit_layout(root, "test")
    assert len(fit.neighbour_m) == 0 and fit.apart() == () and fit.objects_per_frame.tolist() == [2, 1]


def test_visibility_per_object_distance_by_hand():
    from eval.gap import SAMPLE_WIDTH, DatasetStatistics

    def stats(vis):
        s = DatasetStatistics("x", "test", frames=1)
        s.samples = {k: np.zeros((0, SAMPLE_WIDTH[k])) if k in SAMPLE_WIDTH else np.zeros(0) for k in STATISTICS}
        s.samples["visibility_per_object"] = np.array(vis, dtype=np.float64)
        s.samples["objects_per_frame"] = np.array([float(len(vis))])
        return s

    a = stats([[1, 0.5], [1, 0.7], [2, 1.0]])
    b = stats([[1, 0.6], [2, 0.8], [3, 0.1]])
    d = compare(a, b)
    per = d["visibility_per_object"]["per_object"]
    assert per["1"]["distance"] == pytest.approx(0.1) and per["2"]["distance"] == pytest.approx(0.2)
    assert math.isnan(per["3"]["distance"]) and per["3"]["n"] == {"synthetic": 0, "real": 3 - 2}
    assert d["visibility_per_object"]["distance"] == pytest.approx(0.15)  # obj 3 is only in b: left out
    assert d["visibility_per_object"]["median"] == {"synthetic": 0.7, "real": 0.6}
    assert d["objects_per_frame"]["distance"] == 0.0


def test_object_colour_reads_the_middle_of_the_visible_box_by_hand():
    from eval.gap import object_colours
    from synth.bop import GTInfo, GTPose

    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[16:24, 26:34] = (200, 100, 50)  # the middle fifth of the box (10, 0, 40, 40); the rest of it is black
    rgb[16:24, 34] = (255, 255, 255)  # just outside the window
    R, t = np.eye(3), np.zeros(3)
    gts = [GTPose(7, R, t), GTPose(8, R, t), GTPose(9, R, t)]

    def info(box, v):
        return GTInfo(bbox_obj=box, bbox_visib=box, px_count_all=1, px_count_valid=1, px_count_visib=1,
                      visib_fract=v)

    # obj 8 is under half visible and obj 9's box has no width: both left out
    rows = object_colours(rgb, gts, [info((10, 0, 40, 40), 0.6), info((10, 0, 40, 40), 0.4), info((5, 5, 0, 3), 1.0)])
    np.testing.assert_array_equal(rows, [[7, 200, 100, 50]])


def test_colour_gains_by_hand():
    from eval.gap import colour_gains

    # sRGB 188 is linear 0.50289 (IEC 61966-2-1), 255 is 1.0
    a = np.array([[1, 188, 188, 188], [2, 255, 255, 255], [3, 10, 10, 10]], np.float64)
    b = np.array([[1, 255, 188, 188], [2, 188, 188, 0], [4, 50, 50, 50]], np.float64)
    g = colour_gains(a, b)
    # obj 1: R 1 / 0.50289 = 1.98851 against G 1; obj 2: all 0.50289, so 1 after normalising to G, and its
    # blue (0 in b) tells nothing; objects 3 and 4 are on one side only
    assert g == pytest.approx([(1 / 0.502886 + 1.0) / 2, 1.0, 1.0], abs=1e-4)
    assert colour_gains(a[:1], b[1:]) is None  # no shared object
    d = compare(_stats_with(object_colour=a), _stats_with(object_colour=b))["object_colour"]
    assert d["linear_gains"] == pytest.approx(g)
    # per object mean of the three channels' W1 (one sample each side): obj 1 (67 + 0 + 0) / 3, obj 2 67 * 2 / 3
    # + 255 / 3
    assert d["per_object"]["1"]["distance"] == pytest.approx(67 / 3)
    assert d["per_object"]["2"]["distance"] == pytest.approx((67 + 67 + 255) / 3)
    assert d["distance"] == pytest.approx((67 / 3 + (67 + 67 + 255) / 3) / 2)
    assert math.isnan(d["per_object"]["3"]["distance"]) and d["per_object"]["4"]["median_rgb"]["synthetic"] is None


def _stats_with(**samples):
    from eval.gap import SAMPLE_WIDTH, DatasetStatistics

    s = DatasetStatistics("x", "test", frames=1)
    s.samples = {k: np.zeros((0, SAMPLE_WIDTH[k])) if k in SAMPLE_WIDTH else np.zeros(0) for k in STATISTICS}
    s.samples.update({k: np.asarray(v, np.float64) for k, v in samples.items()})
    return s


def test_matched_depth_views_keep_the_synthetic_depth_frames_near_the_real_ones(tiny_dataset, lmo_root, tmp_path):
    """--depth-views matched: the synthetic depth statistics come only from frames whose camera elevation lies
    within the tolerance of the real depth frames' (LM-O: frame 3 alone, 63.2 deg); the other statistics from
    every frame."""
    from synth.errors import UserError

    real = collect_statistics(lmo_root, "test", residuals=False)
    assert len(real.depth_elevations) == 1 and 55 < real.depth_elevations[0] < 70
    full = collect_statistics(tiny_dataset, residuals=False)
    elev = sorted(full.depth_elevations)
    assert full.depth_frames == len(elev) == 2 and elev[0] < elev[1]
    cut = (elev[0] + elev[1]) / 2
    one = collect_statistics(tiny_dataset, residuals=False, depth_band=(cut, 90.0))
    assert one.depth_frames == 1 and one.depth_elevations == [elev[1]]
    assert len(one.samples["valid_depth_fraction"]) == 1 and len(full.samples["valid_depth_fraction"]) == 2
    assert 0 < len(one.samples["depth_in_boxes"]) < len(full.samples["depth_in_boxes"])
    for k in ("rgb_colour", "visibility", "inplane_angle", "objects_per_frame"):  # from every frame
        np.testing.assert_array_equal(one.samples[k], full.samples[k])
    # through gap(): the band is the real frames' elevations +- the tolerance, recorded in gap.json and its notes
    r = real.depth_elevations[0]
    tol = max(abs(e - r) for e in elev) + 1.0  # wide enough for both frames
    doc = json.loads(gap(tiny_dataset, lmo_root, tmp_path / "m", residuals=False, depth_views="matched",
                         view_tol_deg=tol)["json"].read_text())
    assert doc["synthetic"]["depth_frames"] == 2
    assert doc["synthetic"]["depth_views"]["band_deg"] == pytest.approx([r - tol, r + tol])
    assert any("camera elevation lies within" in n for n in doc["notes"])
    narrow = min(abs(e - r) for e in elev) / 2  # no synthetic view that close: a clear error, nothing written
    with pytest.raises(UserError, match="no frame with depth has its camera elevation within"):
        gap(tiny_dataset, lmo_root, tmp_path / "none", residuals=False, depth_views="matched", view_tol_deg=narrow)
    assert not (tmp_path / "none").exists()
    with pytest.raises(UserError, match="depth_views must be 'all' or 'matched'"):
        gap(tiny_dataset, lmo_root, tmp_path / "bad", residuals=False, depth_views="some")


def test_s2r_gap_depth_views_flag(tiny_dataset, lmo_root, tmp_path, capsys):
    """`s2r gap --depth-views matched --view-tol DEG` reaches gap(); a bad choice is refused by the parser."""
    from posemodels.commands import main

    out = tmp_path / "cli"
    args = ["gap", str(tiny_dataset), str(lmo_root), "--out", str(out), "--no-residuals"]
    assert main([*args, "--depth-views", "matched", "--view-tol", "90"]) == 0
    doc = json.loads((out / "gap.json").read_text())
    assert doc["synthetic"]["depth_frames"] == 2 and len(doc["synthetic"]["depth_views"]["band_deg"]) == 2
    assert "camera elevation lies within" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([*args, "--depth-views", "some"])
    assert "invalid choice: 'some'" in capsys.readouterr().err


# ---------------------------------------------------------------- own frames as the yardstick (eval.gap_reference)


def test_own_frame_distances_by_hand():
    """Each group of frames against the others: four one-sample frames 0, 1, 2, 3 (W1 to a point = the mean
    absolute distance to it), in pairs, with a frame left over, and strided to at most max_groups."""
    from eval.gap_reference import own_frame_distances, own_frame_reference

    x, f = np.array([0.0, 1.0, 2.0, 3.0]), np.array([7, 8, 9, 10])
    np.testing.assert_allclose(own_frame_distances(x, f, 1), [2.0, 4 / 3, 4 / 3, 2.0])
    np.testing.assert_allclose(own_frame_distances(x, f, 2), [2.0, 2.0])  # {0, 1} vs {2, 3} and back
    # five frames in pairs: frame 4 is in no group and stays among the others ({0, 1} vs {2, 3, 4}: 3 - 0.5)
    np.testing.assert_allclose(own_frame_distances(np.arange(5.0), np.arange(5), 2), [2.5, 1.5])
    # samples of one frame are kept together, whatever their order
    np.testing.assert_allclose(own_frame_distances(np.array([0.0, 5.0, 1.0, 5.0]), np.array([0, 1, 0, 1]), 1),
                               [4.5, 4.5])
    assert len(own_frame_distances(np.arange(10.0), np.arange(10), 1, max_groups=3)) == 3  # groups 0, 4, 8
    assert own_frame_distances(x, f, 3).size == 0  # one group only: no yardstick
    ref = own_frame_reference(x, f, 1, w1(x, [1.5]))  # the real frame at 1.5: W1 1.0, every own frame farther
    assert ref == pytest.approx({"groups": 4, "frames_per_group": 1, "median": 5 / 3, "p10": 4 / 3,
                                 "p90": 2.0, "farther": 1.0})
    assert own_frame_reference(x, f, 1, 1.5)["farther"] == 0.5  # the two ends only
    assert own_frame_reference(x, f, 0, 1.0) is None and own_frame_reference(x, f, 1, float("nan")) is None
    assert own_frame_reference(x, f, 3, 1.0) is None
    with pytest.raises(ValueError, match="group_size must be >= 1"):
        own_frame_distances(x, f, 0)
    with pytest.raises(ValueError, match="4 samples but 3 frame ids"):
        own_frame_distances(x, f[:3], 1)


def test_depth_samples_carry_their_frame(tiny_dataset):
    """collect_statistics tags each depth sample with its depth frame (0, 1 in scene and image order): frame 0's
    are exactly what measuring the first frame alone gives."""
    from eval.gap_reference import DEPTH_STATISTICS

    full = collect_statistics(tiny_dataset, residuals=True)
    first = collect_statistics(tiny_dataset, residuals=True, max_frames=1)
    for k in DEPTH_STATISTICS:
        assert full.frame_of[k].shape == full.samples[k].shape, k
        assert set(full.frame_of[k].tolist()) == {0, 1}, k
        np.testing.assert_array_equal(full.samples[k][full.frame_of[k] == 0], first.samples[k], err_msg=k)
    assert not set(full.frame_of) - set(DEPTH_STATISTICS)


def test_gap_gives_the_depth_statistics_their_own_frames_against_one_real_frame(tiny_dataset, lmo_root, tmp_path,
                                                                               capsys):
    """Against LM-O's one depth frame, each depth statistic is also measured between the synthetic set's own
    frames: with two, both groups lie |v0 - v1| from the other (valid-depth fraction: one sample per frame)."""
    from posemodels.commands import main

    a = collect_statistics(tiny_dataset, residuals=False)
    assert main(["gap", str(tiny_dataset), str(lmo_root), "--out", str(tmp_path / "g"), "--no-residuals"]) == 0
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "g" / "gap.json").read_text())
    v = doc["statistics"]["valid_depth_fraction"]
    v0, v1 = a.samples["valid_depth_fraction"]
    own = v["own_frames"]
    assert own["groups"] == 2 and own["frames_per_group"] == 1
    assert own["median"] == pytest.approx(abs(v0 - v1)) and own["farther"] == float(abs(v0 - v1) > v["distance"])
    assert "own_frames" in doc["statistics"]["depth_in_boxes"]
    assert doc["statistics"]["depth_residual"].get("own_frames") is None  # skipped: no distance
    assert all("own_frames" not in s for k, s in doc["statistics"].items()
               if k not in ("valid_depth_fraction", "depth_in_boxes", "depth_residual", "off_surface_fraction"))
    assert "% farther" in out and any("against 1 real frame(s): 'own frames'" in n for n in doc["notes"])
    assert "share farther than the real" in (tmp_path / "g" / "report.html").read_text()
    # five or more real depth frames are data enough: no yardstick
    from eval.gap_reference import DEPTH_STATISTICS

    many = _stats_with(valid_depth_fraction=np.linspace(0.5, 0.9, 5))
    many.frame_of = {k: np.arange(len(many.samples[k])) for k in DEPTH_STATISTICS}
    assert "own_frames" not in compare(a, many)["valid_depth_fraction"]
