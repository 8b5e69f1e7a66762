"""The :class:`Detector` API: configuration, checkpoint I/O, detection and class probability maps."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from posemodels.detector.decoding import Detection, decode, resample_heatmap
from posemodels.detector.network import CenterNet, check_rgb, input_shape, normalise, resize_for_network
from posemodels.loop import check_finite_weights, read_torch_file
from posemodels.zoo_catalog import is_zoo_ref, read_card, zoo_path
from synth.errors import UserError

CHECKPOINT_NAME = "checkpoint.pt"  # the one checkpoint of runs made before the detector trained through posemodels.loop
CHECKPOINT_FORMAT = "sim2real-pose/centernet-detector/1"  # weights + config + metrics (Detector.save, old runs)
RUN_FORMAT = "sim2real-pose/centernet-detector-run/2"  # the above + the loop's state (RUN/last.pt, RUN/best.pt)
RUN_CHECKPOINTS = ("best.pt", "last.pt", CHECKPOINT_NAME)  # what Detector.load reads in a run folder, in this order


def is_detector_state(ck: object) -> bool:
    """Whether a loaded checkpoint dict is a detector's (:data:`CHECKPOINT_FORMAT` or :data:`RUN_FORMAT`)."""
    return isinstance(ck, dict) and ck.get("format") in (CHECKPOINT_FORMAT, RUN_FORMAT)


def is_detector_run(run: str | os.PathLike) -> bool:
    """Whether ``run`` (a run folder, a checkpoint file or ``zoo:NAME``) holds a detector rather than a pose model
    (what ``s2r predict`` dispatches on). False when there is no checkpoint (the caller's loader says why)."""
    if is_zoo_ref(run):
        try:
            return read_card(str(run)).get("pipeline") == "detector"
        except ValueError:
            return False
    p = Path(run)
    if p.is_dir():  # a pose run holds best.pt/last.pt too: look inside
        p = next((p / n for n in RUN_CHECKPOINTS if (p / n).is_file()), p / RUN_CHECKPOINTS[0])
    if not p.is_file():
        return False
    try:
        return is_detector_state(read_torch_file(p))
    except (UserError, OSError):  # not a checkpoint: the pose loader says so
        return False


@dataclass(frozen=True)
class DetectorConfig:
    """Network and input configuration stored in the checkpoint."""

    class_ids: tuple[int, ...]
    width: int = 16
    input_size: int = 320  # longer side of the network input, pixels
    seed: int = 0
    class_names: tuple[str, ...] = ()  # category detector: the category of each channel; () = obj_id classes

    def __post_init__(self) -> None:
        if not self.class_ids:
            raise UserError("class_ids must not be empty")
        if self.class_names and len(self.class_names) != len(self.class_ids):
            raise UserError(f"{len(self.class_names)} class_names for {len(self.class_ids)} class_ids")
        if self.width < 4:
            raise UserError(f"width must be >= 4, got {self.width}")
        input_shape(64, 64, self.input_size)  # validates input_size


