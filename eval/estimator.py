"""A user's own pose estimator, run in-process by ``s2r study``: the one place its contract is written.

``s2r study KIND ... --model py:MODULE:FACTORY`` imports ``MODULE`` (a dotted module name on ``sys.path``, or a
path to a ``.py`` file), calls ``FACTORY()`` once with no arguments and expects an object with an
``estimate(frame)`` method. The study then calls ``estimate`` once per frame of the stress set, writes what it
returns to a BOP19 results CSV (``OUT/predictions/NAME/NN_<dataset>.csv``) and scores that file exactly as it
scores ``--predictions NAME=CSV``. Nothing else about the method is assumed.

The contract
------------

``estimate(frame: EstimatorFrame) -> Sequence[Estimate]``

=================  ======================================================================================
``frame`` field    meaning
=================  ======================================================================================
``scene_id``       BOP scene id (int)
``im_id``          BOP image id (int)
``rgb``            (H, W, 3) uint8, sRGB
``depth``          (H, W) float32 metres, camera z (not ray length), 0 = no measurement; None: no depth
``K``              (3, 3) float64 intrinsics, OpenCV pixel centres (pixel (col, row) is the ray through
                   (u, v) = (col, row))
``obj_ids``        (N,) int: the targets, one entry per GT instance to estimate (an object twice in the
                   image appears twice)
``boxes``          (N, 4) float64 ``x, y, w, h`` pixels of the targets' visible boxes (``--boxes gt``), in
                   the order of ``obj_ids``; None when the study gives no boxes
``models_dir``     the dataset's ``models/`` folder (``obj_XXXXXX.ply`` in mm, ``models_info.json``)
=================  ======================================================================================

Each :class:`Estimate` is ``obj_id`` (int), ``R`` (3, 3) rotation model -> camera, ``t`` (3,) **metres**, camera
frame (``x_cam = R @ x_model + t``) and ``score`` (float, higher = more confident; BOP matches by score).
Return any number per target (the best-scored ones are matched); an empty list is a miss. The time the call
takes is recorded as the image's ``time``.

A factory that raises, an object without ``estimate``, or an estimate of the wrong shape, a non-rotation, a
non-finite value or an obj_id the frame does not ask for is one :class:`synth.errors.UserError` naming the
callable and what is wrong; the study writes nothing for that method.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from eval.results import PoseEstimate
from synth.errors import UserError

SPEC_PREFIX = "py:"
ROTATION_TOL = 1e-2  # as eval.results.read_bop_results: |R R^T - I| and det > 0


@dataclass(frozen=True)
class EstimatorFrame:
    """What an estimator sees of one frame (shapes and units in the module docstring)."""

    scene_id: int
    im_id: int
    rgb: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray
    obj_ids: np.ndarray
    boxes: np.ndarray | None
    models_dir: Path


@dataclass(frozen=True)
class Estimate:
    """One pose: ``R`` (3, 3) model -> camera, ``t`` (3,) metres, camera frame; ``score`` higher = better."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    score: float = 1.0


class Estimator(Protocol):
    def estimate(self, frame: EstimatorFrame) -> Sequence[Estimate]: ...


def is_estimator_spec(spec: object) -> bool:
    """Whether ``spec`` (a ``--model`` value) names an in-process estimator (``py:MODULE:FACTORY``)."""
    return str(spec).startswith(SPEC_PREFIX)


def _import(module: str):
    if module.endswith(".py") or "/" in module:
        path = Path(module)
        if not path.is_file():
            raise UserError(f"--model py:{module}:...: no such Python file")
        name = f"s2r_estimator_{path.stem}"
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise UserError(f"--model py:{module}:...: cannot be imported as a Python module")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        return mod
    return importlib.import_module(module)


def load_estimator(spec: str) -> tuple[str, Estimator]:
    """``(label, estimator)`` from ``py:MODULE:FACTORY`` (label: ``FACTORY``); one UserError for every failure."""
    body = str(spec)[len(SPEC_PREFIX):]
    module, sep, factory = body.rpartition(":")
    if not sep or not module or not factory.isidentifier():
        raise UserError(f"--model {spec!r}: an estimator is named py:MODULE:FACTORY (a module or .py file, then "
                        "the name of a callable in it)")
    try:
        mod = _import(module)
    except UserError:
        raise
    except Exception as e:  # noqa: BLE001 - the user's module: whatever it raises is theirs, named in one line
        raise UserError(f"--model {spec}: importing {module} failed: {type(e).__name__}: {e}") from None
    fn: Callable | None = getattr(mod, factory, None)
    if not callable(fn):
        raise UserError(f"--model {spec}: {module} has no callable {factory!r}")
    try:
        est = fn()
    except Exception as e:  # noqa: BLE001
        raise UserError(f"--model {spec}: {factory}() raised {type(e).__name__}: {e}") from None
    if not callable(getattr(est, "estimate", None)):
        raise UserError(f"--model {spec}: {factory}() returned {type(est).__name__}, which has no estimate(frame) "
                        "method (see eval.estimator)")
    return factory, est


