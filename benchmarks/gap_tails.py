"""Where two of ``s2r gap``'s distances come from: the depth-in-boxes tails and the visible-fraction shape.

    python -m benchmarks.gap_tails $BOP_PATH/lmo D/lmo_like D/lmo_real --frames 50

``s2r gap`` gives one Wasserstein-1 number per statistic. This prints, for each BOP dataset given (its ``test``
split, or ``--split``), the percentiles of "depth minus object z inside the visible object boxes" and the share of
those pixels more than ``--far-mm`` behind the object, plus the visible fraction's mean and its shares below 0.5
and at or above 0.9. Samples come from :func:`eval.gap.collect_statistics`, the code ``s2r gap`` measures with
(boxes are its strided samples; the first ``--frames`` frames in scene and image order). Prints figures only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from eval.gap import collect_statistics

PERCENTILES = (10, 25, 50, 75, 90)


def tails(root: str | Path, split: str | None, frames: int | None, far_mm: float) -> dict:
    """Summary of one dataset's depth-in-boxes and visibility samples (see the module docstring)."""
    st = collect_statistics(root, split, max_frames=frames, residuals=False)
    d = np.asarray(st.samples["depth_in_boxes"], dtype=np.float64)
    v = np.asarray(st.samples["visibility"], dtype=np.float64)
    out = {"root": str(root), "frames": st.frames, "depth_frames": st.depth_frames, "box_samples": int(d.size),
           "instances": int(v.size)}
    if d.size:
        out["depth_pct_mm"] = [float(x) for x in np.percentile(d, PERCENTILES)]
        out["far_share"] = float(np.mean(d > far_mm))
    if v.size:
        out["visib_mean"] = float(v.mean())
        out["visib_below_0.5"] = float(np.mean(v < 0.5))
        out["visib_at_least_0.9"] = float(np.mean(v >= 0.9))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("datasets", nargs="+", help="BOP dataset roots (real and synthetic)")
    ap.add_argument("--split", default=None, help="split to read (default: test if present)")
    ap.add_argument("--frames", type=int, default=None, help="first N frames of each dataset (default: all)")
    ap.add_argument("--far-mm", type=float, default=150.0, help="'far behind' threshold in mm (default 150)")
    a = ap.parse_args(argv)
    for root in a.datasets:
        if not Path(root).is_dir():
            ap.error(f"dataset folder {root} does not exist")
    pct = "/".join(str(p) for p in PERCENTILES)
    print(f"{'dataset':<28} frames  depth pct {pct} mm            >{a.far_mm:g} mm  visib mean  <0.5   >=0.9")
    for root in a.datasets:
        t = tails(root, a.split, a.frames, a.far_mm)
        dp = " ".join(f"{x:6.1f}" for x in t.get("depth_pct_mm", [])) or "  (no depth)"
        far = f"{100 * t['far_share']:5.1f} %" if "far_share" in t else "    -  "
        vis = (f"{t['visib_mean']:.3f}  {100 * t['visib_below_0.5']:4.1f} %  {100 * t['visib_at_least_0.9']:4.1f} %"
               if "visib_mean" in t else "-")
        print(f"{Path(root).name:<28} {t['frames']:6d}  {dp:<38} {far}    {vis}")


if __name__ == "__main__":
    main()
