"""Sample cache: cached samples are bitwise the uncached ones, the key follows the dataset and the box reach,
interrupted or corrupt caches are never used, and fixed-seed training is unchanged by the cache."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from posemodels.data import DataConfig, PosePointDataset, box_reach, box_reach_window, box_window, jitter_box
from posemodels.sample_cache import SampleCache, dataset_cache_dir
from posemodels.train import TrainConfig, train

JITTER = DataConfig(num_points=64, box_source="jitter")


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and a[k].numpy().tobytes() == b[k].numpy().tobytes()
        for k in a)


def _caches(cache_dir: Path, root: Path) -> list[Path]:
    base = dataset_cache_dir(cache_dir, root)
    return sorted(p for p in base.glob("train-*")) if base.is_dir() else []


class _Log(logging.Handler):
    """What posemodels.sample_cache logs (a cache built, used, removed)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())

    def __iter__(self):
        return iter(self.messages)

    def built(self) -> int:
        return sum("built" in m for m in self.messages)


@pytest.fixture()
def log():
    handler, logger = _Log(), logging.getLogger("posemodels.sample_cache")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    yield handler
    logger.removeHandler(handler)
    logger.setLevel(level)


@pytest.mark.parametrize("cfg", [
    JITTER,
    DataConfig(num_points=64, box_source="gt"),
    DataConfig(num_points=500, box_source="jitter", sphere=False, min_visib_fract=0.0),
    # wide jitter: boxes clipped at the image borders, the cached windows too
    DataConfig(num_points=64, box_source="jitter", jitter_shift=0.6, jitter_scale=(0.3, 2.5)),
], ids=["jitter", "gt", "jitter-nosphere", "jitter-wide"])
def test_cached_samples_are_bitwise_the_uncached_ones(smoke_root, tmp_path, cfg):
    plain = PosePointDataset(smoke_root, "train", cfg, seed=7)
    cached = PosePointDataset(smoke_root, "train", cfg, seed=7, cache_dir=tmp_path)
    assert cached.cache is not None and len(cached) == len(plain) >= 5
    for epoch in (0, 3):
        plain.set_epoch(epoch)
        cached.set_epoch(epoch)
        for i in range(len(plain)):
            assert _same(plain[i], cached[i]), (epoch, i)
    assert cached.cache_fallbacks == 0  # every jittered box stayed inside its cached window
    # DataLoader workers map the cache themselves and give the same samples
    loader = torch.utils.data.DataLoader(cached, batch_size=len(cached), num_workers=1)
    batch = next(iter(loader))
    assert torch.equal(batch["points"], torch.stack([plain[i]["points"] for i in range(len(plain))]))
    import pickle  # spawned workers get the cache's paths and index, not a copy of its maps

    assert pickle.loads(pickle.dumps(cached.cache))._depth is None


def _check_equal(root: Path, split: str, cfg: DataConfig, cache_dir: Path) -> None:
    plain = PosePointDataset(root, split, cfg, seed=2)
    cached = PosePointDataset(root, split, cfg, seed=2, cache_dir=cache_dir)
    assert cached.cache is not None and len(plain) == len(cached)
    for i in range(len(plain)):
        assert _same(plain[i], cached[i]), (root, i)


def test_cached_samples_equal_in_category_mode(category_data, tmp_path):
    """FS-Net's classes: categories of ``models_meta.json``."""
    _check_equal(category_data[1], "train", DataConfig(num_points=128, box_source="jitter", class_by="category"),
                 tmp_path)


@pytest.mark.slow
def test_cached_samples_equal_on_real_lmo(lmo_root, tmp_path):
    """Real data: labels from the posed meshes (:func:`synth.labels.label_points`), computed once at the build."""
    _check_equal(lmo_root, "test", DataConfig(num_points=256, box_source="jitter", min_visib_fract=0.5), tmp_path)


