"""Studies for any method: BOP results files (``--predictions``) and in-process estimators (``py:``) as models."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval.results import PoseEstimate, write_bop_results
from posemodels.commands import main
from synth.bop import BopDataset
from tests.eval.studies.study_data import camera_sweep

CAMERAS = ("linemod", "tudl", "ycbv_uw")
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """6 smoke scenes, 1 view each, at 160x120 under three cameras (one dataset, frames paired)."""
    return camera_sweep(tmp_path_factory.mktemp("sweep") / "ds", 6, CAMERAS)


@pytest.fixture(scope="module")
def asym_sweep(tmp_path_factory) -> Path:
    """The same sweep with the built-in objects that have no symmetry (duck, drill, bracket, mug)."""
    return camera_sweep(tmp_path_factory.mktemp("asym") / "ds", 6, CAMERAS, obj_ids=(5, 6, 7, 8))


def _value_of(root: Path) -> dict[tuple[int, int], str]:
    out = {}
    for path in sorted((root / "test").glob("*/scene_conditions.json")):
        for k, c in json.loads(path.read_text()).items():
            out[(int(path.parent.name), int(k))] = c["variation"]["value"]["preset"]
    return out


def gt_results(root: Path, planted: str | None = None, fraction: float = 0.4, shift: float = 0.3,
               seed: int = 0, asymmetric_only: bool = False) -> tuple[list[PoseEstimate], int, int]:
    """Estimates equal to the GT of every instance with visib_fract >= 0.1; at factor value ``planted`` a chosen
    ``fraction`` of them moved by ``shift`` x the object's diameter along x (``asymmetric_only``: chosen among the
    objects without symmetries, so that ADD-S cannot forgive the shift). Returns (estimates, moved, total at the
    planted value)."""
    ds = BopDataset(root)
    infos = ds.models_info()
    diam = {k: v.diameter for k, v in infos.items()}
    value = _value_of(root)
    rows, planted_rows = [], []
    for sid in ds.scene_ids("test"):
        scene = ds.scene("test", sid)
        for im_id in scene.image_ids:
            for k, g in enumerate(scene.gt[im_id]):
                if scene.gt_info[im_id][k].visib_fract < 0.1:
                    continue
                rows.append(PoseEstimate(sid, im_id, g.obj_id, 1.0, np.asarray(g.R), np.asarray(g.t), 0.01))
                if value[(sid, im_id)] == planted:
                    planted_rows.append(len(rows) - 1)
    rng = np.random.default_rng(seed)
    pool = [i for i in planted_rows if not (asymmetric_only and infos[rows[i].obj_id].is_symmetric)]
    n_moved = int(round(fraction * len(planted_rows)))
    assert n_moved <= len(pool), "not enough objects without symmetries to plant the drop"
    moved = rng.choice(pool, n_moved, replace=False) if planted else []
    for i in moved:
        e = rows[i]
        rows[i] = PoseEstimate(e.scene_id, e.im_id, e.obj_id, e.score, e.R,
                               e.t + np.array([shift * diam[e.obj_id], 0.0, 0.0]), e.time)
    return rows, len(moved), len(planted_rows)


def _study(sweep: Path, out: Path, *extra: str) -> dict:
    rc = main(["study", "intrinsics", "--data", str(sweep), "--out", str(out), "--no-control", "--n-boot", "300",
               *extra])
    assert rc == 0
    return json.loads((out / "results.json").read_text())


def test_a_planted_drop_is_found_where_planted_and_only_there(sweep, tmp_path):
    ests, moved, total = gt_results(sweep, planted="tudl")
    csv = tmp_path / "planted.csv"
    write_bop_results(csv, ests)
    res = _study(sweep, tmp_path / "study", "--predictions", f"mine={csv}", "--max-drop", "0.05")
    m = res["models"]["mine"]
    assert res["values"] == list(CAMERAS) and res["reference"] == "linemod"
    assert m["per_value"]["linemod"]["mean"] == 1.0 and m["per_value"]["ycbv_uw"]["mean"] == 1.0
    drop = m["paired"]["tudl"]
    assert drop["detected"] and not drop["claim_holds"]
    assert drop["lo"] <= 0.40 <= drop["hi"], (drop, moved, total)
    assert m["paired"]["ycbv_uw"]["claim_holds"] and not m["paired"]["ycbv_uw"]["detected"]
    html = (tmp_path / "study" / "report.html").read_text()
    verdict = html[html.index("id='verdict'"):html.index("</table>", html.index("id='verdict'"))]
    assert "drop detected" in verdict and "holds" in verdict and verdict.index("tudl") < verdict.index("ycbv_uw")


def test_a_planted_mssd_drop_is_found_where_planted_and_only_there(asym_sweep, tmp_path):
    # 0.6 x diameter is beyond every MSSD threshold (0.05-0.5 d): a moved instance scores 0, an exact one 1
    sweep = asym_sweep
    ests, moved, total = gt_results(sweep, planted="tudl", shift=0.6, asymmetric_only=True)
    csv = tmp_path / "planted.csv"
    write_bop_results(csv, ests)
    res = _study(sweep, tmp_path / "study", "--predictions", f"mine={csv}", "--metric", "mssd")
    m = res["models"]["mine"]
    assert res["metric"] == "mssd" and m["per_value"]["linemod"]["mean"] == 1.0
    drop = m["paired"]["tudl"]
    assert drop["detected"] and drop["lo"] <= 0.40 <= drop["hi"], (drop, moved, total)
    assert m["paired"]["ycbv_uw"]["claim_holds"] and m["paired"]["ycbv_uw"]["mean"] == 0.0


@pytest.mark.slow
def test_a_run_and_the_csv_s2r_predict_writes_for_it_give_the_same_numbers(sweep, tmp_path):
    a = _study(sweep, tmp_path / "a", "--model", "zoo:demo_g2l", "--threads", "1")
    csv = tmp_path / "g2l.csv"
    assert main(["predict", "zoo:demo_g2l", "--data", str(sweep), "--split", "test", "--out", str(csv)]) == 0
    b = _study(sweep, tmp_path / "b", "--predictions", f"zoo-demo_g2l={csv}")
    assert a["models"] == b["models"]
    assert a["values"] == b["values"] and a["reference"] == b["reference"]


@pytest.mark.slow
def test_an_in_process_estimator_runs_through_the_study(sweep, tmp_path):
    spec = f"py:{REPO / 'examples' / 'icp_estimator.py'}:make_estimator"
    res = _study(sweep, tmp_path / "s", "--model", spec)
    m = res["models"]["make_estimator"]
    assert set(m["per_value"]) == set(CAMERAS)
    csv = tmp_path / "s" / "predictions" / "make_estimator" / f"00_{sweep.name}.csv"
    assert csv.read_text().startswith("scene_id,im_id,obj_id,score,R,t,time")


def _bad(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize(("make", "expect"), [
    (lambda p: (p.with_suffix(".json").write_text("[]"), f"m={p.with_suffix('.json')}")[1], "unknown format '.json'"),
    (lambda p: f"just-a-path{p}", "expected NAME=PATH"),
    (lambda p: f"m={p.parent / 'missing.csv'}", "no such file"),
])
def test_bad_prediction_arguments_are_one_line_and_write_nothing(sweep, tmp_path, capsys, make, expect):
    out = tmp_path / "study"
    line = _bad(capsys, ["study", "intrinsics", "--data", str(sweep), "--out", str(out), "--predictions",
                         make(tmp_path / "r.csv")])
    assert expect in line and not out.exists()


def test_results_for_another_dataset_or_with_nan_are_refused(sweep, tmp_path, capsys):
    ests, _, _ = gt_results(sweep)
    other = [PoseEstimate(e.scene_id + 100, e.im_id, e.obj_id, e.score, e.R, e.t) for e in ests]
    write_bop_results(tmp_path / "other.csv", other)
    out = tmp_path / "study"
    line = _bad(capsys, ["study", "intrinsics", "--data", str(sweep), "--out", str(out), "--predictions",
                         f"m={tmp_path / 'other.csv'}"])
    assert "none of its" in line and "another dataset" in line and not out.exists()
    write_bop_results(tmp_path / "nan.csv", ests)
    text = (tmp_path / "nan.csv").read_text().splitlines()
    fields = text[1].split(",")
    fields[5] = "nan 0 500"
    (tmp_path / "nan.csv").write_text("\n".join([text[0], ",".join(fields), *text[2:]]) + "\n")
    line = _bad(capsys, ["study", "intrinsics", "--data", str(sweep), "--out", str(out), "--predictions",
                         f"m={tmp_path / 'nan.csv'}"])
    assert "nan.csv: row 2, field t" in line and "non-finite" in line and not out.exists()


def test_stray_rows_are_warned_about_and_refused_under_strict(sweep, tmp_path, capsys):
    ests, _, _ = gt_results(sweep)
    write_bop_results(tmp_path / "r.csv", ests + [PoseEstimate(999, 0, ests[0].obj_id, 1.0, ests[0].R, ests[0].t)])
    out = tmp_path / "strict"
    line = _bad(capsys, ["study", "intrinsics", "--data", str(sweep), "--out", str(out), "--strict",
                         "--predictions", f"m={tmp_path / 'r.csv'}"])
    assert "--strict" in line and "1 of" in line and "match no image" in line and not out.exists()
    _study(sweep, tmp_path / "lax", "--predictions", f"m={tmp_path / 'r.csv'}")
    assert "warning:" in capsys.readouterr().err


class _Raises:
    def estimate(self, frame):
        raise RuntimeError("model weights not found")


class _WrongShape:
    def estimate(self, frame):
        from eval.estimator import Estimate

        return [Estimate(int(frame.obj_ids[0]), np.eye(2), np.zeros(3))]


def make_raising():
    return _Raises()


def make_wrong_shape():
    return _WrongShape()


def make_broken_factory():
    raise ImportError("no module named 'my_network'")


@pytest.mark.parametrize(("factory", "expect"), [
    ("make_raising", "estimate(scene 0, image 0) raised RuntimeError: model weights not found"),
    ("make_wrong_shape", "R must have shape (3, 3)"),
    ("make_broken_factory", "make_broken_factory() raised ImportError"),
    ("no_such_factory", "has no callable 'no_such_factory'"),
])
def test_an_estimator_that_breaks_the_contract_is_one_line_naming_it(sweep, tmp_path, capsys, factory, expect):
    out = tmp_path / "study"
    spec = f"py:{Path(__file__)}:{factory}"
    line = _bad(capsys, ["study", "intrinsics", "--data", str(sweep), "--out", str(out), "--model", spec])
    assert spec in line and expect in line
    assert not (out / "results.json").exists()


@pytest.mark.slow
def test_sim2real_takes_one_methods_results_on_both_datasets(lmo_root, tmp_path, capsys):
    from synth.config import load_config
    from synth.generate import generate
    from synth.resources import resolve_config_path

    syn = tmp_path / "syn"
    path = resolve_config_path("lmo_real")
    cfg = load_config(path, overrides={"split": "test", "num_scenes": 1, "frames_per_scene": 1},
                      variables={"BOP_PATH": str(lmo_root.parent)})
    generate(cfg, syn, workers=1, config_dir=path.parent, progress=False)
    write_bop_results(tmp_path / "syn.csv", gt_results_plain(syn))
    write_bop_results(tmp_path / "real.csv", gt_results_plain(lmo_root))
    out = tmp_path / "s2r"
    assert main(["study", "sim2real", "--real", str(lmo_root), "--synthetic", str(syn), "--out", str(out),
                 "--predictions", f"gt={tmp_path / 'syn.csv'}", "--real-predictions", f"gt={tmp_path / 'real.csv'}",
                 "--n-boot", "200"]) == 0
    m = json.loads((out / "results.json").read_text())["models"]["gt"]
    assert m["per_value"]["synthetic"]["mean"] == 1.0 and m["per_value"]["real"]["mean"] == 1.0
    line = _bad(capsys, ["study", "sim2real", "--real", str(lmo_root), "--synthetic", str(syn), "--out",
                         str(tmp_path / "x"), "--predictions", f"gt={tmp_path / 'syn.csv'}"])
    assert "unpaired: ['gt']" in line


def gt_results_plain(root: Path) -> list[PoseEstimate]:
    """The GT of every instance of a dataset's test split as estimates (no variation records needed)."""
    ds = BopDataset(root)
    out = []
    for sid in ds.scene_ids("test"):
        scene = ds.scene("test", sid)
        out += [PoseEstimate(sid, im_id, g.obj_id, 1.0, np.asarray(g.R), np.asarray(g.t), 0.01)
                for im_id in scene.image_ids for g in scene.gt[im_id]]
    return out


@pytest.mark.slow
def test_the_verdict_table_renders_first_in_headless_chromium(sweep, tmp_path):
    import shutil
    import subprocess

    exe = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
    if exe is None:
        pytest.skip("headless Chromium not found on PATH (apt-get install chromium) to render report.html")
    ests, _, _ = gt_results(sweep, planted="tudl")
    write_bop_results(tmp_path / "p.csv", ests)
    _study(sweep, tmp_path / "s", "--predictions", f"mine={tmp_path / 'p.csv'}")
    page = (tmp_path / "s" / "report.html").as_uri()
    dom = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                          f"--user-data-dir={tmp_path / 'ud'}", "--dump-dom", page],
                         capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    html = dom.stdout
    first_table = html.index("<table")
    assert "id=\"verdict\"" in html[first_table:html.index(">", first_table)]  # the page opens with the verdict
    verdict = html[first_table:html.index("</table>", first_table)]
    assert "<td class=\"bad\">drop detected" in verdict and "<td class=\"ok\">holds" in verdict
