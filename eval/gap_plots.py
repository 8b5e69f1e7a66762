"""Plots of the domain-gap report (:mod:`eval.gap`): one PNG per statistic, drawn with matplotlib's Agg backend."""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_statistic(name: str, a: np.ndarray, b: np.ndarray, entry: Mapping,
                   per_object: Mapping[str, tuple[str, float | None]]) -> bytes:
    """PNG bytes of one statistic's plot: histograms of both samples (RGB: per channel), box plots per obj_id for
    the ``per_object`` statistics (name -> value label and the y axis' top, None for the data's largest value),
    colour swatches for ``object_colour``; ``entry`` is the statistic's :func:`eval.gap.compare` entry (title,
    unit, distance)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.2), dpi=100)
    try:
        if name == "rgb_colour":
            bins = np.linspace(0, 255, 52)
            for c, col in enumerate(("r", "g", "b")):
                for x, ls, lab in ((a, "-", "synthetic"), (b, "--", "real")):
                    if len(x):
                        ax.hist(x[:, c], bins=bins, density=True, histtype="step", color=col, ls=ls,
                                label=f"{lab} {col.upper()}")
        elif name in per_object:
            _plot_per_object(ax, a, b, entry, *per_object[name])
        elif name == "object_colour":
            _plot_object_colour(ax, entry)
        else:
            both = np.concatenate([a, b]) if len(a) + len(b) else np.zeros(1)
            lo, hi = float(np.min(both)), float(np.max(both))
            if hi <= lo:
                hi = lo + 1.0
            bins = np.linspace(lo, hi, 41)
            for x, col, lab in ((a, "tab:blue", "synthetic"), (b, "tab:orange", "real")):
                if len(x):
                    ax.hist(x, bins=bins, density=True, histtype="step", lw=1.5, color=col, label=f"{lab} (n={len(x)})")
        d = entry["distance"]
        ax.set_title(f"{entry['title']}\nW1 = {d:.4g} {entry['unit']}" if np.isfinite(d) else entry["title"],
                     fontsize=9)
        ax.set_xlabel("obj_id" if name in (*per_object, "object_colour") else entry["unit"], fontsize=8)
        ax.tick_params(labelsize=7)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
        else:
            ax.text(0.5, 0.5, "no samples", transform=ax.transAxes, ha="center", va="center")
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()
    finally:
        plt.close(fig)


def _plot_per_object(ax, a: np.ndarray, b: np.ndarray, entry: Mapping, what: str, top: float | None) -> None:
    """Box plots of each obj_id's values (``what``: their axis label; ``top``: the axis' top, None for the largest
    value), synthetic beside real, each object's W1 above its pair."""
    ids = sorted({int(o) for o in np.concatenate([a[:, 0], b[:, 0]])})
    for side, (x, col, lab) in enumerate(((a, "tab:blue", "synthetic"), (b, "tab:orange", "real"))):
        data = [x[x[:, 0] == o, 1] for o in ids]
        pos = [i + (side - 0.5) * 0.36 for i, d in enumerate(data) if len(d)]
        data = [d for d in data if len(d)]
        if data:
            ax.boxplot(data, positions=pos, widths=0.3, showfliers=False, patch_artist=False,
                       boxprops={"color": col}, medianprops={"color": col}, whiskerprops={"color": col},
                       capprops={"color": col})
            ax.plot([], [], color=col, label=f"{lab} (n={len(x)})")
    if top is None:
        top = float(np.max(np.concatenate([a[:, 1], b[:, 1]]), initial=0.0)) or 1.0
    for i, o in enumerate(ids):
        d = entry.get("per_object", {}).get(str(o), {}).get("distance")
        if d is not None and np.isfinite(d):
            ax.text(i, 1.04 * top, f"{d:.2f}", ha="center", fontsize=6)
    ax.set_xticks(range(len(ids)), [str(o) for o in ids])
    ax.set_xlim(-0.7, max(len(ids), 1) - 0.3)
    ax.set_ylim(0, 1.1 * top)
    ax.set_ylabel(f"{what} (W1 per obj_id above)", fontsize=7)


def _plot_object_colour(ax, entry: Mapping) -> None:
    """Per obj_id two swatches, its median synthetic colour beside its median real one, each object's W1 above."""
    per = entry.get("per_object", {})
    for i, e in enumerate(per.values()):
        for side, lab in enumerate(("synthetic", "real")):
            c = e["median_rgb"][lab]
            if c is not None:
                ax.bar(i + (side - 0.5) * 0.4, 1.0, width=0.38, color=np.clip(np.asarray(c) / 255.0, 0, 1),
                       edgecolor="k", lw=0.5, hatch="//" if side == 0 else None)
        if np.isfinite(e["distance"]):
            ax.text(i, 1.04, f"{e['distance']:.0f}", ha="center", fontsize=6)
    for hatch, lab in (("//", "synthetic (left, hatched)"), (None, "real (right)")):
        ax.bar([0], [0.0], width=0.0, color="w", edgecolor="k", hatch=hatch, label=lab)  # legend entries
    ax.set_xticks(range(len(per)), list(per))
    ax.set_xlim(-0.7, max(len(per), 1) - 0.3)
    ax.set_ylim(0, 1.15)
    ax.set_yticks([])
    g = entry.get("linear_gains")
    if g:
        ax.set_ylabel("linear gains R G B: " + " ".join("-" if v is None else f"{v:.2f}" for v in g), fontsize=6)