def check_estimates(spec: str, frame: EstimatorFrame, out: object) -> list[PoseEstimate]:
    """The estimates ``estimate(frame)`` returned, checked against the contract, as BOP :class:`PoseEstimate`."""
    where = f"--model {spec}: estimate(scene {frame.scene_id}, image {frame.im_id})"
    if out is None or isinstance(out, str | bytes | dict) or not hasattr(out, "__iter__"):
        raise UserError(f"{where} returned {type(out).__name__}; expected a list of eval.estimator.Estimate")
    wanted = {int(o) for o in frame.obj_ids}
    result = []
    for k, e in enumerate(out):
        try:
            obj_id, R, t, score = int(e.obj_id), np.asarray(e.R, np.float64), np.asarray(e.t, np.float64), float(
                e.score)
        except (AttributeError, TypeError, ValueError) as err:
            raise UserError(f"{where}: item {k} is not an Estimate(obj_id, R, t, score): {err}") from None
        if R.shape != (3, 3) or t.shape != (3,):
            raise UserError(f"{where}: item {k}: R must have shape (3, 3) and t (3,), got {R.shape} and {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all() and np.isfinite(score)):
            raise UserError(f"{where}: item {k}: non-finite R, t or score")
        err = float(np.abs(R @ R.T - np.eye(3)).max())
        if err > ROTATION_TOL or np.linalg.det(R) <= 0:
            raise UserError(f"{where}: item {k}: R is not a rotation (|R R^T - I| = {err:.2g})")
        if obj_id not in wanted:
            raise UserError(f"{where}: item {k}: obj_id {obj_id} is not a target of this frame ({sorted(wanted)})")
        result.append(PoseEstimate(frame.scene_id, frame.im_id, obj_id, score, R, t))
    return result


def run_estimator(
    spec: str,
    estimator: Estimator,
    root: str | Path,
    split: str,
    boxes: bool = True,
    visib_gt_min: float = 0.1,
    frames: Sequence[tuple[int, int]] | None = None,
) -> list[PoseEstimate]:
    """Run ``estimator`` on every frame of ``root/split`` (or the ``frames`` given as ``(scene_id, im_id)``).

    The targets of a frame are its GT instances with ``visib_fract >= visib_gt_min`` (bop_toolkit's rule, as the
    study scores them); ``boxes``: give their visible boxes. Returns BOP estimates with ``time`` = seconds the
    call took for the image.
    """
    from eval.protocols.data import load_bop_frames
    from synth.bop import BopDataset

    ds = BopDataset(root)
    wanted = set(frames) if frames is not None else None
    gt_frames = load_bop_frames(ds, split, wanted)
    out: list[PoseEstimate] = []
    for (sid, im_id), fr in sorted(gt_frames.items()):
        gts = [g for g in fr.gts if g.visib_fract >= visib_gt_min]
        if not gts:
            continue
        scene = ds.scene(split, sid)
        box = None
        if boxes:
            box = np.array([g.bbox_visib if g.bbox_visib is not None else (0, 0, 0, 0) for g in gts], np.float64)
        depth = scene.depth(im_id)
        frame = EstimatorFrame(sid, im_id, scene.rgb(im_id), None if depth is None else depth.astype(np.float32),
                               np.asarray(fr.K, np.float64), np.array([g.obj_id for g in gts], np.int64), box,
                               ds.models_dir())
        t0 = time.perf_counter()
        try:
            raw = estimator.estimate(frame)
        except Exception as e:  # noqa: BLE001 - the user's method: named in one line, not our traceback
            raise UserError(f"--model {spec}: estimate(scene {sid}, image {im_id}) raised "
                            f"{type(e).__name__}: {e}") from None
        dt = time.perf_counter() - t0
        out += [PoseEstimate(p.scene_id, p.im_id, p.obj_id, p.score, p.R, p.t, dt)
                for p in check_estimates(spec, frame, raw)]
    return out
