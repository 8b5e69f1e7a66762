"""Augmentation (random scale, crop, flip, photometric jitter, blur, sharpening, sensor noise, JPEG artefacts,
cut-out), its image cache, and training batches.

:class:`AugmentConfig` holds every knob with its documented default; :data:`AUGMENT_PRESETS` names two:

- ``'v1'``: the augmentation every run before the ``'real'`` preset was trained with (scale 0.6-1.5, crop, flip,
  brightness/contrast x0.6-1.4, saturation x0.5-1.5, channel gains +-15 %, Gaussian noise sigma <= 0.03);
  :func:`train_detector` with ``augment=True`` on a checkpoint made before presets existed resumes with it.
- ``'real'`` (the default): ``'v1'`` widened to the gaps measured between ``lmo_real`` frames and the 24 real
  LM-O frames at the network's input scale (docs/benchmarks/DETECTOR.md): the real frames have 2.5x the
  contrast, 8x the Laplacian energy and visible sensor noise where the renders have none; so contrast up to
  x2.5, gamma 0.7-1.5, saturation up to x1.8, Gaussian blur (defocus) or unsharp-mask sharpening, JPEG
  re-encoding at quality 30-90, and cut-out patches (occlusion by things the renders do not have).

Every random draw comes from the one ``np.random.Generator`` passed in; an operation whose probability is 0
draws nothing, so ``'v1'`` consumes the generator exactly as the code before presets did (same batches).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace

import cv2
import numpy as np
import torch

from posemodels.detector.frames import DetectorFrame
from posemodels.detector.network import STRIDE, check_rgb, input_shape, normalise, resize_for_network
from posemodels.detector.targets import encode_targets
from synth.errors import UserError

KEEP_FRACTION = 0.3  # a box keeps its label while >= this fraction of its area stays in the crop and uncovered


def _pair(name: str, v, lo: float, hi: float | None = None) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        raise UserError(f"augment {name}={v!r}: expected a pair [low, high]") from None
    if not (lo <= a <= b) or (hi is not None and b > hi):
        raise UserError(f"augment {name}={v!r}: need {lo} <= low <= high" + (f" <= {hi}" if hi is not None else ""))
    return (a, b)


@dataclass(frozen=True)
class AugmentConfig:
    """Training augmentation of the detector; ranges are ``(low, high)``, drawn uniformly.

    Geometry (one affine map for image and boxes, :func:`augment`): ``scale`` multiplies the plain network
    resize (log-uniform), random crop, horizontal flip with probability ``flip``.
    Cut-out (before the photometric steps, so patches are jittered too): with probability ``cutout_prob``,
    1..``cutout_max`` rectangles with sides ``cutout_size`` x the crop's height, filled with a random colour or
    noise; a box more than ``1 - KEEP_FRACTION`` covered loses its label (:func:`cutout`).
    Photometric, on [0, 1] floats: brightness gain, contrast about the mean, saturation about the grey,
    per-channel gains ``1 +- channel_gain``, gamma (``x ** g``; (1, 1) draws nothing); then, with
    probability ``blur_prob``, Gaussian blur of sigma ``blur_sigma`` crop pixels, else with probability
    ``sharpen_prob`` unsharp masking ``x + a (x - blur(x))`` with ``a`` in ``sharpen_amount``; Gaussian noise
    with sigma drawn from ``noise_sigma``; last, with probability ``jpeg_prob``, JPEG re-encoding at a quality
    in ``jpeg_quality``.
    """

    scale: tuple[float, float] = (0.6, 1.5)
    flip: float = 0.5
    brightness: tuple[float, float] = (0.6, 1.4)
    contrast: tuple[float, float] = (0.6, 2.5)
    saturation: tuple[float, float] = (0.5, 1.8)
    channel_gain: float = 0.15
    gamma: tuple[float, float] = (0.7, 1.5)
    blur_prob: float = 0.2
    blur_sigma: tuple[float, float] = (0.4, 1.5)
    sharpen_prob: float = 0.4
    sharpen_amount: tuple[float, float] = (0.3, 1.5)
    noise_sigma: tuple[float, float] = (0.0, 0.03)
    jpeg_prob: float = 0.3
    jpeg_quality: tuple[float, float] = (30.0, 90.0)
    cutout_prob: float = 0.5
    cutout_max: int = 3
    cutout_size: tuple[float, float] = (0.1, 0.4)

    def __post_init__(self) -> None:
        for name, lo, hi in (("scale", 1e-3, None), ("brightness", 0.0, None), ("contrast", 0.0, None),
                             ("saturation", 0.0, None), ("gamma", 1e-3, None), ("blur_sigma", 0.0, None),
                             ("sharpen_amount", 0.0, None), ("noise_sigma", 0.0, 1.0), ("jpeg_quality", 1.0, 100.0),
                             ("cutout_size", 0.0, 1.0)):
            object.__setattr__(self, name, _pair(name, getattr(self, name), lo, hi))
        for name in ("flip", "blur_prob", "sharpen_prob", "jpeg_prob", "cutout_prob"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not 0.0 <= v <= 1.0:
                raise UserError(f"augment {name}={v!r}: a probability in [0, 1]")
        if not 0.0 <= self.channel_gain < 1.0:
            raise UserError(f"augment channel_gain={self.channel_gain!r}: allowed [0, 1)")
        if not isinstance(self.cutout_max, int) or self.cutout_max < 1:
            raise UserError(f"augment cutout_max={self.cutout_max!r}: an integer >= 1")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


AUGMENT_PRESETS = {
    "v1": AugmentConfig(contrast=(0.6, 1.4), saturation=(0.5, 1.5), gamma=(1.0, 1.0), blur_prob=0.0,
                        sharpen_prob=0.0, jpeg_prob=0.0, cutout_prob=0.0),
    "real": AugmentConfig(),
}
DEFAULT_AUGMENT = "real"


def augment_config(spec) -> AugmentConfig | None:
    """The augmentation of ``train_detector(augment=spec)``: None for False (plain resize); a preset for True
    (:data:`DEFAULT_AUGMENT`) or a preset name; a dict overrides fields of ``spec.get('preset', 'real')``."""
    if spec is False or spec is None:
        return None
    if spec is True:
        return AUGMENT_PRESETS[DEFAULT_AUGMENT]
    if isinstance(spec, AugmentConfig):
        return spec
    if isinstance(spec, str):
        if spec not in AUGMENT_PRESETS:
            raise UserError(f"augment={spec!r}: allowed True, False, a dict of fields or one of "
                             f"{sorted(AUGMENT_PRESETS)}")
        return AUGMENT_PRESETS[spec]
    if isinstance(spec, dict):
        spec = dict(spec)
        base = augment_config(spec.pop("preset", DEFAULT_AUGMENT))
        allowed = {f.name for f in fields(AugmentConfig)}
        if unknown := sorted(set(spec) - allowed):
            raise UserError(f"augment: unknown field(s) {unknown}; allowed {sorted(allowed)}")
        return replace(base, **{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})
    raise UserError(f"augment={spec!r}: allowed True, False, a preset name {sorted(AUGMENT_PRESETS)} or a dict")


def _color_jitter(img: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig = AUGMENT_PRESETS["v1"]) -> np.ndarray:
    """(H, W, 3) float32 [0, 1] -> jittered copy: brightness, contrast, saturation, channel gains, gamma, blur or
    sharpening, noise (:class:`AugmentConfig`)."""
    x = img * rng.uniform(*cfg.brightness)
    m = x.mean()
    x = (x - m) * rng.uniform(*cfg.contrast) + m
    g = x.mean(axis=2, keepdims=True)
    x = (x - g) * rng.uniform(*cfg.saturation) + g
    x = x * rng.uniform(1 - cfg.channel_gain, 1 + cfg.channel_gain, size=3).astype(np.float32)
    if cfg.gamma != (1.0, 1.0):
        x = np.clip(x, 0.0, 1.0) ** np.float32(rng.uniform(*cfg.gamma))
    if cfg.blur_prob > 0 and rng.random() < cfg.blur_prob:
        x = cv2.GaussianBlur(x.astype(np.float32), (0, 0), float(rng.uniform(*cfg.blur_sigma)))
    elif cfg.sharpen_prob > 0 and rng.random() < cfg.sharpen_prob:
        x = x + np.float32(rng.uniform(*cfg.sharpen_amount)) * (x - cv2.GaussianBlur(x.astype(np.float32), (0, 0), 1.0))
    x = x + rng.normal(0.0, rng.uniform(*cfg.noise_sigma), size=x.shape).astype(np.float32)
    return np.clip(x, 0.0, 1.0).astype(np.float32)


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB through JPEG encoding and decoding at ``quality`` (1-100): block and ringing artefacts."""
    ok, buf = cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2.imencode('.jpg') failed")
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])