def test_reach_window_holds_every_jittered_box():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        w, h = rng.integers(2, 160), rng.integers(2, 120)
        box = np.array([rng.uniform(-5, 160 - w / 2), rng.uniform(-5, 120 - h / 2), w, h], dtype=np.float64)
        cfg = DataConfig(box_source="jitter", jitter_shift=rng.uniform(0, 0.9),
                         jitter_scale=(0.2, float(rng.uniform(0.2, 3.0))))
        x0, y0, x1, y1 = box_reach_window(box, box_reach(cfg), 160, 120)
        gx0, gy0, gx1, gy1 = box_window(box, 160, 120)
        assert x0 <= gx0 and y0 <= gy0 and gx1 <= x1 and gy1 <= y1
        a0, b0, a1, b1 = box_window(jitter_box(box, rng, 160, 120, cfg.jitter_shift, cfg.jitter_scale), 160, 120)
        assert x0 <= a0 and y0 <= b0 and a1 <= x1 and b1 <= y1


def test_online_fields_reuse_the_cache_and_content_fields_rebuild_it(smoke_root, tmp_path, log):
    first = PosePointDataset(smoke_root, "train", JITTER, cache_dir=tmp_path).cache.path
    assert log.built() == 1 and _caches(tmp_path, smoke_root) == [first]
    # fields applied online: same cache, nothing built
    for online in (dict(num_points=200), dict(sphere=False), dict(sphere_radius=0.5), dict(keypoints="fps8"),
                   dict(min_visib_fract=0.5), dict(num_model_points=64), dict(jitter_scale=(0.5, 1.2)),
                   dict(box_source="gt"), dict(jitter_shift=0.05)):
        ds = PosePointDataset(smoke_root, "train", JITTER.replace(**online), cache_dir=tmp_path)
        assert ds.cache.path == first and log.built() == 1, online
    # a wider reach changes what is stored: rebuilt, and the narrower cache it supersedes is removed
    wide = PosePointDataset(smoke_root, "train", JITTER.replace(jitter_scale=(0.85, 2.0)), cache_dir=tmp_path)
    assert log.built() == 2 and wide.cache.path != first and _caches(tmp_path, smoke_root) == [wide.cache.path]
    assert wide.cache.reach == pytest.approx(0.15 + 1.0)
    # detector boxes can lie anywhere: never cached
    assert box_reach(DataConfig(box_source="detector", detector_run="x")) is None


def test_a_changed_dataset_rebuilds_the_cache(smoke_root, tmp_path, log):
    root = tmp_path / "ds"
    shutil.copytree(smoke_root, root)
    cache_dir = tmp_path / "cache"
    a = PosePointDataset(root, "train", JITTER, seed=1, cache_dir=cache_dir).cache.path
    man = json.loads((root / "manifest.json").read_text())
    man["note"] = "edited"
    (root / "manifest.json").write_text(json.dumps(man))
    b = PosePointDataset(root, "train", JITTER, seed=1, cache_dir=cache_dir)
    assert log.built() == 2 and b.cache.path != a and _caches(cache_dir, root) == [b.cache.path]
    # a new depth image (another size/mtime): rebuilt, and the samples follow the new depth
    depth = sorted((root / "train").glob("*/depth/*.png"))[0]
    import cv2

    d = cv2.imread(str(depth), cv2.IMREAD_ANYDEPTH)
    cv2.imwrite(str(depth), (d.astype(np.float64) * 1.01).astype(np.uint16))
    c = PosePointDataset(root, "train", JITTER, seed=1, cache_dir=cache_dir)
    assert log.built() == 3 and c.cache.path not in (a, b.cache.path)
    plain = PosePointDataset(root, "train", JITTER, seed=1)
    assert all(_same(plain[i], c[i]) for i in range(len(plain)))


