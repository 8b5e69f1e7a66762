"""FS-Net (thesis chapter 5; Chen et al., CVPR 2021): category-level pose and size from the points of a 3D sphere.

Pipeline of one sample (points in metres, camera frame, cut by the 2D box and the 3D sphere):

1. optional online box-cage deformation of the training sample (:mod:`posemodels.deform`, eq. 5.8-5.12);
2. 3DGC encoder (:mod:`posemodels.gcn3d`) on the sphere points; per-point heads for the segmentation
   (cross entropy) and the reconstruction of the *observed* object points with the rotation kept and
   the translation removed (``p - t``), trained with the Chamfer distance (eq. 5.1, :mod:`posemodels.chamfer`);
3. the rotation decoded from the per-point features of the object points: VDR = two decoders for the
   green (y, up) and red (x) vectors, loss eq. 5.4/5.5, Kabsch to a rotation; the red vector is
   dropped for circle-symmetric classes. Other representations of :mod:`posemodels.rotations` (one head,
   MSE, as in Table 5.6 'w/o decoupled') for the comparison. Each decoder runs an MLP on every object point's
   features and max-pools its output over the object points (the layout of the released FS-Net's
   ``Rot_green`` / ``Rot_red``). ``rot_head='pointwise_xyz'`` (default) feeds it the point's 3DGC features
   (all levels), its offset from the centroid of the object points (network units) and the one-hot;
   ``'pointwise'`` the features and one-hot only; ``'pooled'`` max-pools the raw 3DGC features first and
   decodes that one vector (the layout of checkpoints from before the key existed; they load as such).
   Why the offset: the 3DGC features see only directions to neighbours, so they tell the up vector (table
   normal, top faces) fast but not where the mug's handle or the camera's lens lies relative to the body; on
   the category preset a plain PointNet on the centred object points learns the red vector in a few hundred
   steps where the 3DGC-only decoders stay near chance (``benchmarks/fsnet_red_vector.py``);
4. a small PointNet on the segmented points predicts the residual of the translation to their centroid
   and of the size to the mean size of the class (eq. 5.6).

The same code runs at instance level (classes = objects, e.g. the LM-O meshes; Table 5.5): then the mean
size is the object's own size and no class is circle-symmetric unless listed.

Batch keys used (see :mod:`posemodels.base`): ``points``, ``one_hot``, ``center``, and for the loss
``seg``, ``R``, ``t``, ``size``, ``mean_size``, ``class_index``; ``model_points`` (canonical frame) when
present makes the deformed size exact. ``estimate`` returns ``R``, ``t``, ``size``, ``seg_prob``, ``score`` and
``category`` (list of class names).
Category level through :mod:`posemodels.data` (the default data config when no object table is given:
``class_by='category'``): batches carry the category ``class_index`` / ``one_hot``, ``size`` and ``mean_size``
themselves, so held-out instances (other obj_ids, another dataset) are predicted. The eq. 5.6 mean sizes seen in
training are recorded in the weights (buffers ``train_mean_size``, ``train_mean_known``) and replace the batch's
``mean_size`` at inference, so a test set of other instances is decoded against the training means
(:meth:`FSNet.mean_sizes`).
Batches of :mod:`posemodels.data` in object mode (classes = obj_ids, no ``size``) are completed by
:meth:`FSNet.prepare` from the dataset's ``models_meta.json`` (config ``models_meta``; the instance-level mode).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from posemodels.chamfer import chamfer_distance
from posemodels.data import DataConfig
from posemodels.deform import deform_batch, sample_deformation
from posemodels.gcn3d import GCN3DEncoder
from posemodels.layers import masked_max, masked_mean, relu_mlp
from posemodels.rotations import (
    canonical_symmetric,
    representation,
    rotation_from_green,
    rotation_from_vectors,
)
from synth.assets.categories import SYMMETRIC_CATEGORIES
from synth.errors import UserError
from synth.units import MM_PER_M

ROT_HEADS = ("pointwise_xyz", "pointwise", "pooled")
WIDTH_PRESETS = {
    "tiny": (16, 16, 32, 32, 64),
    "small": (32, 32, 64, 64, 128),
    "base": (64, 64, 128, 128, 256),
    "thesis": (128, 128, 256, 256, 512),
}


@dataclass(frozen=True)
class FSNetConfig:
    """Constructor arguments of :class:`FSNet` (JSON-ready; stored in checkpoints).

    classes: class names in ``class_index`` / ``one_hot`` order (REAL275 categories or object names).
    circle_symmetric: classes symmetric about their y axis (red vector dropped); None = the REAL275 ones.
    widths: 3DGC widths (conv0..conv4) or a name of :data:`WIDTH_PRESETS`.
    rotation: representation name (:data:`posemodels.rotations.REPRESENTATIONS`).
    rot_head: one of :data:`ROT_HEADS` (module docstring, step 3).
    reconstruct: observed points reconstruction (OPR) on/off; deform: online deformation on/off.
    length_scale: metres per network unit (inputs are divided by it; residuals are in it).
    num_classes: passed by :func:`posemodels.train.train` (its class map counts objects); unused here.
    models_meta / objects: for batches of :mod:`posemodels.data` (classes = obj_ids, no ``size``): the
        ``models_meta.json`` of a generated dataset (obj_id -> category, size_mm) or the same table inline;
        the model then maps ``obj_id`` to its category, one-hot, ``size`` and the eq. 5.6 ``mean_size``.
    """

    classes: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
    circle_symmetric: tuple[str, ...] | None = None
    widths: tuple[int, ...] | str = "small"
    neighbours: int = 10
    support_num: int = 7
    rotation: str = "vdr"
    rot_head: str = "pointwise_xyz"
    reconstruct: bool = True
    deform: bool = True
    scale_range: tuple[float, float] = (0.8, 1.2)
    length_scale: float = 0.1
    weights: dict = field(default_factory=lambda: {"seg": 1.0, "rec": 1.0, "rot": 1.0, "res": 1.0})
    seed: int = 0
    num_classes: int | None = None
    models_meta: str | None = None
    objects: dict | None = None

    def __post_init__(self) -> None:
        if not self.classes:
            raise UserError("classes must name at least one class")
        if isinstance(self.widths, str) and self.widths not in WIDTH_PRESETS:
            raise UserError(f"widths {self.widths!r}: allowed presets {sorted(WIDTH_PRESETS)} or 5 ints")
        representation(self.rotation)
        if self.rot_head not in ROT_HEADS:
            raise UserError(f"rot_head {self.rot_head!r}: allowed {list(ROT_HEADS)}")
        if self.length_scale <= 0:
            raise UserError(f"length_scale must be > 0, got {self.length_scale}")
        if self.models_meta is not None and self.objects is None:
            from synth.bop import load_models_meta

            meta = load_models_meta(self.models_meta)
            object.__setattr__(self, "objects", {str(k): v for k, v in meta.items()})
        unknown = set(self.weights) - {"seg", "rec", "rot", "res"}
        if unknown:
            raise UserError(f"unknown loss weights {sorted(unknown)}; allowed: seg, rec, rot, res")

    @property
    def width_tuple(self) -> tuple[int, ...]:
        return WIDTH_PRESETS[self.widths] if isinstance(self.widths, str) else tuple(self.widths)

    @property
    def symmetric_classes(self) -> tuple[str, ...]:
        if self.circle_symmetric is None:
            return tuple(c for c in self.classes if c in SYMMETRIC_CATEGORIES)
        return tuple(self.circle_symmetric)


class ResidualPointNet(nn.Module):
    """Tiny PointNet: centred segmented points (+ one-hot) -> translation residual (3) and size residual (3)."""

    def __init__(self, n_classes: int, width: int = 128) -> None:
        super().__init__()
        self.point_mlp = relu_mlp([3 + n_classes, width // 2, width, 2 * width], last_act=True)
        self.head = relu_mlp([2 * width + n_classes, width, 6])

    def forward(self, x: torch.Tensor, mask: torch.Tensor, one_hot: torch.Tensor) -> torch.Tensor:
        oh = one_hot[:, None].expand(-1, x.shape[1], -1)
        f = masked_max(self.point_mlp(torch.cat([x, oh], -1)), mask)
        return self.head(torch.cat([f, one_hot], -1))


class PointwiseRotationHead(nn.Module):
    """Rotation decoder: MLP per object point on its features (+ one-hot), max over the object points, MLP -> k."""

    def __init__(self, c_in: int, n_classes: int, hid: int, k: int) -> None:
        super().__init__()
        self.point_mlp = relu_mlp([c_in + n_classes, 2 * hid, hid], last_act=True)
        self.head = relu_mlp([hid, hid, k])

    def forward(self, feat: torch.Tensor, mask: torch.Tensor, one_hot: torch.Tensor) -> torch.Tensor:
        oh = one_hot[:, None].expand(-1, feat.shape[1], -1)
        return self.head(masked_max(self.point_mlp(torch.cat([feat, oh], -1)), mask))


def rotation_heads(cfg: FSNetConfig, f: int, c: int, hid: int, k: int) -> nn.ModuleList:
    """The rotation decoders: two of 3 outputs for VDR (green, red), else one of ``k``."""
    outs = [3, 3] if cfg.rotation == "vdr" else [k]
    if cfg.rot_head == "pooled":
        return nn.ModuleList([relu_mlp([f + c, hid, hid // 2, o]) for o in outs])
    xyz = 3 if cfg.rot_head == "pointwise_xyz" else 0
    return nn.ModuleList([PointwiseRotationHead(f + xyz, c, hid, o) for o in outs])


class FSNet(nn.Module):
    """FS-Net pose model (implements :class:`posemodels.base.PoseModel`)."""

    name = "fsnet"

    def __init__(self, cfg: FSNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c = len(cfg.classes)
        self.encoder = GCN3DEncoder(cfg.width_tuple, cfg.neighbours, cfg.support_num)
        f = self.encoder.out_channels
        hid = max(64, cfg.width_tuple[-1])
        self.seg_head = relu_mlp([2 * f + c, hid, hid // 2, 1])
        self.rec_head = relu_mlp([2 * f + c, hid, hid // 2, 3])
        k, self._encode, self._decode = representation(cfg.rotation)
        self.rot_heads = rotation_heads(cfg, f, c, hid, k)
        self.residual = ResidualPointNet(c, max(64, cfg.width_tuple[-1] // 2))
        sym = torch.tensor([n in cfg.symmetric_classes for n in cfg.classes])
        self.register_buffer("class_symmetric", sym, persistent=False)
        # eq. 5.6 mean sizes of the training batches (category mode), stored with the weights
        self.register_buffer("train_mean_size", torch.zeros(c, 3))
        self.register_buffer("train_mean_known", torch.zeros(c, dtype=torch.bool))
        self._gen = torch.Generator().manual_seed(int(cfg.seed))
        self._obj_table = self._object_table(cfg)

    @staticmethod
    def _object_table(cfg: FSNetConfig) -> dict[int, tuple[int, torch.Tensor, torch.Tensor]] | None:
        """obj_id -> (class index, size (3,), mean size (3,)) from ``cfg.objects`` (eq. 5.6 means)."""
        if not cfg.objects:
            return None
        rows = {}
        for k, v in cfg.objects.items():
            cat = v.get("category")
            size = v.get("size_mm")
            if cat not in cfg.classes or size is None:
                raise UserError(f"objects[{k}]: category {cat!r} not in classes {list(cfg.classes)} or no size_mm")
            rows[int(k)] = (cfg.classes.index(cat), torch.tensor(size, dtype=torch.float32) / MM_PER_M)
        means = {}
        for ci in {r[0] for r in rows.values()}:
            means[ci] = torch.stack([r[1] for r in rows.values() if r[0] == ci]).mean(0)
        return {o: (ci, sz, means[ci]) for o, (ci, sz) in rows.items()}

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As :meth:`torch.nn.Module.load_state_dict`; checkpoints from before the recorded mean sizes load
        with none recorded, those from before ``rot_head`` with the pooled rotation decoders."""
        state_dict = dict(state_dict)
        if self.cfg.rot_head != "pooled" and "rot_heads.0.0.weight" in state_dict:  # before rot_head existed
            self._use_pooled_heads()
        for k in ("train_mean_size", "train_mean_known"):
            state_dict.setdefault(k, getattr(self, k).detach().clone())
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def _use_pooled_heads(self) -> None:
        """Rebuild the rotation decoders as ``rot_head='pooled'`` (the layout of checkpoints without the key)."""
        from dataclasses import replace

        self.cfg = replace(self.cfg, rot_head="pooled")
        c, f = len(self.cfg.classes), self.encoder.out_channels
        dev = self.train_mean_size.device
        self.rot_heads = rotation_heads(self.cfg, f, c, max(64, self.cfg.width_tuple[-1]),
                                        representation(self.cfg.rotation)[0]).to(dev)

    def mean_sizes(self) -> dict[str, list[float]]:
        """{class: (3,) metres} eq. 5.6 mean sizes recorded in training (category-mode batches)."""
        known = self.train_mean_known.cpu().tolist()
        sizes = self.train_mean_size.detach().cpu().double().tolist()
        return {c: sizes[i] for i, c in enumerate(self.cfg.classes) if known[i]}

    def _record_means(self, batch: dict[str, torch.Tensor]) -> None:
        ci = batch["class_index"].long()
        self.train_mean_size[ci] = batch["mean_size"].detach().to(self.train_mean_size)
        self.train_mean_known[ci] = True

    def _training_means(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        ci = batch["class_index"].long().to(self.train_mean_known.device)
        known = self.train_mean_known[ci]
        if not bool(known.any()):
            return batch
        ms = batch["mean_size"]
        new = dict(batch)
        new["mean_size"] = torch.where(known[:, None].to(ms.device), self.train_mean_size[ci].to(ms), ms)
        return new

    def prepare(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Category keys of a batch.

        Category-mode batches of :mod:`posemodels.data` (``size`` and ``mean_size`` present) are used as they
        are, except that at inference the ``mean_size`` of classes seen in training is the recorded training
        mean. Object-mode batches (classes = obj_ids) get ``class_index``, ``one_hot``, ``size`` and
        ``mean_size`` from the object table of the config.
        """
        if "mean_size" in batch and "size" in batch or self._obj_table is None:
            if "mean_size" not in batch:
                raise UserError("fsnet needs batch keys 'size' and 'mean_size' (category level: data config "
                                 "class_by='category') or a config 'models_meta' / 'objects' table to derive them "
                                 "from 'obj_id'")
            if batch["one_hot"].shape[-1] != len(self.cfg.classes):
                raise UserError(f"batch one_hot has {batch['one_hot'].shape[-1]} classes, fsnet classes are "
                                 f"{list(self.cfg.classes)}: data config 'categories' must list the same classes")
            return self._training_means(batch) if not self.training else batch
        ids = [int(o) for o in batch["obj_id"]]
        if unknown := sorted(set(ids) - set(self._obj_table)):
            raise UserError(f"obj_ids {unknown} are not in the fsnet object table")
        dev = batch["points"].device
        ci = torch.tensor([self._obj_table[o][0] for o in ids], device=dev)
        new = dict(batch)
        new["class_index"] = ci
        new["one_hot"] = nn.functional.one_hot(ci, len(self.cfg.classes)).float()
        new["size"] = torch.stack([self._obj_table[o][1] for o in ids]).to(dev)
        new["mean_size"] = torch.stack([self._obj_table[o][2] for o in ids]).to(dev)
        return new

    def default_data_config(self) -> DataConfig:
        """Data cut for :func:`posemodels.train.train` (:func:`data_config_for`)."""
        return data_config_for(self.cfg)

    # ------------------------------------------------------------------ forward

    def forward(self, points: torch.Tensor, one_hot: torch.Tensor, center: torch.Tensor,
                seg_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Network outputs.

        Args:
            points: (B, N, 3) metres, camera frame. one_hot: (B, C). center: (B, 3) sphere centre, metres.
            seg_mask: (B, N) bool object mask to pool over (GT in training); None = predicted.

        Returns:
            ``seg_logit`` (B, N); ``rec`` (B, N, 3) per-point reconstruction ``p - t`` (metres, camera axes);
            ``rot`` (B, k) raw representation; ``t`` (B, 3) and ``size_res`` (B, 3) metres; ``mask`` (B, N).
        """
        if points.dim() != 3 or points.shape[-1] != 3:
            raise UserError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        if one_hot.shape != (points.shape[0], len(self.cfg.classes)):
            raise UserError(f"one_hot must be (B, {len(self.cfg.classes)}), got {tuple(one_hot.shape)}")
        s = self.cfg.length_scale
        x = (points - center[:, None]) / s
        feat = self.encoder(x)  # (B, N, F), translation invariant
        n = x.shape[1]
        oh = one_hot[:, None].expand(-1, n, -1)
        glob = feat.amax(dim=1, keepdim=True).expand(-1, n, -1)
        seg_logit = self.seg_head(torch.cat([feat, glob, oh], -1))[..., 0]
        mask = seg_logit > 0 if seg_mask is None else seg_mask.bool()
        latent = masked_max(feat, mask)
        rec = None
        if self.cfg.reconstruct:
            lat = latent[:, None].expand(-1, n, -1)
            rec = self.rec_head(torch.cat([feat, lat, oh], -1)) * s
        centroid = masked_mean(x, mask)
        if self.cfg.rot_head == "pooled":
            rot_in = torch.cat([latent, one_hot], -1)
            rot = torch.cat([h(rot_in) for h in self.rot_heads], dim=-1)
        else:
            pf = feat if self.cfg.rot_head == "pointwise" else torch.cat([feat, x - centroid[:, None]], -1)
            rot = torch.cat([h(pf, mask, one_hot) for h in self.rot_heads], dim=-1)
        res = self.residual(x - centroid[:, None], mask, one_hot)
        t = center + (centroid + res[:, :3]) * s
        return {"seg_logit": seg_logit, "rec": rec, "rot": rot, "t": t, "size_res": res[:, 3:] * s, "mask": mask}

    def _symmetric(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.class_symmetric.to(batch["class_index"].device)[batch["class_index"].long()]

    # ------------------------------------------------------------------ PoseModel

    def augment(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Online box-cage deformation of a training batch (new dict; labels updated)."""
        cats = [self.cfg.classes[int(i)] for i in batch["class_index"]]
        params = sample_deformation(cats, self._gen, tuple(self.cfg.scale_range))
        mp = batch.get("model_points")
        out = deform_batch(batch["points"], batch["R"], batch["t"], batch["size"], params, mp)
        new = dict(batch)
        new.update(points=out["points"], t=out["t"], size=out["size"])
        if mp is not None:
            new["model_points"] = out["model_points"]
        return new

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Eq. 5.13: ``l_seg L_seg + l_rec L_rec + l_R L_R + l_res L_res`` (weights in the config)."""
        batch = self.prepare(batch)
        if self.training:
            self._record_means(batch)
        if self.training and self.cfg.deform:
            batch = self.augment(batch)
        seg = batch["seg"] > 0.5
        out = self(batch["points"], batch["one_hot"], batch["center"], seg_mask=seg)
        w, s = self.cfg.weights, self.cfg.length_scale
        l_seg = nn.functional.binary_cross_entropy_with_logits(out["seg_logit"], seg.to(out["seg_logit"]))
        sym = self._symmetric(batch)
        R_gt = batch["R"]
        if self.cfg.rotation == "vdr":  # eq. 5.5: ||v_g - v^_g|| + ||v_r - v^_r||, red dropped if symmetric
            l_g = (out["rot"][:, :3] - R_gt[:, :, 1]).norm(dim=1)
            l_r = (out["rot"][:, 3:] - R_gt[:, :, 0]).norm(dim=1) * (~sym).to(l_g)
            l_rot = (l_g + l_r).mean()
        else:
            target = self._encode(canonical_symmetric(R_gt, sym))
            l_rot = nn.functional.mse_loss(out["rot"], target)
        t_err = (out["t"] - batch["t"]) / s
        size_err = (batch["mean_size"] + out["size_res"] - batch["size"]) / s
        l_res = t_err.square().mean() + size_err.square().mean()
        total = w.get("seg", 1.0) * l_seg + w.get("rot", 1.0) * l_rot + w.get("res", 1.0) * l_res
        parts = {"seg": l_seg.item(), "rot": l_rot.item(), "res": l_res.item()}
        if self.cfg.reconstruct:
            target = batch["points"] - batch["t"][:, None]
            l_rec = chamfer_distance(out["rec"], target, seg, seg).mean() / s
            total = total + w.get("rec", 1.0) * l_rec
            parts["rec"] = l_rec.item()
        parts["total"] = total.item()
        return total, parts

    @torch.no_grad()
    def estimate(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``R`` (B, 3, 3), ``t`` (B, 3) metres, ``size`` (B, 3) metres, ``seg_prob`` (B, N), ``score`` (B,)."""
        batch = self.prepare(batch)
        out = self(batch["points"], batch["one_hot"], batch["center"])
        sym = self._symmetric(batch)
        if self.cfg.rotation == "vdr":
            R = rotation_from_vectors(out["rot"][:, :3], out["rot"][:, 3:])
            R = torch.where(sym[:, None, None], rotation_from_green(out["rot"][:, :3]), R)
        else:
            R = canonical_symmetric(self._decode(out["rot"]), sym)
        seg_prob = torch.sigmoid(out["seg_logit"])
        return {
            "R": R,
            "t": out["t"],
            "size": (batch["mean_size"] + out["size_res"]).clamp_min(1e-4),
            "seg_prob": seg_prob,
            "score": torch.ones(R.shape[0], dtype=R.dtype, device=R.device),
            "category": [self.cfg.classes[int(i)] for i in batch["class_index"]],
        }

    def config(self) -> dict:
        d = asdict(self.cfg)
        d["models_meta"] = None  # the table itself is stored in 'objects', so the checkpoint stands alone
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def objects_table(models, instance_level: bool = False) -> tuple[list[str], dict]:
    """``(classes, objects)`` config entries from :class:`synth.assets.model.ObjectModel` s.

    Category level: classes are the categories present (REAL275 order), sizes the recorded ``size``.
    Instance level (``instance_level=True``, e.g. the LM-O meshes, Table 5.5): every object is its own class
    (its name), its size the bbox extents, so the size residual is learnt against the object's own size.
    """
    from synth.assets.categories import CATEGORIES

    objs = {}
    for m in models:
        size = m.size if (m.size is not None and not instance_level) else m.extents
        cls = m.name if instance_level else m.category
        if cls is None:
            raise UserError(f"{m.name}: no category; pass instance_level=True for instance-level objects")
        objs[str(m.obj_id)] = {"category": cls, "size_mm": [float(x) * MM_PER_M for x in size]}
    present = {v["category"] for v in objs.values()}
    if instance_level:
        classes = [m.name for m in sorted(models, key=lambda m: m.obj_id)]
    else:
        classes = [c for c in CATEGORIES if c in present]
    return classes, objs


def parse_config(config: dict) -> FSNetConfig:
    """``FSNetConfig(**config)`` from a JSON-ready dict (a checkpoint's, ``--set``'s); unknown keys refused."""
    allowed = set(FSNetConfig.__dataclass_fields__)
    unknown = set(config) - allowed
    if unknown:
        raise UserError(f"unknown fsnet config keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    kw = dict(config)
    for key in ("classes", "circle_symmetric", "scale_range"):
        if kw.get(key) is not None:
            kw[key] = tuple(kw[key])
    if isinstance(kw.get("widths"), list):
        kw["widths"] = tuple(kw["widths"])
    return FSNetConfig(**kw)


def data_config_for(cfg: FSNetConfig) -> DataConfig:
    """Data cut for :func:`posemodels.train.train`: jittered GT boxes, 3D sphere, 512 points; classes by
    category (``cfg.classes``) unless the config has an object table (instance level / obj_id classes)."""
    if cfg.objects:
        return DataConfig(num_points=512, box_source="jitter", sphere=True)
    return DataConfig(num_points=512, box_source="jitter", sphere=True, class_by="category",
                      categories=tuple(cfg.classes))


def default_data_config(config: dict) -> DataConfig:
    """Registry entry (:func:`posemodels.base.default_data_config`): the data cut of a model of ``config``."""
    return data_config_for(parse_config(config))


def build_model(config: dict) -> FSNet:
    """Factory of :data:`posemodels.base.MODELS` ``"fsnet"``: ``config`` holds :class:`FSNetConfig` fields."""
    return FSNet(parse_config(config))