def cutout(
    img: np.ndarray, boxes: np.ndarray, rng: np.random.Generator, max_patches: int = 3,
    size: tuple[float, float] = (0.1, 0.4), keep_fraction: float = KEEP_FRACTION,
) -> tuple[np.ndarray, np.ndarray]:
    """Random erasing (Zhong et al., AAAI 2020; DeVries and Taylor 2017 "cut-out") with label bookkeeping.

    Args:
        img: (H, W, 3) uint8 image (a training crop).
        boxes: (N, 4) (x, y, w, h) pixels of ``img``.
        max_patches: 1..max_patches rectangles; sides ``size`` x H, anywhere (clipped to the image), each filled
            with a random colour (half of them) or uniform noise.
        keep_fraction: a box keeps its label while at least this fraction of its area is left uncovered.

    Returns:
        the erased copy (H, W, 3) uint8 and the (M,) indices of the boxes that keep their labels (those boxes are
        unchanged: the visible box of a partly covered object is not known without its mask).
    """
    h, w = img.shape[:2]
    out = img.copy()
    covered = np.zeros((h, w), bool)
    for _ in range(int(rng.integers(1, max_patches + 1))):
        ph, pw = (rng.uniform(*size, size=2) * h).astype(int) + 1
        y0, x0 = int(rng.integers(-ph // 2, h - ph // 2)), int(rng.integers(-pw // 2, w - pw // 2))
        ys, xs = slice(max(0, y0), min(h, y0 + ph)), slice(max(0, x0), min(w, x0 + pw))
        shape = out[ys, xs].shape
        if rng.random() < 0.5:
            out[ys, xs] = rng.integers(0, 256, size=3, dtype=np.uint8)
        else:
            out[ys, xs] = rng.integers(0, 256, size=shape, dtype=np.uint8)
        covered[ys, xs] = True
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    # covered pixels per box from the integral image over the pixels whose centres lie in the box
    ii = np.pad(covered.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    x0 = np.clip(np.ceil(boxes[:, 0] - 0.5), 0, w).astype(int)
    y0 = np.clip(np.ceil(boxes[:, 1] - 0.5), 0, h).astype(int)
    x1 = np.clip(np.ceil(boxes[:, 0] + boxes[:, 2] - 0.5), 0, w).astype(int)
    y1 = np.clip(np.ceil(boxes[:, 1] + boxes[:, 3] - 0.5), 0, h).astype(int)
    n_cov = ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0]
    n_all = np.maximum((x1 - x0) * (y1 - y0), 1)
    keep = np.nonzero(n_cov <= (1.0 - keep_fraction) * n_all)[0]
    return out, keep


def augment(
    img: np.ndarray,
    boxes: np.ndarray,
    out_wh: tuple[int, int],
    base_scale: tuple[float, float],
    rng: np.random.Generator,
    scale_range: tuple[float, float] = (0.6, 1.5),
    flip: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random scale, crop and horizontal flip of an original-size image and its boxes.

    The map from original continuous pixels ``u`` to crop pixels is ``u' = a (u - c) + W_out / 2`` per
    axis (``a`` negative when flipped), applied to the image with ``cv2.warpAffine`` (converted to its
    pixel-index convention) and to the box corners, so image and boxes stay consistent.

    Args:
        img: (H, W, 3) uint8 original image.
        boxes: (N, 4) (x, y, w, h) original pixels.
        out_wh: crop size (W_out, H_out).
        base_scale: (sx, sy) of the plain network resize; the random scale multiplies it.
        scale_range: the random scale's range (log-uniform).
        flip: probability of the horizontal flip.

    Returns:
        crop (H_out, W_out, 3) uint8, boxes (M, 4) in crop pixels clipped to it, and the (M,) indices of
        the kept input boxes (those keeping >= 30 % of their area and >= 2 px per side).
    """
    h, w = img.shape[:2]
    wo, ho = out_wh
    r = math.exp(rng.uniform(math.log(scale_range[0]), math.log(scale_range[1])))
    ax, ay = base_scale[0] * r, base_scale[1] * r
    # crop centre: anywhere that keeps the image overlapping the crop, with some margin
    span_x = abs(w - wo / ax) / 2 + 0.15 * w
    span_y = abs(h - ho / ay) / 2 + 0.15 * h
    cx = w / 2 + rng.uniform(-span_x, span_x)
    cy = h / 2 + rng.uniform(-span_y, span_y)
    if rng.random() < flip:
        ax = -ax
    bx, by = wo / 2 - ax * cx, ho / 2 - ay * cy
    M = np.array([[ax, 0.0, bx + 0.5 * ax - 0.5], [0.0, ay, by + 0.5 * ay - 0.5]])
    interp = cv2.INTER_AREA if abs(ax) < 1 else cv2.INTER_LINEAR
    if interp == cv2.INTER_AREA:  # warpAffine has no area filter: pre-shrink, then warp
        pre = cv2.resize(img, (max(1, round(w * abs(ax))), max(1, round(h * ay))), interpolation=cv2.INTER_AREA)
        px, py = pre.shape[1] / w, pre.shape[0] / h  # continuous coords scale exactly by these
        M = np.array([[ax / px, 0.0, bx + 0.5 * ax / px - 0.5], [0.0, ay / py, by + 0.5 * ay / py - 0.5]])
        src = pre
    else:
        src = img
    crop = cv2.warpAffine(src, M, (wo, ho), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=(124, 116, 104))
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    xs = np.stack([boxes[:, 0], boxes[:, 0] + boxes[:, 2]], 1) * ax + bx
    ys = np.stack([boxes[:, 1], boxes[:, 1] + boxes[:, 3]], 1) * ay + by
    x0, x1 = xs.min(1), xs.max(1)
    y0, y1 = ys.min(1), ys.max(1)
    area = (x1 - x0) * (y1 - y0)
    cx0, cx1 = np.clip(x0, 0, wo), np.clip(x1, 0, wo)
    cy0, cy1 = np.clip(y0, 0, ho), np.clip(y1, 0, ho)
    carea = (cx1 - cx0) * (cy1 - cy0)
    keep = np.nonzero((carea >= KEEP_FRACTION * np.maximum(area, 1e-9)) & (cx1 - cx0 >= 2) & (cy1 - cy0 >= 2))[0]
    out = np.stack([cx0, cy0, cx1 - cx0, cy1 - cy0], 1)[keep]
    return crop, out, keep


class ImageCache:
    def __init__(self, limit: int = 4000):
        self._d: dict[tuple[str, int], np.ndarray] = {}
        self._limit = limit

    def get(self, fr: DetectorFrame) -> np.ndarray:
        key = (str(fr.scene.path), fr.im_id)
        img = self._d.get(key)
        if img is None:
            img = check_rgb(fr.scene.rgb(fr.im_id))
            if len(self._d) < self._limit:
                self._d[key] = img
        return img



def augment_frame(
    img: np.ndarray, boxes: np.ndarray, crop_wh: tuple[int, int], base_scale: tuple[float, float],
    rng: np.random.Generator, cfg: AugmentConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One training sample: :func:`augment` (scale, crop, flip), :func:`cutout`, :func:`_color_jitter`, then
    :func:`jpeg`, as :class:`AugmentConfig` draws them.

    Returns:
        the crop (H_out, W_out, 3) float32 in [0, 1], its boxes (M, 4) in crop pixels, and the (M,) indices of
        the input boxes they come from.
    """
    crop, boxes, keep = augment(img, boxes, crop_wh, base_scale, rng, cfg.scale, cfg.flip)
    if cfg.cutout_prob > 0 and rng.random() < cfg.cutout_prob:
        crop, kept = cutout(crop, boxes, rng, cfg.cutout_max, cfg.cutout_size)
        boxes, keep = boxes[kept], keep[kept]
    x = _color_jitter(crop.astype(np.float32) / 255.0, rng, cfg)
    if cfg.jpeg_prob > 0 and rng.random() < cfg.jpeg_prob:
        q = int(round(rng.uniform(*cfg.jpeg_quality)))
        x = jpeg(np.round(x * 255.0).astype(np.uint8), q).astype(np.float32) / 255.0
    return x, boxes, keep


def make_batch(
    frames: Sequence[DetectorFrame],
    cache: ImageCache,
    crop_wh: tuple[int, int],
    input_size: int,
    num_classes: int,
    rng: np.random.Generator,
    augment_on: bool | AugmentConfig = True,
) -> dict[str, torch.Tensor]:
    """Stack images and targets of ``frames``: augmented crops of ``crop_wh`` (``augment_on`` an
    :class:`AugmentConfig`; True is the ``'v1'`` preset), or plain resizes (False)."""
    cfg = AUGMENT_PRESETS["v1"] if augment_on is True else (augment_on or None)
    imgs, heat, index, size, offset, mask = [], [], [], [], [], []
    wo, ho = crop_wh
    for fr in frames:
        img = cache.get(fr)
        h, w = img.shape[:2]
        w_in, h_in = input_shape(w, h, input_size)
        base = (w_in / w, h_in / h)
        if cfg is not None:
            x, boxes, keep = augment_frame(img, fr.boxes, crop_wh, base, rng, cfg)
        else:  # plain resize (frames of one batch must then share their size)
            crop, _ = resize_for_network(img, input_size)
            boxes = fr.boxes * np.array([base[0], base[1], base[0], base[1]])
            keep = np.arange(len(fr.boxes))
            x = crop.astype(np.float32) / 255.0
            wo, ho = w_in, h_in
        t = encode_targets(boxes, fr.class_index[keep], num_classes, (ho // STRIDE, wo // STRIDE))
        imgs.append(normalise(x))
        heat.append(t.heat)
        index.append(t.index)
        size.append(t.size)
        offset.append(t.offset)
        mask.append(t.mask)
    return {
        "image": torch.from_numpy(np.stack(imgs)),
        "heat": torch.from_numpy(np.stack(heat)),
        "index": torch.from_numpy(np.stack(index)),
        "size": torch.from_numpy(np.stack(size)),
        "offset": torch.from_numpy(np.stack(offset)),
        "mask": torch.from_numpy(np.stack(mask)),
    }
