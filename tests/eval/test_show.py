"""``s2r show``: GT outlines on the dataset's mask_visib boundaries, a moved estimate ranked first and drawn off,
the real LM-O slice (frames without depth), one self-contained folder that headless Chromium renders without
errors, the same page from 1 and 2 workers, and one-line UserErrors before anything is written."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from eval.overlays import draw_outline, outline, outline_distance
from eval.results import PoseEstimate, write_bop_results
from eval.silhouettes import Pose, SilhouetteRenderer
from posemodels.commands import main
from synth.bop import BopDataset
from tests.eval.studies.study_data import camera_sweep

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

MOVE_M = 0.05


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """2 smoke scenes at 160x120 under 2 cameras (a ``variations:`` set: 4 frames, paired by view)."""
    return camera_sweep(tmp_path_factory.mktemp("show") / "sweep", 2)


def _moved_results(root: Path, path: Path) -> tuple[int, int, int, int]:
    """A results CSV of the GT poses of ``root``'s test split, instance 0 of the first frame moved by 5 cm in x;
    returns that instance's (scene_id, im_id, gt index, obj_id)."""
    ds = BopDataset(root)
    ests, moved = [], None
    for sid in ds.scene_ids("test"):
        sc = ds.scene("test", sid)
        for im in sorted(sc.gt):
            for k, g in enumerate(sc.gt[im]):
                t = np.asarray(g.t, np.float64)
                if moved is None:
                    moved, t = (sid, im, k, g.obj_id), t + [MOVE_M, 0.0, 0.0]
                ests.append(PoseEstimate(sid, im, g.obj_id, 1.0, np.asarray(g.R), t, -1.0))
    write_bop_results(path, ests)
    return moved


def test_gt_outline_lies_on_the_mask_visib_boundary(sweep):
    ds = BopDataset(sweep)
    n = 0
    with SilhouetteRenderer(ds, "test") as sil:
        for sid in ds.scene_ids("test"):
            sc = ds.scene("test", sid)
            for im, gts in sc.gt.items():
                depth = sc.depth(im)
                masks = sil.visible([Pose(g.obj_id, g.R, g.t) for g in gts], sc.camera[im].K, depth.shape[1],
                                    depth.shape[0], depth)
                for k, m in enumerate(masks):
                    ref = sc.mask(im, k) > 0
                    if not ref.any():
                        continue
                    img = np.zeros((*m.shape, 3), np.uint8)
                    drawn = draw_outline(img, m, (0, 255, 0))  # the pixels the page paints
                    assert (drawn == outline(m)).all()
                    d = outline_distance(m, ref)
                    assert d <= 1.0, f"scene {sid} image {im} instance {k}: outline {d:.2f} px off mask_visib"
                    n += 1
    assert n >= 4


def test_outline_distance_is_the_offset_of_a_shifted_mask():
    a = np.zeros((40, 40), bool)
    a[10:20, 10:20] = True
    assert outline_distance(a, a) == 0.0
    assert outline_distance(a, np.roll(a, 3, axis=1)) == pytest.approx(56 / 36, abs=0.1)  # by hand: 56 px of 36
    assert np.isnan(outline_distance(np.zeros_like(a), a))


def _refs(html: str) -> list[str]:
    return re.findall(r"(?:src|href)='([^']*)'", html)


