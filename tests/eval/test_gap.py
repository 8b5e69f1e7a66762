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

from eval.gap import STATISTICS, collect_statistics, compare, gap, w1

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