def test_corrupt_and_interrupted_caches_are_never_used(smoke_root, tmp_path, log):
    path = PosePointDataset(smoke_root, "train", JITTER, cache_dir=tmp_path).cache.path
    # a build killed midway leaves only a temporary folder, which is not read and is removed by the next build
    dead = path.parent / ".tmp-train-0123456789abcdef-999999999"
    dead.mkdir()
    (dead / "depth.bin").write_bytes(b"\0" * 10)
    mine = path.parent / ".tmp-notes"  # not a name build_cache gives: someone else's, it stays
    mine.mkdir()
    other = path.parent / "train-notes"  # nor is this (nor a cache of split 'train-x'): not train's, it stays
    (other / "a").mkdir(parents=True)
    ds = PosePointDataset(smoke_root, "train", JITTER, cache_dir=tmp_path)
    assert ds.cache.path == path and log.built() == 1
    # a truncated file: reported, removed and rebuilt
    with open(path / "depth.bin", "r+b") as f:
        f.truncate(100)
    with pytest.raises(ValueError, match="depth.bin has 100 bytes"):
        SampleCache(path)
    plain = PosePointDataset(smoke_root, "train", JITTER)
    ds = PosePointDataset(smoke_root, "train", JITTER, cache_dir=tmp_path)
    assert log.built() == 2 and any("removing it" in m for m in log) and not dead.exists() and mine.is_dir()
    assert (other / "a").is_dir()
    assert all(_same(plain[i], ds[i]) for i in range(len(plain)))
    # no index (e.g. deleted by hand): rebuilt
    (ds.cache.path / "index.json").unlink()
    ds = PosePointDataset(smoke_root, "train", JITTER, cache_dir=tmp_path)
    assert log.built() == 3 and (ds.cache.path / "index.json").is_file()


def test_an_unwritable_cache_folder_is_refused_clearly(smoke_root, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match=r"sample cache: cannot write .* pass --cache-dir .* or --no-cache"):
        PosePointDataset(smoke_root, "train", JITTER, cache_dir=blocker)


def test_a_read_only_cache_is_used_without_writing(smoke_root, tmp_path):
    path = PosePointDataset(smoke_root, "train", JITTER, cache_dir=tmp_path).cache.path
    before = {p: p.stat().st_mtime_ns for p in path.parent.rglob("*")}
    ds = PosePointDataset(smoke_root, "train", JITTER, cache_dir=tmp_path)
    ds[0]
    assert ds.cache.path == path and {p: p.stat().st_mtime_ns for p in path.parent.rglob("*")} == before
    assert not ds.cache.region(0, 0, 0).depth.flags.writeable


def test_fixed_seed_training_is_the_same_with_and_without_the_cache(smoke_root, tmp_path):
    runs = []
    for cache_dir in (None, tmp_path / "cache"):
        res = train("g2l", smoke_root, tmp_path / f"run_{cache_dir is not None}", model_config={"width": "small"},
                    data_config=JITTER, progress=False, cache_dir=cache_dir, seed=3,
                    train_config=TrainConfig(epochs=2, batch_size=4, lr=3e-3, threads=1, precision="fp32"))
        runs.append(res)
    losses = [[{k: v for k, v in h.items() if k != "seconds"} for h in r.history] for r in runs]
    assert losses[0] == losses[1] and len(losses[0]) == 2
    sa, sb = runs[0].model.state_dict(), runs[1].model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert _caches(tmp_path / "cache", smoke_root)  # the run did read a cache


def test_cli_train_caches_by_default_and_takes_no_cache(smoke_root, tmp_path, capsys, sample_cache_dir):
    from posemodels.commands import main

    base = ["train", "g2l", "--data", str(smoke_root), "--epochs", "1", "--batch-size", "4", "--threads", "1",
            "--quiet", "--set", "width=small", "--data-set", "num_points=32", "--precision", "fp32"]
    assert main([*base, "--out", str(tmp_path / "a"), "--cache-dir", str(tmp_path / "c")]) == 0
    assert _caches(tmp_path / "c", smoke_root) and "sample cache: built" in capsys.readouterr().out
    assert main([*base, "--out", str(tmp_path / "b")]) == 0  # default: $S2R_CACHE_DIR (the tests' session folder)
    assert _caches(sample_cache_dir, smoke_root) and "sample cache" in capsys.readouterr().out
    assert main([*base, "--out", str(tmp_path / "n"), "--no-cache"]) == 0
    assert "sample cache" not in capsys.readouterr().out
    assert main([*base, "--out", str(tmp_path / "x"), "--no-cache", "--cache-dir", str(tmp_path)]) == 2
    assert "--cache-dir and --no-cache contradict" in capsys.readouterr().err
    assert main(["train", "detector", "--data", str(smoke_root), "--out", str(tmp_path / "d"), "--no-cache"]) == 2
    assert "--cache/--no-cache" in capsys.readouterr().err