def test_show_page_of_a_variations_set_ranks_the_moved_object_first(sweep, tmp_path, capsys):
    csv = tmp_path / "moved.csv"
    sid, im, k, obj = _moved_results(sweep, csv)
    out = tmp_path / "show"
    assert main(["show", str(sweep), "--results", f"moved={csv}", "--worst", "1", "--out", str(out), "--quiet"]) == 0
    assert "wrote" in capsys.readouterr().out
    html = (out / "index.html").read_text()
    worst = html.split("worst instances of moved")[1].split("</table>")[0]
    rows = re.findall(r"<tr><td class=n>(\d+)</td><td><a href='#f-s(\d+)_i(\d+)'>.*?</a></td><td class=n>(\d+)</td>"
                      r"<td class=n>(\d+)</td>", worst)
    assert rows == [("1", f"{sid:06d}", f"{im:06d}", str(k), str(obj))]
    add_s, ok, mssd = re.search(r"<td class=n>([\d.]+)</td><td class=(pass|fail)>\w+</td><td class=n>([\d.]+)</td>",
                                worst).groups()
    # a 5 cm shift: ADD(-S) fails (ADD-S of a symmetric object is below the shift), MSSD about the shift
    assert ok == "fail" and 10 < float(add_s) <= 50.01 and 49 < float(mssd) < 52
    # the worst frame and its sibling under the other camera are shown, side by side on its page
    assert html.count("<section class=frame") == 2 and "The same view under each camera" in html
    for ref in _refs(html):  # one self-contained folder: no network, every picture beside the page
        assert not re.match(r"[a-z]+://", ref), ref
        assert ref.startswith("#") or (out / ref).is_file(), ref
    # the moved estimate's outline is off the GT's: rendered at both poses, compared as the page draws them
    ds = BopDataset(sweep)
    sc = ds.scene("test", sid)
    g, cam = sc.gt[im][k], sc.camera[im]
    w, h = sc.depth(im).shape[::-1]
    with SilhouetteRenderer(ds, "test") as sil:
        gt_m, est_m = sil.whole([Pose(obj, g.R, g.t), Pose(obj, g.R, np.asarray(g.t) + [MOVE_M, 0, 0])], cam.K, w, h)
    assert outline_distance(est_m, gt_m) > 3.0


def test_show_real_lmo_slice_frames_without_depth(lmo_root, tmp_path):
    out = tmp_path / "lmo"
    assert main(["show", str(lmo_root), "--frames", "3", "--objects", "1,5,6,8,9,10,11,12", "--min-visib", "0.1",
                 "--out", str(out), "--quiet"]) == 0
    html = (out / "index.html").read_text()
    assert html.count("<section class=frame") == 3
    imgs = sorted(p.name for p in (out / "img").iterdir())
    assert "s000002_i000003_depth.jpg" in imgs  # the one frame with depth
    assert "s000002_i000008_depth.jpg" not in imgs and "s000002_i000008_poses.jpg" in imgs
    assert "rendered from the meshes (the dataset has no mask_visib/)" in html


@pytest.mark.slow
def test_workers_give_the_same_page(sweep, tmp_path):
    for n in (1, 2):
        assert main(["show", str(sweep), "--workers", str(n), "--out", str(tmp_path / f"w{n}"), "--quiet"]) == 0
    a, b = tmp_path / "w1", tmp_path / "w2"
    assert (a / "index.html").read_text() == (b / "index.html").read_text()
    files = sorted(p.name for p in (a / "img").iterdir())
    assert files == sorted(p.name for p in (b / "img").iterdir()) and len(files) >= 4 * 4
    assert all((a / "img" / f).read_bytes() == (b / "img" / f).read_bytes() for f in files)


def _chromium() -> str | None:
    return next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")) if p), None)


# Loaded after the page: every picture of the shown section must have decoded; Chromium logs console lines.
_CHECK = """<script>window.addEventListener('load', () => {
  const imgs = [...document.querySelectorAll('img')].filter(i => i.offsetParent !== null);
  const bad = imgs.filter(i => !i.complete || i.naturalWidth === 0).map(i => i.src);
  if (bad.length) console.error('broken images: ' + bad.join(' '));
  console.log('s2r-show-check ' + imgs.length + ' images');
});</script>"""


