"""G2L-Net (thesis chapter 4; Chen et al., CVPR 2020): global to local 6D pose from a point cloud.

Global localisation happens in the data pipeline (:mod:`posemodels.data`: 2D box, then the 3D sphere
of one diameter around the back-projected class-map peak). This module holds the three networks:

- **Translation localisation** (4.3.2): a PointNet segments the sphere points (object / not); a tiny
  PointNet on the segmented points, centred on their mean ``T_bar``, regresses ``dT = T - T_bar``.
- **Rotation localisation** (4.3.3) on the segmented points centred at the estimated ``T``:
  block A predicts per-point unit vectors to the K keypoints (its hidden per-point features are the
  embedding vector features, EVF); block B takes EVF + A's vectors and regresses the K rotated
  keypoints ``R p_k`` (rotation by Kabsch at inference); block C, the rotation residual estimator
  (RRE), regresses ``R p_k - B`` and is trained online against B's current error (B detached).
- Loss eq. 4.6: ``L = L_tran + l1 L_seg + l2 L_A + l3 L_B + l4 L_C`` with the thesis weights
  ``(l1, l2, l3, l4) = (0.01, 1, 0.001, 0.001)``. The thesis does not give units; here ``L_tran`` is in
  metres and ``L_B``, ``L_C`` in millimetres (so that ``0.001 L_B`` is of the order of ``L_tran``).

Ablation switches (Table 4.1/4.2): ``sphere`` (the data crop), ``evf`` (False: block B sees plain
point features, no block A), ``rre`` (block C), ``keypoints`` (``bbx8``/``fps4``/``fps8``/``fps12``).
Width presets: ``'thesis'`` (Frustum-PointNets v1 widths: segmentation 64-64-64-128-1024 | 512-256-128-128,
T-Net 128-128-256 | 256-128; the thesis text gives no rotation-net widths, so the rotation net follows the
same PointNet pattern: 64-128-1024 | EVF 512-256-128, decoders B and C 256-512 | 512-256; N = 1024 points)
and ``'small'`` for CPU runs (about 1/20 of the parameters, N = 256; the benchmark ran with N = 128).

Inference is exact-rewritten for speed: every Linear+BatchNorm pair is folded into one affine map in
eval mode, and a global feature concatenated to every point is applied as a per-object bias
(``W [x; g] = W_x x + W_g g``), computed once per object. Training uses the same factorisation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from posemodels.data import KEYPOINT_SCHEMES, DataConfig, num_keypoints
from posemodels.kabsch import kabsch
from posemodels.layers import MLP, LinBN, masked_max, masked_mean, small_init  # noqa: F401  (LinBN: re-exported)
from synth.errors import UserError
from synth.units import MM_PER_M

WIDTHS = {
    "thesis": {
        "seg_point": (64, 64, 64, 128, 1024), "seg_local_at": 1, "seg_head": (512, 256, 128, 128),
        "tnet_point": (128, 128, 256), "tnet_head": (256, 128),
        "rot_point": (64, 128, 1024), "rot_local_at": 0, "rot_evf": (512, 256, 128),
        "rot_dec_point": (256, 512), "rot_dec_head": (512, 256),
        "num_points": 1024,
    },
    "small": {
        "seg_point": (32, 32, 64, 128), "seg_local_at": 1, "seg_head": (64, 64),
        "tnet_point": (32, 64, 128), "tnet_head": (128, 64),
        "rot_point": (32, 64, 128), "rot_local_at": 0, "rot_evf": (128, 64),
        "rot_dec_point": (64, 128), "rot_dec_head": (128, 64),
        "num_points": 256,
    },
}


@dataclass(frozen=True)
class G2LConfig:
    """Constructor arguments (stored in checkpoints).

    Attributes:
        num_classes: one-hot size C; num_keypoints: K (8 for ``bbx8``).
        width: ``'thesis'`` or ``'small'`` (CPU preset).
        sphere, evf, rre: ablation switches; keypoints: keypoint scheme of the data.
        lambdas: (l1, l2, l3, l4) of eq. 4.6.
        seg_threshold: object probability above which a point is segmented at inference.
    """

    num_classes: int = 8
    width: str = "thesis"
    sphere: bool = True
    evf: bool = True
    rre: bool = True
    keypoints: str = "bbx8"
    lambdas: tuple[float, float, float, float] = (0.01, 1.0, 0.001, 0.001)
    seg_threshold: float = 0.5

    def __post_init__(self) -> None:
        if self.width not in WIDTHS:
            raise UserError(f"g2l: width={self.width!r} not allowed; one of {sorted(WIDTHS)}")
        if not (isinstance(self.num_classes, int) and self.num_classes >= 1):
            raise UserError(f"g2l: num_classes={self.num_classes!r}: need an integer >= 1")
        if self.keypoints not in KEYPOINT_SCHEMES:
            raise UserError(f"g2l: keypoints={self.keypoints!r}: one of {', '.join(KEYPOINT_SCHEMES)}")
        if len(self.lambdas) != 4:
            raise UserError(f"g2l: lambdas must be 4 numbers (eq. 4.6), got {self.lambdas!r}")

    @property
    def num_keypoints(self) -> int:
        return num_keypoints(self.keypoints)


# ------------------------------------------------------------------ building blocks


class SegNet(nn.Module):
    """PointNet segmentation (Frustum-PointNets v1 instance segmentation): per-point object logit."""

    def __init__(self, C: int, w: dict) -> None:
        super().__init__()
        self.point = MLP(3, w["seg_point"])
        self.local_at = w["seg_local_at"]
        c_local = w["seg_point"][self.local_at]
        self.head = MLP(c_local, w["seg_head"], extra=w["seg_point"][-1] + C)
        self.out = LinBN(self.head.c_out, 1, bn=False, relu=False)

    def forward(self, pts: torch.Tensor, one_hot: torch.Tensor) -> torch.Tensor:
        feat, local = self.point(pts, keep=self.local_at)
        g = torch.cat([feat.amax(dim=1), one_hot], dim=1)
        return self.out(self.head(local, g))[..., 0]


class TNet(nn.Module):
    """Tiny PointNet regressing the residual ``T - mean(object points)`` (metres)."""

    def __init__(self, C: int, w: dict) -> None:
        super().__init__()
        self.point = MLP(3, w["tnet_point"])
        self.head = MLP(w["tnet_point"][-1] + C, w["tnet_head"])
        self.out = small_init(LinBN(self.head.c_out, 3, bn=False, relu=False))

    def forward(self, pts_c: torch.Tensor, mask: torch.Tensor | None, one_hot: torch.Tensor) -> torch.Tensor:
        g = masked_max(self.point(pts_c), mask)
        return self.out(self.head(torch.cat([g, one_hot], dim=1)))


class RotNet(nn.Module):
    """Rotation localisation: EVF extractor + block A (vectors), block B (keypoints), block C (residual)."""

    def __init__(self, C: int, K: int, w: dict, evf: bool, rre: bool) -> None:
        super().__init__()
        self.K, self.evf, self.rre = K, evf, rre
        self.point = MLP(3, w["rot_point"])
        self.local_at = w["rot_local_at"]
        self.feat = MLP(w["rot_point"][self.local_at], w["rot_evf"], extra=w["rot_point"][-1] + C)
        c_evf = self.feat.c_out
        self.block_a = LinBN(c_evf, 3 * K, bn=False, relu=False) if evf else None
        c_dec = c_evf + (3 * K if evf else 0)
        self.block_b = _Decoder(c_dec, C, 3 * K, w)
        self.block_c = _Decoder(c_dec, C, 3 * K, w) if rre else None

    def forward(self, pts_c: torch.Tensor, mask: torch.Tensor | None, one_hot: torch.Tensor) -> dict:
        feat, local = self.point(pts_c, keep=self.local_at)
        g = torch.cat([masked_max(feat, mask), one_hot], dim=1)
        evf = self.feat(local, g)
        out = {}
        if self.block_a is not None:
            v = self.block_a(evf).reshape(*evf.shape[:2], self.K, 3)
            out["vectors"] = F.normalize(v, dim=-1)
            dec_in = torch.cat([evf, out["vectors"].flatten(2)], dim=2)
        else:
            dec_in = evf
        out["kp_b"] = self.block_b(dec_in, mask, one_hot).reshape(-1, self.K, 3)
        if self.block_c is not None:
            out["kp_c"] = self.block_c(dec_in, mask, one_hot).reshape(-1, self.K, 3)
        return out


class _Decoder(nn.Module):
    """Point MLP -> masked max pool -> FC head -> ``c_out`` (keypoint coordinates, metres)."""

    def __init__(self, c_in: int, C: int, c_out: int, w: dict) -> None:
        super().__init__()
        self.point = MLP(c_in, w["rot_dec_point"])
        self.head = MLP(w["rot_dec_point"][-1] + C, w["rot_dec_head"])
        self.out = small_init(LinBN(self.head.c_out, c_out, bn=False, relu=False), 0.1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None, one_hot: torch.Tensor) -> torch.Tensor:
        g = masked_max(self.point(x), mask)
        return self.out(self.head(torch.cat([g, one_hot], dim=1)))


# ------------------------------------------------------------------ the pipeline


class G2LNet(nn.Module):
    """G2L-Net pose part (after the detector); implements :class:`posemodels.base.PoseModel`."""

    name = "g2l"

    def __init__(self, cfg: G2LConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w = WIDTHS[cfg.width]
        C, K = cfg.num_classes, cfg.num_keypoints
        self.seg = SegNet(C, w)
        self.tnet = TNet(C, w)
        self.rot = RotNet(C, K, w, cfg.evf, cfg.rre)

    def config(self) -> dict:
        d = asdict(self.cfg)
        d["lambdas"] = list(self.cfg.lambdas)
        return d

    def default_data_config(self) -> DataConfig:
        """Data cut for training (:func:`data_config_for`)."""
        return data_config_for(self.cfg)

    # --- forward pieces
    def _check(self, batch: dict) -> None:
        pts = batch["points"]
        if pts.dim() != 3 or pts.shape[-1] != 3:
            raise UserError(f"points must be (B, N, 3), got {tuple(pts.shape)}")
        if batch["one_hot"].shape != (pts.shape[0], self.cfg.num_classes):
            raise UserError(
                f"one_hot must be (B, {self.cfg.num_classes}) for this model, got {tuple(batch['one_hot'].shape)}"
            )
        if batch["keypoints"].shape[1] != self.cfg.num_keypoints:
            raise UserError(
                f"keypoints must be (B, {self.cfg.num_keypoints}, 3) ({self.cfg.keypoints}), "
                f"got {tuple(batch['keypoints'].shape)}"
            )

    def forward(self, batch: dict, seg_mask: torch.Tensor | None = None) -> dict:
        """All outputs; ``seg_mask`` (B, N) bool overrides the predicted segmentation (training: GT)."""
        self._check(batch)
        pts, one_hot = batch["points"], batch["one_hot"]
        centre = batch["center"][:, None, :]  # work relative to the sphere centre: well-scaled inputs
        x = pts - centre
        logits = self.seg(x, one_hot)
        mask = seg_mask if seg_mask is not None else torch.sigmoid(logits) > self.cfg.seg_threshold
        mean = masked_mean(x, mask)
        dT = self.tnet(x - mean[:, None], mask, one_hot)
        T_local = mean + dT
        T_used = T_local.detach() if self.training else T_local
        rot = self.rot(x - T_used[:, None], mask, one_hot)
        return {"seg_logits": logits, "mask": mask, "mean": mean + centre[:, 0], "dT": dT,
                "T": T_local + centre[:, 0], **rot}

    def _keypoints(self, out: dict) -> torch.Tensor:
        kp = out["kp_b"]
        if "kp_c" in out:
            kp = kp + out["kp_c"]
        return kp

    def loss(self, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        """Eq. 4.6 on a batch (GT segmentation drives the centroid and the rotation crop)."""
        gt_mask = batch["seg"] > 0.5
        out = self.forward(batch, seg_mask=gt_mask)
        valid = batch["valid"].float()
        wsum = valid.sum().clamp_min(1.0)
        R, t = batch["R"], batch["t"]
        l1, l2, l3, l4 = self.cfg.lambdas
        # segmentation: cross-entropy per point
        ce = F.binary_cross_entropy_with_logits(out["seg_logits"], batch["seg"], reduction="none").mean(1)
        l_seg = (ce * valid).sum() / wsum
        # translation residual (eq. 4.2), metres
        l_tran = ((out["T"] - t).norm(dim=1) * valid).sum() / wsum
        # rotated keypoints R S p_k (relative to t), S the symmetry closest to block B's output
        kp_gt = symmetric_keypoint_targets(batch["keypoints"], R, batch.get("sym_R"), out["kp_b"].detach())
        parts = {"seg": l_seg.item(), "tran": l_tran.item()}
        total = l_tran + l1 * l_seg
        objw = gt_mask.float() * valid[:, None]
        if "vectors" in out:  # block A (eq. 4.3) on object points
            v_gt = F.normalize(kp_gt[:, None, :, :] + t[:, None, None, :] - batch["points"][:, :, None, :], dim=-1)
            err = (out["vectors"] - v_gt).norm(dim=-1).mean(-1)  # (B, N)
            l_a = (err * objw).sum() / objw.sum().clamp_min(1.0)
            total = total + l2 * l_a
            parts["A"] = l_a.item()
        e_b = (kp_gt - out["kp_b"]) * MM_PER_M
        l_b = (e_b.norm(dim=-1).mean(-1) * valid).sum() / wsum  # eq. 4.4, mm
        total = total + l3 * l_b
        parts["B_mm"] = l_b.item()
        if "kp_c" in out:  # eq. 4.5: target is B's current error (online)
            target = e_b.detach()
            l_c = ((target - out["kp_c"] * MM_PER_M).norm(dim=-1).mean(-1) * valid).sum() / wsum
            total = total + l4 * l_c
            parts["C_mm"] = l_c.item()
        return total, parts

    @torch.no_grad()
    def estimate(self, batch: dict) -> dict[str, torch.Tensor]:
        """Inference: ``R`` (B, 3, 3) by Kabsch from canonical to predicted keypoints, ``t`` (B, 3) metres."""
        if batch["points"].shape[0] == 1 and not self.training:
            out = self._forward_single(batch)
        else:
            out = self.forward(batch)
        kp = self._keypoints(out)
        R, _ = kabsch(batch["keypoints"].to(kp.dtype), kp)
        return {"R": R, "t": out["T"], "seg": out["mask"]}

    def _forward_single(self, batch: dict) -> dict:
        """Batch of one in eval mode: the rotation/translation nets run on the segmented points only.

        Equal to :meth:`forward` (masked max pooling over the same points, fixed BN statistics).
        """
        out = self.forward_seg_only(batch)
        pts, one_hot, centre = batch["points"], batch["one_hot"], batch["center"][:, None, :]
        x = pts - centre
        mask = out["mask"]
        sel = x[0][mask[0]][None] if bool(mask.any()) else x
        mean = sel.mean(1)
        dT = self.tnet(sel - mean[:, None], None, one_hot)
        T_local = mean + dT
        rot = self.rot(sel - T_local[:, None], None, one_hot)
        return {**out, "T": T_local + centre[:, 0], **rot}

    def forward_seg_only(self, batch: dict) -> dict:
        self._check(batch)
        x = batch["points"] - batch["center"][:, None, :]
        logits = self.seg(x, batch["one_hot"])
        return {"seg_logits": logits, "mask": torch.sigmoid(logits) > self.cfg.seg_threshold}


def symmetric_keypoint_targets(
    kp: torch.Tensor, R: torch.Tensor, sym_R: torch.Tensor | None, pred: torch.Tensor
) -> torch.Tensor:
    """Keypoint targets ``R S p_k`` (B, K, 3) with the symmetry S (of ``sym_R`` (B, S, 3, 3)) nearest ``pred``."""
    if sym_R is None:
        return kp @ R.transpose(1, 2)
    RS = R[:, None] @ sym_R  # (B, S, 3, 3)
    cand = torch.einsum("bsij,bkj->bski", RS, kp)  # (B, S, K, 3)
    best = (cand - pred[:, None]).norm(dim=-1).mean(-1).argmin(dim=1)
    return cand[torch.arange(len(kp)), best]


def parse_config(config: dict) -> G2LConfig:
    """``G2LConfig(**config)`` from a JSON-ready dict (a checkpoint's, ``--set``'s); unknown keys refused."""
    config = dict(config)
    if "lambdas" in config:
        config["lambdas"] = tuple(float(x) for x in config["lambdas"])
    known = set(G2LConfig.__dataclass_fields__)
    unknown = sorted(set(config) - known)
    if unknown:
        raise UserError(f"g2l: unknown config keys {unknown}; allowed: {sorted(known)}")
    return G2LConfig(**config)


def data_config_for(cfg: G2LConfig) -> DataConfig:
    """Data cut for training: jittered boxes (Algorithm 1), sphere per the switch, N per the preset."""
    return DataConfig(num_points=WIDTHS[cfg.width]["num_points"], box_source="jitter", sphere=cfg.sphere,
                      keypoints=cfg.keypoints)


def default_data_config(config: dict) -> DataConfig:
    """Registry entry (:func:`posemodels.base.default_data_config`): the data cut of a model of ``config``."""
    return data_config_for(parse_config(config))


def build_model(config: dict) -> G2LNet:
    """Registry factory (:data:`posemodels.base.MODELS`): ``G2LNet(G2LConfig(**config))``."""
    return G2LNet(parse_config(config))
