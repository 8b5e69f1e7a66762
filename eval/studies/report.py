"""Study reports: ``results.json``, ``report.md`` and a self-contained ``report.html``.

The HTML page carries everything inline (CSS in a ``<style>`` element, plots as base64 PNG and the
contact sheet as base64 JPEG ``data:`` URIs), so it opens from a file, an e-mail attachment or a CI
artifact with no network access and nothing beside it. The same plots are also written as PNG files
next to it for reuse.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from eval.overlays import EST_COLORS, GT_COLOR, box_corners, draw_box, encode_image, fit_width, grid, label
from eval.report import md_image, md_text
from eval.results import PoseEstimate
from eval.studies.conditions import FrameCondition
from synth.bop import BopDataset
from synth.files import atomic_write_bytes


def _clean(x):
    """JSON-ready copy: numpy scalars/arrays to Python, NaN/inf to null."""
    if isinstance(x, Mapping):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return x


def write_results_json(path: str | os.PathLike, results: Mapping) -> Path:
    """Write ``results`` (from :func:`eval.studies.analysis.analyse`) as JSON, atomically."""
    path = Path(path)
    atomic_write_bytes(path, (json.dumps(_clean(results), indent=1) + "\n").encode())
    return path


# ---------------------------------------------------------------- plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    _pyplot().close(fig)
    return buf.getvalue()


def _offsets(n: int, width: float = 0.25) -> np.ndarray:
    return np.linspace(-width / 2, width / 2, n) if n > 1 else np.zeros(1)


def plot_metric(results: Mapping, dpi: int = 90) -> bytes:
    """PNG: metric (with its bootstrap interval) vs factor value, one series per model."""
    plt = _pyplot()
    values, models = results["values"], results["models"]
    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=dpi)
    x = np.arange(len(values), dtype=np.float64)
    for off, (name, m) in zip(_offsets(len(models)), models.items(), strict=True):
        pv = [m["per_value"][v] for v in values]
        y = np.array([p["mean"] for p in pv], dtype=np.float64) * 100
        lo = np.array([p["lo"] for p in pv], dtype=np.float64) * 100
        hi = np.array([p["hi"] for p in pv], dtype=np.float64) * 100
        ax.errorbar(x + off, y, yerr=[y - lo, hi - y], marker="o", ms=4, capsize=3, label=name)
    ax.set_xticks(x, values, rotation=20 if max(len(v) for v in values) > 8 else 0, fontsize=8)
    ax.set_xlim(-0.5, len(values) - 0.5)
    ax.set_xlabel(results["factor"])
    ax.set_ylabel(f"{results['metric_title'].split(' (')[0]} (%)")
    ax.set_ylim(-3, 103)
    ax.set_title(f"{results['factor']} study: {results['metric_title']}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def plot_drop(results: Mapping, dpi: int = 90) -> bytes:
    """PNG: paired drop vs the reference value (with interval) per model, and the claim threshold X."""
    plt = _pyplot()
    values = [v for v in results["values"] if v != results["reference"]]
    models = results["models"]
    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=dpi)
    x = np.arange(len(values), dtype=np.float64)
    for off, (name, m) in zip(_offsets(len(models)), models.items(), strict=True):
        pd = [m["paired"][v] for v in values]
        y = np.array([p["mean"] for p in pd], dtype=np.float64) * 100
        lo = np.array([p["lo"] for p in pd], dtype=np.float64) * 100
        hi = np.array([p["hi"] for p in pd], dtype=np.float64) * 100
        ax.errorbar(x + off, y, yerr=[y - lo, hi - y], marker="s", ms=4, capsize=3, ls="none", label=name)
    X = results["claim"]["max_drop"] * 100
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axhline(X, color="tab:red", ls="--", lw=1.0, label=f"claim: no drop > {X:g} pts")
    ax.set_xticks(x, values, rotation=20 if values and max(len(v) for v in values) > 8 else 0, fontsize=8)
    ax.set_xlim(-0.5, len(values) - 0.5)
    ax.set_xlabel(f"{results['factor']} (against {results['reference']})")
    ax.set_ylabel("drop (percentage points)")
    kind = "paired" if results.get("paired", True) else "unpaired"
    ax.set_title(f"{kind} drop of {results['metric_title'].split(' (')[0]} vs {results['reference']}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


# ---------------------------------------------------------------- contact sheet


def contact_sheet(
    conditions: Sequence[FrameCondition],
    predictions: Mapping[str, Mapping[str | os.PathLike, Sequence[PoseEstimate]]],
    max_scenes: int = 1,
    tile_width: int = 220,
    paired: bool = True,
) -> np.ndarray:
    """(H, W, 3) uint8 RGB: one column per factor value, one row per (scene, model).

    Each tile is the frame's RGB with ground-truth 3D boxes (green) and the model's estimates (one colour
    per model) drawn over it; the first view of the first ``max_scenes`` scenes are shown.
    """
    by_key: dict[tuple[int, int], dict[int, FrameCondition]] = {}
    for c in conditions:
        key = (c.scene_id, c.view) if paired else (0, 0)  # unpaired: the first frame of every value
        by_key.setdefault(key, {}).setdefault(c.index, c)
    keys = sorted(by_key)
    scenes = sorted({k[0] for k in keys})[:max_scenes]
    keys = [min(k for k in keys if k[0] == s) for s in scenes]
    est_index: dict[tuple[str, str, int, int], list[PoseEstimate]] = {}
    for name, per_ds in predictions.items():
        for root, ests in per_ds.items():
            r = str(Path(root).resolve())
            for e in ests:
                est_index.setdefault((name, r, e.scene_id, e.im_id), []).append(e)
    datasets: dict[str, tuple[BopDataset, dict]] = {}
    rows = []
    for key in keys:
        conds = [by_key[key][i] for i in sorted(by_key[key])]
        for mi, name in enumerate(predictions):
            row = []
            for c in conds:
                r = str(Path(c.root).resolve())
                if r not in datasets:
                    ds = BopDataset(r)
                    datasets[r] = (ds, ds.models_info())
                ds, infos = datasets[r]
                scene = ds.scene(c.split, c.scene_id)
                img = np.ascontiguousarray(scene.rgb(c.im_id)[..., :3])
                if img.ndim == 2:
                    img = np.repeat(img[..., None], 3, axis=2)
                K = scene.camera[c.im_id].K
                for gt in scene.gt.get(c.im_id, []):
                    info = infos.get(gt.obj_id)
                    if info is not None:
                        draw_box(img, box_corners(info.min_xyz, info.size_xyz), gt.R, gt.t, K, GT_COLOR)
                for e in est_index.get((name, r, c.scene_id, c.im_id), []):
                    info = infos.get(e.obj_id)
                    if info is not None:
                        draw_box(img, box_corners(info.min_xyz, info.size_xyz), e.R, e.t, K,
                                 EST_COLORS[mi % len(EST_COLORS)])
                row.append(label(fit_width(img, tile_width), f"{name} | {c.value} | s{c.scene_id}", scale=0.33))
            rows.append(row)
    return grid(rows)


# ---------------------------------------------------------------- text


def _pct(x) -> str:
    return "n/a" if x is None or not math.isfinite(float(x)) else f"{100 * float(x):.1f}"


def _interval(e: Mapping) -> str:
    return f"{_pct(e['mean'])} [{_pct(e['lo'])}, {_pct(e['hi'])}]"


def summary_lines(results: Mapping) -> list[str]:
    """One sentence per model: does the claim hold, where is a drop detected, where is the evidence too thin."""
    X = 100 * results["claim"]["max_drop"]
    metric = results["metric_title"].split(" (")[0]
    out = []
    for name, m in results["models"].items():
        det = [v for v, p in m["paired"].items() if p["detected"]]
        thin = [f"{v} (upper bound {_pct(p['hi'])})" for v, p in m["paired"].items()
                if not p["claim_holds"] and not p["detected"]]
        if not m.get("claim_testable", True):
            verdict = "is untestable (reference score <= X, so no drop could exceed X)"
        elif m["claim_holds"]:
            verdict = "holds at every value"
        else:
            verdict = "does not hold"
            if det:
                verdict += f": drop detected at {', '.join(det)}"
            if thin:
                verdict += ("; " if det else ": ") + f"inconclusive (interval too wide) at {', '.join(thin)}"
        ref = m["per_value"].get(results["reference"], {}).get("mean")
        if ref is not None and math.isfinite(float(ref)) and ref < 0.5 and m.get("claim_testable", True):
            verdict += (f" (floor: only {_pct(ref)} % correct at {results['reference']}, so no drop can exceed that; "
                        "invariance of a model this weak says little)")
        out.append(f"{name}: claim '{metric} drops by no more than {X:g} points vs {results['reference']}' {verdict}.")
    return out


VERDICT_CLASSES = {"holds": "ok", "drop detected": "bad", "inconclusive": "warn", "untestable": "warn"}


def verdict(paired: Mapping, testable: bool = True) -> str:
    """One value's verdict: ``holds`` (the claim's bound is met), ``drop detected`` (the interval excludes 0 and
    the claim fails), ``inconclusive`` (neither) or ``untestable`` (reference score <= X)."""
    if not testable:
        return "untestable"
    if paired["claim_holds"]:
        return "holds"
    return "drop detected" if paired["detected"] else "inconclusive"


def verdict_rows(results: Mapping) -> tuple[list[str], list[list[tuple[str, str]]]]:
    """The report's first table: ``(header, rows)``; one row per model, one cell ``(verdict, paired drop in points
    [interval])`` per non-reference value (the reference's own cell says its score)."""
    values = [v for v in results["values"] if v != results["reference"]]
    head = ["model", f"{results['reference']} (reference)", *values]
    rows = []
    for name, m in results["models"].items():
        ref = m["per_value"].get(results["reference"], {})
        row = [(name, ""), ("score", _interval(ref) if ref else "n/a")]
        for v in values:
            p = m["paired"][v]
            row.append((verdict(p, m.get("claim_testable", True)), f"drop {_interval(p)}"))
        rows.append(row)
    return head, rows


def _table_rows(results: Mapping, name: str) -> list[list[str]]:
    m = results["models"][name]
    rows = []
    for v in results["values"]:
        pv = m["per_value"][v]
        shown = v + (" (1 frame: instances resampled)" if pv.get("unit") == "instance" else "")
        if v == results["reference"]:
            rows.append([shown + " (reference)", _interval(pv), str(pv["n"]), str(pv["n_scenes"]), "-", "-", "-"])
            continue
        p = m["paired"][v]
        rows.append([shown, _interval(pv), str(pv["n"]), str(pv["n_scenes"]), _interval(p) + f" (n={p['n']})",
                     "yes" if p["detected"] else "no", "holds" if p["claim_holds"] else "fails"])
    return rows


COMPARISON_HEADERS = ["value", "drop of A - drop of B, pts [CI]", "instances", "scenes", "verdict"]


def _comparison_rows(comp: Mapping) -> list[list[str]]:
    rows = []
    for v, d in comp["per_value"].items():
        verdict = (f"{comp['a']} drops more" if d["a_drops_more"] else f"{comp['b']} drops more" if d["b_drops_more"]
                   else "no difference detected")
        rows.append([v, _interval(d), str(d["n"]), str(d["n_scenes"]), verdict])
    return rows


def comparison_lines(results: Mapping) -> list[str]:
    """One sentence per pair of models: where one loses significantly more to the factor than the other."""
    out = []
    for c in results.get("comparisons") or []:
        a_more = [v for v, d in c["per_value"].items() if d["a_drops_more"]]
        b_more = [v for v, d in c["per_value"].items() if d["b_drops_more"]]
        parts = [f"{c['a']} drops more than {c['b']} at {', '.join(a_more)}"] if a_more else []
        parts += [f"{c['b']} drops more than {c['a']} at {', '.join(b_more)}"] if b_more else []
        out.append(f"{c['a']} vs {c['b']} (paired over instances): "
                   + ("; ".join(parts) if parts else "no difference in drop detected at any value") + ".")
    return out


def headers(results: Mapping) -> list[str]:
    unit = results.get("bootstrap", {}).get("unit", "scene")
    kind = "paired drop" if results.get("paired", True) else "drop (unpaired)"
    return ["value", "metric % [CI]", "instances", f"{unit}s", f"{kind} pts [CI]", "drop detected", "claim"]


def render_markdown(results: Mapping, notes: Sequence[str] = (), images: Sequence[str] = ()) -> str:
    """``report.md``: summary, the claim rule, one table per model, notes and links to the PNG files."""
    X = 100 * results["claim"]["max_drop"]
    lines = [f"# {md_text(results['factor'])} study", "", f"Metric: {md_text(results['metric_title'])}. Reference "
             f"value: {md_text(results['reference'])}. Claim: no drop larger than {X:g} percentage points.", ""]

    def table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
        return (["| " + " | ".join(map(md_text, head)) + " |", "|" + "---|" * len(head)]
                + ["| " + " | ".join(map(md_text, r)) + " |" for r in rows])

    vhead, vrows = verdict_rows(results)
    lines += ["## Verdict", "", *table(vhead, [[r[0][0]] + [f"{a}: {b}" if a else b for a, b in r[1:]]
                                                for r in vrows]), ""]
    lines += [f"- {md_text(s)}" for s in summary_lines(results) + comparison_lines(results)]
    lines += ["", f"Rule: {md_text(results['claim']['rule'])}.", ""]

    for name in results["models"]:
        lines += [f"## {md_text(name)}", "", *table(headers(results), _table_rows(results, name)), ""]
    for c in results.get("comparisons") or []:
        lines += [f"## {md_text(c['a'])} (A) against {md_text(c['b'])} (B): difference of the paired drops", "",
                  *table(COMPARISON_HEADERS, _comparison_rows(c)), ""]
    lines += [md_image(p) for p in images]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {md_text(n)}" for n in notes]
    return "\n".join(lines) + "\n"


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px;color:#222;max-width:1100px}
table{border-collapse:collapse;margin:8px 0 20px}th,td{border:1px solid #ccc;padding:4px 8px;font-size:13px}
th{background:#f2f2f2}td.ok{color:#176c17}td.bad{color:#b01515;font-weight:600}td.warn{color:#8a5a00}
table.verdict td.ok{background:#e3f4e3}table.verdict td.bad{background:#fbe3e3}table.verdict td.warn{background:#fdf1d8}
table.verdict td small{display:block;color:#444;font-weight:400}
img{max-width:100%;border:1px solid #ddd;margin:6px 0}.note{color:#555;font-size:13px}
"""


def render_html(results: Mapping, images: Mapping[str, tuple[str, bytes]], notes: Sequence[str] = ()) -> str:
    """Self-contained ``report.html``; ``images`` is ``{caption: (mime type, bytes)}`` embedded as data: URIs."""
    e = html.escape
    X = 100 * results["claim"]["max_drop"]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{e(results['factor'])} study</title><style>{CSS}</style></head><body>",
        f"<h1>{e(results['factor'])} study</h1>",
        f"<p>Metric: {e(results['metric_title'])}. Reference value: <code>{e(results['reference'])}</code>. "
        f"Claim: no drop larger than {X:g} percentage points.</p>",
    ]
    vhead, vrows = verdict_rows(results)
    parts.append("<table class='verdict' id='verdict'><tr>" + "".join(f"<th>{e(h)}</th>" for h in vhead) + "</tr>")
    for r in vrows:
        cells = [f"<th>{e(r[0][0])}</th>", f"<td>{e(r[1][1])}</td>"]
        cells += [f"<td class='{VERDICT_CLASSES[a]}'>{e(a)}<small>{e(b)} pts</small></td>" for a, b in r[2:]]
        parts.append("<tr>" + "".join(cells) + "</tr>")
    parts.append("</table><ul>")
    parts += [f"<li>{e(s)}</li>" for s in summary_lines(results) + comparison_lines(results)]
    parts += ["</ul>", f"<p class='note'>Rule: {e(results['claim']['rule'])}. Bootstrap: "
              f"{results['bootstrap']['n_boot']} resamples of {results['bootstrap']['unit']}s, "
              f"seed {results['bootstrap']['seed']}.</p>"]
    for name in results["models"]:
        parts.append(f"<h2>{e(name)}</h2><table><tr>" + "".join(f"<th>{e(h)}</th>" for h in headers(results)) + "</tr>")
        for r in _table_rows(results, name):
            cls = {"holds": "ok", "fails": "bad"}
            cells = "".join(f"<td class='{cls.get(c, '')}'>{e(c)}</td>" for c in r)
            parts.append(f"<tr>{cells}</tr>")
        parts.append("</table>")
    for c in results.get("comparisons") or []:
        parts.append(f"<h2>{e(c['a'])} (A) against {e(c['b'])} (B): difference of the paired drops</h2><table><tr>"
                     + "".join(f"<th>{e(h)}</th>" for h in COMPARISON_HEADERS) + "</tr>")
        parts += ["<tr>" + "".join(f"<td>{e(x)}</td>" for x in r) + "</tr>" for r in _comparison_rows(c)]
        parts.append("</table>")
    for caption, (mime, data) in images.items():
        b64 = base64.b64encode(data).decode("ascii")
        parts.append(f"<h3>{e(caption)}</h3><img alt='{e(caption)}' src='data:{mime};base64,{b64}'>")
    if notes:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li class='note'>{e(n)}</li>" for n in notes) + "</ul>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def show_commands(out_dir: Path, conditions: Sequence[FrameCondition],
                  predictions: Mapping[str, Mapping[str | os.PathLike, Sequence[PoseEstimate]]]) -> list[str]:
    """Write each model's estimates per dataset as BOP19 CSVs under ``out_dir/show_results/`` and return, per
    dataset, the ``s2r show`` command that draws its frames with every model's worst instances first."""
    from eval.results import write_bop_results

    folder = out_dir / "show_results"
    lines = []
    for n, (root, split) in enumerate(sorted({(str(Path(c.root).resolve()), c.split) for c in conditions})):
        cmd = ["s2r", "show", root, "--split", split]
        for name, per_ds in predictions.items():
            ests = [e for r, es in per_ds.items() if str(Path(r).resolve()) == root for e in es]
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{name}_{n}_{Path(root).name}-{split}.csv"
            write_bop_results(path, ests)
            cmd += ["--results", f"{name}={path}"]
        cmd += ["--worst", "20", "--out", str(out_dir / f"show_{n}")]
        lines.append(f"look at the frames, ground truth and estimates: {shlex.join(cmd)}")
    return lines


def write_report(
    out_dir: str | os.PathLike,
    results: Mapping,
    conditions: Sequence[FrameCondition] | None = None,
    predictions: Mapping[str, Mapping[str | os.PathLike, Sequence[PoseEstimate]]] | None = None,
    notes: Sequence[str] = (),
    max_scenes: int = 1,
) -> dict[str, Path]:
    """Write ``results.json``, ``report.md``, ``report.html`` and the plot PNGs into ``out_dir``.

    With ``conditions`` and ``predictions`` a contact sheet of example frames is added.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"results": write_results_json(out / "results.json", results)}
    metric_png, drop_png = plot_metric(results), plot_drop(results)
    atomic_write_bytes(out / "plot_metric.png", metric_png)
    atomic_write_bytes(out / "plot_drop.png", drop_png)
    paths.update(plot_metric=out / "plot_metric.png", plot_drop=out / "plot_drop.png")
    unit = results.get("bootstrap", {}).get("unit", "scene")
    kind = "paired" if results.get("paired", True) else "unpaired"
    images = {
        f"{results['metric_title']} vs {results['factor']} (bootstrap interval over {unit}s)": ("image/png",
                                                                                               metric_png),
        f"{kind} drop vs {results['reference']}": ("image/png", drop_png),
    }
    if conditions and predictions:
        notes = [*notes, *show_commands(out, conditions, predictions)]
        sheet = contact_sheet(conditions, predictions, max_scenes=max_scenes, paired=results.get("paired", True))
        sheet = encode_image(sheet, "jpg")
        atomic_write_bytes(out / "contact_sheet.jpg", sheet)
        paths["contact_sheet"] = out / "contact_sheet.jpg"
        images["example frames: ground truth (green) and estimates (one colour per model)"] = ("image/jpeg", sheet)
    md = render_markdown(results, notes, [p.name for k, p in paths.items() if k != "results"])
    atomic_write_bytes(out / "report.md", md.encode())
    atomic_write_bytes(out / "report.html", render_html(results, images, notes).encode())
    paths.update(markdown=out / "report.md", html=out / "report.html")
    return paths