class Detector:
    """A trained detector: network + class map. Thread-unsafe; runs on the device of its network."""

    def __init__(self, config: DetectorConfig, net: CenterNet | None = None, device: str = "cpu"):
        self.config = config
        self.class_ids: tuple[int, ...] = tuple(int(c) for c in config.class_ids)
        self.net = net if net is not None else CenterNet(len(self.class_ids), config.width)
        self.device = torch.device(device)
        self.net.to(self.device).eval()

    # -- I/O ------------------------------------------------------------------------------------
    def state(self, metrics: dict | None = None) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "config": {**asdict(self.config), "class_ids": list(self.class_ids),
                       "class_names": list(self.config.class_names)},
            "state_dict": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            "metrics": json.loads(json.dumps(metrics or {})),
        }

    def save(self, path: str | os.PathLike, metrics: dict | None = None) -> None:
        """Write the checkpoint atomically (temporary file, fsync, rename; as the pose training loop does)."""
        from posemodels.loop import atomic_torch_save

        atomic_torch_save(self.state(metrics), Path(path))

    @staticmethod
    def config_of(ck: dict) -> DetectorConfig:
        """The :class:`DetectorConfig` stored in checkpoint dict ``ck``."""
        cfg = dict(ck["config"])
        cfg["class_ids"] = tuple(int(c) for c in cfg["class_ids"])
        cfg["class_names"] = tuple(str(c) for c in cfg.get("class_names", ()))  # absent in obj_id checkpoints
        return DetectorConfig(**cfg)

    @staticmethod
    def checkpoint_path(run_dir: str | os.PathLike) -> Path:
        """The checkpoint file of a run folder (``best.pt``, else ``last.pt``, else ``checkpoint.pt``), of
        ``zoo:NAME`` (:mod:`posemodels.zoo`), or ``run_dir`` itself."""
        if is_zoo_ref(run_dir):
            return zoo_path(str(run_dir))
        p = Path(run_dir)
        if p.is_dir():
            return next((p / n for n in RUN_CHECKPOINTS if (p / n).is_file()), p / RUN_CHECKPOINTS[0])
        return p

    @classmethod
    def read_checkpoint(cls, run_dir: str | os.PathLike) -> dict:
        """The checkpoint dict of :meth:`checkpoint_path` (``torch.load(weights_only=True)``); ValueError when it
        is missing or not a detector's."""
        path = cls.checkpoint_path(run_dir)
        if not path.is_file():
            raise UserError(f"detector checkpoint not found: {path} (train one with train_detector / s2r train)")
        ck = read_torch_file(path)
        if not is_detector_state(ck) or not isinstance(ck.get("state_dict"), dict):
            raise UserError(f"{path} is not a detector checkpoint (expected format {CHECKPOINT_FORMAT!r} or "
                             f"{RUN_FORMAT!r})")
        check_finite_weights(ck["state_dict"], path)
        return ck

    @classmethod
    def load(cls, run_dir: str | os.PathLike, device: str = "cpu") -> Detector:
        """Load a detector: a checkpoint file, ``zoo:NAME`` (fp16/bf16 weights come back as fp32), or a run folder
        of :func:`train_detector` (its ``best.pt``, else ``last.pt``, else the ``checkpoint.pt`` of runs made
        before the detector trained through :mod:`posemodels.loop`)."""
        ck = cls.read_checkpoint(run_dir)
        config = cls.config_of(ck)
        net = CenterNet(len(config.class_ids), config.width)
        try:
            net.load_state_dict({k: (v.float() if v.is_floating_point() else v) for k, v in ck["state_dict"].items()})
        except RuntimeError as e:
            detail = next((ln.strip() for ln in str(e).splitlines()[1:] if ln.strip()), str(e))
            raise UserError(f"{cls.checkpoint_path(run_dir)}: the weights do not fit a width-{config.width} detector "
                            f"of {len(config.class_ids)} classes, as its config says ({detail[:300]})") from None
        return cls(config, net, device)

    # -- inference ------------------------------------------------------------------------------
    @torch.no_grad()
    def _forward(self, rgb: np.ndarray) -> tuple[dict[str, torch.Tensor], tuple[float, float]]:
        rgb = check_rgb(rgb)
        img, scale = resize_for_network(rgb, self.config.input_size)
        x = torch.from_numpy(normalise(img))[None].to(self.device)
        self.net.eval()
        out = self.net(x)
        return {"heat": torch.sigmoid(out["heat"][0]).cpu(), "size": out["size"][0].cpu(),
                "offset": out["offset"][0].cpu()}, scale

    def detect(
        self, rgb: np.ndarray, K: np.ndarray | None = None, score_thresh: float = 0.1, max_per_class: int = 1
    ) -> list[Detection]:
        """Detect objects in one image.

        Args:
            rgb: (H, W, 3) uint8 RGB image, any size.
            K: (3, 3) intrinsics; optional and unused (the detector works in pixels), checked when given.
            score_thresh: minimum heatmap peak.
            max_per_class: at most this many detections per object id.

        Returns:
            Detections in original image pixels, by decreasing score.
        """
        if K is not None and np.asarray(K).shape != (3, 3):
            raise UserError(f"K must be (3, 3), got shape {np.asarray(K).shape}")
        out, scale = self._forward(rgb)
        h, w = rgb.shape[:2]
        dets = decode(out["heat"], out["size"], out["offset"], scale, self.class_ids, (w, h), score_thresh,
                      max_per_class)
        if self.config.class_names:
            name = dict(zip(self.class_ids, self.config.class_names, strict=True))
            dets = [replace(d, category=name[d.obj_id]) for d in dets]
        return dets

    @property
    def class_by(self) -> str:
        """``'category'`` when the channels are categories (:attr:`DetectorConfig.class_names`), else ``'object'``
        (one channel per obj_id), the names of :attr:`posemodels.data.DataConfig.class_by`."""
        return "category" if self.config.class_names else "object"

    def heatmap(self, rgb: np.ndarray) -> np.ndarray:
        """Class probability maps (C, ceil(H/4), ceil(W/4)) float32 in [0, 1], channel order :attr:`class_ids`.

        Cell (row, col) holds the probability at original pixel (4 col + 2, 4 row + 2) (continuous
        coordinates), i.e. the centre of the original pixels [4 col, 4 col + 4) x [4 row, 4 row + 4).
        """
        out, scale = self._forward(rgb)
        h, w = rgb.shape[:2]
        return resample_heatmap(out["heat"], scale, (w, h))

