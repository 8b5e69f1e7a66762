"""PointPoseNet (thesis chapter 3; Chen et al. 2020): point-wise unit vectors to 3D keypoints, voted into a pose.

The 2D box crop happens in the data pipeline (:mod:`posemodels.data`, no 3D sphere: the whole box region). This
module holds the network and calls :mod:`posemodels.voting` at inference:

- **Network** (3.3.2, 3.4.1): PointNet segmentation architecture without the T-nets (they would remove the
  viewpoint), with the class one-hot appended to the global feature; two per-point heads: segmentation logits
  (object / background, cross-entropy) and K keypoint vectors ``v_k(p) = (p_k - p) / |p_k - p|`` (eq. 3.1), or the
  displacements ``p_k - p`` (``target="displacement"``, Table 3.2; loss in units of the object diameter).
- **Loss** eq. 3.4 (mean over object points and keypoints of ``|v~ - v|_2``) plus the segmentation cross-entropy.
  For objects with declared symmetries the vector loss takes the minimum over the symmetries (``sym_R``).
- **Inference**: segmented points (deduplicated: the data pipeline repeats points of small crops), then voting:
  N point pairs -> keypoint hypotheses (line midpoints, eq. 3.2 weights) -> Kabsch pose hypotheses -> selection
  (eq. 3.3 with pre-emptive RANSAC on a distance field of the model, or MEA / OPT; Table 3.1).

Inputs of the segmentation trunk are centred on the per-axis median of the crop points (a translation only:
directions and displacements do not change, and no ground truth is used). The vectors come from a second PointNet
trunk on the object points only (``vector_input='object'``): ground-truth labels in training, the predicted
segmentation at inference, centred on their per-axis median, global feature max-pooled over them. That is the
input G2L-Net's block A has (thesis 4.3.3, where the segmented points are moved "to local canonical space" because
PointNet is sensitive to point shift). Chapter 3 does not say how the points are centred or pooled; this is a
departure from a single network read literally.

Why (issue 17), measured on 147 training samples of LM-O driller (one object), 400 steps of batch 16, held-out
eq. 3.4 on 18 test samples: vectors from the segmentation trunk (``vector_input='crop'``, the first version), whose
global feature is a max over the whole box crop, background and occluders included, and where each point's vectors
also depend on where the object sits in the crop: 0.92 (training 0.53: it memorises). From the object trunk: 0.59
(G2L-Net's block A in the same probe: 0.56).

Width presets (each trunk): ``'thesis'`` (PointNet segmentation widths 64-64 | 64-128-1024, head 512-256-128),
``'medium'`` (64-64 | 64-128-512, head 256-128) and ``'small'`` for CPU runs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import torch
import torch.nn.functional as F
from torch import nn

from posemodels.data import KEYPOINT_SCHEMES, DataConfig, num_keypoints
from posemodels.layers import linear_bn_layers, masked_max, run_linear_bn
from posemodels.voting import DistanceField, VotingParams, merge_voting, vote_pose
from synth.errors import UserError

TARGETS = ("unit", "displacement")
VECTOR_INPUTS = ("object", "crop")

WIDTHS = {
    # local: point MLP up to the local feature; glob: on to the global feature; head: per-point trunk;
    # branch: one hidden layer per output head (segmentation, vectors)
    "thesis": {"local": (64, 64), "glob": (64, 128, 1024), "head": (512, 256), "branch": 128, "num_points": 1024},
    "small": {"local": (32, 32), "glob": (64, 256), "head": (128,), "branch": 64, "num_points": 512},
    # between the two for CPU runs: the thesis' local widths and head depth, a 512-d global feature
    "medium": {"local": (64, 64), "glob": (64, 128, 512), "head": (256, 128), "branch": 128, "num_points": 512},
}


@dataclass(frozen=True)
class PointPoseNetConfig:
    """Constructor arguments (stored in checkpoints).

    Attributes:
        num_classes: one-hot size C. keypoints: scheme of the data (``bbx8``, ``fps4``, ``fps8``, ``fps12``).
        width: ``'thesis'``, ``'medium'`` or ``'small'``.
        target: ``'unit'`` (eq. 3.1) or ``'displacement'`` (Table 3.2).
        vector_input: what the vector head sees. ``'object'`` (default): a second PointNet trunk on the object
            points (ground-truth labels in training, the predicted segmentation at inference), centred on their
            per-axis median, global feature max-pooled over them only. ``'crop'``: the first version (issue 17),
            vectors from the segmentation trunk, whose global feature is pooled over the whole box crop
            (background included) centred on the crop median; it memorises but generalises poorly (module docstring).
        voting: :class:`posemodels.voting.VotingParams` fields (hypotheses, thresholds, selection).
        field_resolution: voxels along the longest side of each model's distance field.
        min_object_points: below this many segmented points, the most object-like points are used instead.
        seed: seed of the voting generator (each object is voted with a fresh generator from it).
    """

    num_classes: int = 8
    keypoints: str = "bbx8"
    width: str = "thesis"
    target: str = "unit"
    vector_weight: float = 1.0
    vector_input: str = "object"
    voting: dict = field(default_factory=dict)
    field_resolution: int = 64
    min_object_points: int = 8
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(key: str, allowed: str) -> None:
            raise UserError(f"pointposenet: {key}={getattr(self, key)!r} not allowed; {allowed}")

        if not (isinstance(self.num_classes, int) and self.num_classes >= 1):
            bad("num_classes", "an integer >= 1")
        if self.keypoints not in KEYPOINT_SCHEMES:
            bad("keypoints", f"one of {KEYPOINT_SCHEMES}")
        if self.width not in WIDTHS:
            bad("width", f"one of {sorted(WIDTHS)}")
        if self.target not in TARGETS:
            bad("target", f"one of {TARGETS}")
        if self.vector_input not in VECTOR_INPUTS:
            bad("vector_input", f"one of {VECTOR_INPUTS}")
        if not self.vector_weight > 0:
            bad("vector_weight", "> 0")
        if self.field_resolution < 3:
            bad("field_resolution", "an integer >= 3")
        if self.min_object_points < 2:
            bad("min_object_points", "an integer >= 2")
        VotingParams.from_dict(dict(self.voting))  # raises on unknown keys / bad values

    @property
    def num_keypoints(self) -> int:
        return num_keypoints(self.keypoints)

    @property
    def voting_params(self) -> VotingParams:
        return VotingParams.from_dict(dict(self.voting))


class PointPoseNet(nn.Module):
    """Implements :class:`posemodels.base.PoseModel`."""

    name = "pointposenet"

    def __init__(self, cfg: PointPoseNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w = WIDTHS[cfg.width]
        C, K = cfg.num_classes, cfg.num_keypoints
        self.local = linear_bn_layers(3, w["local"])
        self.glob = linear_bn_layers(w["local"][-1], w["glob"])
        c_global = w["glob"][-1] + C
        if cfg.vector_input == "object":  # a second trunk on the object points only (G2L-Net's block A input)
            self.vec_local = linear_bn_layers(3, w["local"])
            self.vec_glob = linear_bn_layers(w["local"][-1], w["glob"])
            self.vec_head = linear_bn_layers(w["local"][-1], w["head"])
            self.vec_head_global = nn.Linear(c_global, w["head"][0], bias=False)
        self.head = linear_bn_layers(w["local"][-1], w["head"])
        self.head_global = nn.Linear(c_global, w["head"][0], bias=False)  # global part of the first head layer
        self.seg_branch = linear_bn_layers(w["head"][-1], (w["branch"],))
        self.vec_branch = linear_bn_layers(w["head"][-1], (w["branch"],))
        self.seg_out = nn.Linear(w["branch"], 2)
        self.vec_out = nn.Linear(w["branch"], 3 * K)
        self._fields: dict[tuple[int, int, float], DistanceField] = {}

    def config(self) -> dict:
        return asdict(self.cfg)

    def default_data_config(self) -> DataConfig:
        """Training crops (:func:`data_config_for`)."""
        return data_config_for(self.cfg)

    # --- network
    def _check(self, batch: dict) -> None:
        pts = batch["points"]
        if pts.dim() != 3 or pts.shape[-1] != 3:
            raise UserError(f"points must be (B, N, 3), got {tuple(pts.shape)}")
        if batch["one_hot"].shape != (pts.shape[0], self.cfg.num_classes):
            raise UserError(
                f"one_hot must be (B, {self.cfg.num_classes}) for this model, got {tuple(batch['one_hot'].shape)}"
            )
        if "keypoints" in batch and batch["keypoints"].shape[1:] != (self.cfg.num_keypoints, 3):
            raise UserError(
                f"keypoints must be (B, {self.cfg.num_keypoints}, 3) ({self.cfg.keypoints}), "
                f"got {tuple(batch['keypoints'].shape)}"
            )

    def forward(
        self, points: torch.Tensor, one_hot: torch.Tensor, seg_mask: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Per-point outputs for points (B, N, 3) metres camera frame and one-hot (B, C).

        ``seg_mask`` (B, N) bool: the object points the vector trunk pools over (``vector_input='object'``;
        training passes the ground-truth labels); None = the predicted segmentation (object probability > 0.5).

        Returns ``seg_logits`` (B, N, 2) and ``vectors`` (B, N, K, 3): raw unit-vector regressions (camera frame)
        or displacements in diameters (``target='displacement'``).
        """
        x = points - points.median(dim=1, keepdim=True).values  # order-free (a selected value, not a sum)
        local = run_linear_bn(self.local, x)
        g = torch.cat([run_linear_bn(self.glob, local).max(dim=1).values, one_hot], dim=1)
        h = run_linear_bn(self.head, local, self.head_global(g))
        seg = self.seg_out(run_linear_bn(self.seg_branch, h))
        if self.cfg.vector_input == "object":
            mask = seg_mask if seg_mask is not None else seg.detach().argmax(-1) == 1
            h = self._object_features(points, mask, one_hot)
        vec = self.vec_out(run_linear_bn(self.vec_branch, h)).reshape(*h.shape[:2], self.cfg.num_keypoints, 3)
        return {"seg_logits": seg, "vectors": vec}

    def _object_features(self, points: torch.Tensor, mask: torch.Tensor, one_hot: torch.Tensor) -> torch.Tensor:
        """Per-point features (B, N, head width) of the vector trunk: points centred on the per-axis median of the
        object points ``mask`` (B, N) (all points where none is set), global feature max-pooled over them only.

        The vectors to the keypoints then depend on the object's rotation and on the point's offset from the
        object, not on where the object sits in a crop of background (the first version's input, issue 17).
        """
        m = mask & mask.any(dim=1, keepdim=True) | ~mask.any(dim=1, keepdim=True)
        centre = points.masked_fill(~m[..., None], float("nan")).nanmedian(dim=1, keepdim=True).values
        local = run_linear_bn(self.vec_local, points - centre)
        g = torch.cat([masked_max(run_linear_bn(self.vec_glob, local), m), one_hot], dim=1)
        return run_linear_bn(self.vec_head, local, self.vec_head_global(g))

    # --- training
    def targets(self, batch: dict, sym: torch.Tensor | None = None) -> torch.Tensor:
        """Eq. 3.1 unit vectors (or displacements / diameter) (B, N, K, 3) to the keypoints posed by (R, t)
        (``R S`` with symmetry rotations ``sym`` (B, 3, 3) when given)."""
        R = batch["R"] if sym is None else batch["R"] @ sym
        kp = batch["keypoints"] @ R.transpose(1, 2) + batch["t"][:, None, :]  # (B, K, 3)
        d = kp[:, None] - batch["points"][:, :, None]
        if self.cfg.target == "unit":
            return F.normalize(d, dim=-1, eps=1e-9)
        return d / batch["diameter"].clamp_min(1e-6)[:, None, None, None]

    def loss(self, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        """Cross-entropy segmentation + ``vector_weight`` x eq. 3.4 (on the ground-truth object points, which are
        also the points the vector trunk pools over, as G2L-Net's block A in training)."""
        self._check(batch)
        out = self.forward(batch["points"], batch["one_hot"], seg_mask=batch["seg"] > 0.5)
        valid = batch["valid"].float() if "valid" in batch else torch.ones(len(batch["points"]))
        obj = (batch["seg"] > 0.5).float() * valid[:, None]  # (B, N)
        ce = F.cross_entropy(out["seg_logits"].flatten(0, 1), (batch["seg"] > 0.5).long().flatten(), reduction="none")
        l_seg = (ce.reshape(obj.shape).mean(1) * valid).sum() / valid.sum().clamp_min(1.0)
        err = self._vector_errors(out["vectors"], batch)  # (B, N): mean over keypoints of |v~ - v|
        l_vec = (err * obj).sum() / obj.sum().clamp_min(1.0)
        total = l_seg + self.cfg.vector_weight * l_vec
        return total, {"seg": l_seg.item(), "vec": l_vec.item()}

    def _vector_errors(self, pred: torch.Tensor, batch: dict) -> torch.Tensor:
        err = (pred - self.targets(batch)).norm(dim=-1).mean(-1)
        sym_R = batch.get("sym_R")
        if sym_R is None or "symmetric" not in batch or not bool(batch["symmetric"].any()):
            return err
        # symmetric objects: the symmetry whose targets the prediction is closest to (per object)
        idx = torch.nonzero(batch["symmetric"]).reshape(-1)
        obj = (batch["seg"][idx] > 0.5).float()
        sub = {k: batch[k][idx] for k in ("R", "t", "keypoints", "points", "diameter")}
        best, best_err = None, None
        for s in range(sym_R.shape[1]):  # over the (<= 36) symmetries, not over points
            e = (pred[idx] - self.targets(sub, sym_R[idx, s])).norm(dim=-1).mean(-1)
            score = (e * obj).sum(1) / obj.sum(1).clamp_min(1.0)
            if best is None:
                best, best_err = score, e
            else:
                better = score < best
                best = torch.where(better, score, best)
                best_err = torch.where(better[:, None], e, best_err)
        err = err.clone()
        err[idx] = best_err
        return err

    # --- inference
    def override_voting(self, voting: dict) -> None:
        """Replace some voting settings (:class:`VotingParams` fields; checked there) before estimating.

        The other settings stay; distance fields built for the old ``tau`` (their margin) are dropped.
        """
        self.cfg = replace(self.cfg, voting=merge_voting(self.cfg.voting, voting))
        self._fields.clear()

    def distance_field(self, obj_id: int, model_points: torch.Tensor, tau: float | None = None) -> DistanceField:
        """Distance field of an object's model points (M, 3) (model frame), built once per object and cached.

        ``tau``: the inlier threshold it will be used with (sets its margin); None = the voting's ``tau``.
        """
        tau = self.cfg.voting_params.tau if tau is None else float(tau)
        key = (int(obj_id), int(model_points.shape[0]), round(tau, 9))
        if key not in self._fields:
            margin = max(2.5 * tau, 0.01)
            self._fields[key] = DistanceField.from_points(
                model_points.detach().double().cpu().numpy(), self.cfg.field_resolution, margin
            )
        return self._fields[key]

    def object_points(self, points: torch.Tensor, seg_logits: torch.Tensor, vectors: torch.Tensor):
        """Segmented, deduplicated points (M, 3) and their unit directions (M, K, 3) of one object.

        Points are unique (the data pipeline repeats points to fill N) and sorted lexicographically; fewer than
        ``min_object_points`` segmented points: the most object-like ones.
        """
        uniq, inv = torch.unique(points, dim=0, return_inverse=True)
        first = torch.full((len(uniq),), len(points), dtype=torch.int64)
        first = first.scatter_reduce(0, inv, torch.arange(len(points)), reduce="amin")
        prob = seg_logits[first].softmax(-1)[:, 1]
        sel = prob > 0.5
        if int(sel.sum()) < self.cfg.min_object_points:
            k = min(self.cfg.min_object_points, len(uniq))
            sel = torch.zeros_like(sel)
            sel[torch.topk(prob, k).indices] = True
        v = F.normalize(vectors[first[sel]], dim=-1, eps=1e-12)
        return uniq[sel], v

    @torch.no_grad()
    def estimate(self, batch: dict) -> dict[str, torch.Tensor]:
        """Inference: ``R`` (B, 3, 3), ``t`` (B, 3) metres, ``seg`` (B, N) bool, ``inlier_fraction`` (B,)."""
        self._check(batch)
        out = self.forward(batch["points"], batch["one_hot"])
        params = self.cfg.voting_params
        Rs, ts, fr = [], [], []
        for b in range(len(batch["points"])):  # objects, one voting each
            pts, vec = self.object_points(batch["points"][b].float().cpu(), out["seg_logits"][b].float().cpu(),
                                          out["vectors"][b].float().cpu())
            if len(pts) < 2:
                Rs.append(torch.eye(3))
                ts.append(batch["points"][b].float().mean(0).cpu())
                fr.append(float("nan"))
                continue
            p_b = params.for_object(float(batch["diameter"][b])) if params.tau_diameter > 0 else params
            field = self.distance_field(int(batch["obj_id"][b]), batch["model_points"][b], p_b.tau) \
                if params.selection == "score" else None
            gen = torch.Generator().manual_seed(self.cfg.seed)
            res = vote_pose(pts, vec, batch["keypoints"][b].float().cpu(), field, p_b, gen)
            Rs.append(res.R)
            ts.append(res.t)
            fr.append(res.inlier_fraction)
        dev = batch["points"].device
        return {
            "R": torch.stack(Rs).to(dev),
            "t": torch.stack(ts).to(dev),
            "seg": out["seg_logits"].argmax(-1) == 1,
            "inlier_fraction": torch.tensor(fr),
        }


def parse_config(config: dict) -> PointPoseNetConfig:
    """``PointPoseNetConfig(**config)`` from a JSON-ready dict (a checkpoint's, ``--set``'s); unknown keys
    refused."""
    config = dict(config)
    known = set(PointPoseNetConfig.__dataclass_fields__)
    unknown = sorted(set(config) - known)
    if unknown:
        raise UserError(f"pointposenet: unknown config keys {unknown}; allowed: {sorted(known)}")
    if "voting" in config:
        config["voting"] = dict(config["voting"])
    return PointPoseNetConfig(**config)


def data_config_for(cfg: PointPoseNetConfig) -> DataConfig:
    """Training crops: jittered 2D boxes (thesis 3.4.1 augmentation), whole box region (no 3D sphere)."""
    return DataConfig(num_points=WIDTHS[cfg.width]["num_points"], box_source="jitter", sphere=False,
                      keypoints=cfg.keypoints)


def default_data_config(config: dict) -> DataConfig:
    """Registry entry (:func:`posemodels.base.default_data_config`): the data cut of a model of ``config``."""
    return data_config_for(parse_config(config))


def build_model(config: dict) -> PointPoseNet:
    """Registry factory (:data:`posemodels.base.MODELS`): ``PointPoseNet(PointPoseNetConfig(**config))``."""
    return PointPoseNet(parse_config(config))