@pytest.mark.slow
def test_page_renders_in_headless_chromium_without_errors(sweep, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("headless Chromium not found on PATH (apt-get install chromium) to load the page")
    out = tmp_path / "show"
    assert main(["show", str(sweep), "--out", str(out), "--quiet"]) == 0
    page = (out / "index.html").read_text()
    assert "<script" not in page  # the page itself runs no script: the check below is the test's
    check = out / "check.html"
    check.write_text(page.replace(" loading=lazy", "").replace("</body>", _CHECK + "</body>"))
    first = re.search(r"<section class=frame id='([^']+)'", page).group(1)
    with tempfile.TemporaryDirectory() as profile:
        args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0", "--window-size=1200,900"]
        for url in (check.as_uri(), f"{check.as_uri()}#{first}"):
            res = subprocess.run([*args, "--dump-dom", url], capture_output=True, text=True, timeout=120)
            assert res.returncode == 0, res.stderr[-2000:]
            console = [ln for ln in res.stderr.splitlines() if ":CONSOLE" in ln]
            assert any("s2r-show-check" in ln for ln in console), res.stderr[-2000:]
            n = int(re.search(r"s2r-show-check (\d+) images", "\n".join(console)).group(1))
            assert n >= (4 if url.endswith(first) else 3)  # the frame's panels, or the index's thumbnails
            errors = [ln for ln in console if "s2r-show-check" not in ln]
            assert not errors, errors
            assert "s2r show" in res.stdout


@pytest.mark.parametrize("args, message", [
    (["DATASET_MISSING"], "dataset folder not found"),
    (["{sweep}", "--split", "val"], "split 'val' not found"),
    (["{sweep}", "--objects", "1,x"], "--objects '1,x': expected comma-separated integer obj_ids"),
    (["{sweep}", "--objects", "99"], "--objects: obj_id [99] not in"),
    (["{sweep}", "--worst", "3"], "--worst needs --results"),
    (["{sweep}", "--results", "bad={bad}"], "bad.csv"),
    (["{sweep}", "--results", "=x.csv"], "--results '=x.csv': expected NAME=CSV"),
    (["{sweep}", "--results", "a={unknown}"], "obj_id [77] not in the dataset's models_info.json"),
])
def test_bad_input_is_one_user_error_and_writes_nothing(sweep, tmp_path, capsys, args, message):
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1.0,1 0 0 0 1 0 0 0,0 0 500,-1\n")
    unknown = tmp_path / "unknown.csv"
    write_bop_results(unknown, [PoseEstimate(0, 0, 77, 1.0, np.eye(3), np.array([0, 0, 0.5]), -1.0)])
    out = tmp_path / "out"
    argv = [a.format(sweep=sweep, bad=bad, unknown=unknown) for a in args]
    assert main(["show", *argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("s2r show: error: ") and message in err[0], err
    assert not out.exists()


def test_results_warnings_are_printed_and_on_the_page(sweep, tmp_path, capsys):
    csv = tmp_path / "stray.csv"
    write_bop_results(csv, [PoseEstimate(99, 0, 1, 1.0, np.eye(3), np.array([0, 0, 0.5]), -1.0)])
    out = tmp_path / "show"
    assert main(["show", str(sweep), "--results", f"stray={csv}", "--frames", "1", "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("s2r show: warning: ") and "stray.csv" in err
    html = (out / "index.html").read_text()
    assert "warning: " in html and html.count("<section class=frame") == 2  # frame 1 and its sibling view


def test_study_report_names_a_show_command_that_runs(sweep, tmp_path, capsys):
    import shlex

    from eval.results import read_bop_results
    from eval.studies.conditions import read_variation_conditions
    from eval.studies.report import show_commands

    csv = tmp_path / "moved.csv"
    _moved_results(sweep, csv)
    (line,) = show_commands(tmp_path / "study", read_variation_conditions(sweep), {"m": {sweep: read_bop_results(csv)}})
    cmd = shlex.split(line.split(": ", 1)[1])
    assert cmd[:2] == ["s2r", "show"] and "--worst" in cmd
    assert main([*cmd[1:], "--quiet"]) == 0
    assert (tmp_path / "study" / "show_0" / "index.html").is_file()
