"""The HTML of ``s2r show``: one file, no script, no network; a section per frame, shown one at a time.

Each frame is a ``<section id="f-...">``; CSS's ``:target`` shows the section the address names and hides the
index then (``#f-s000002_i000003`` opens that frame), so one file behaves as a page per frame with thumbnails
linking to them. Pictures are files under ``img/`` beside the page.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence

from eval.overlays import GT_COLOR, INVALID_DEPTH_COLOR, est_color
from eval.protocols.add import ADD_FRACTION
from eval.protocols.bop import BOP_THRESHOLDS
from eval.show_records import EstimateErrors, FrameKey, FramePictures, Instance, InstanceKey, ResultsFile, frame_stem
from eval.studies.conditions import FrameCondition
from synth.bop import BopDataset
from synth.units import MM_PER_M

CSS = """
body { font-family: sans-serif; margin: 1em 1.5em; color: #222; }
a { color: #0645ad; }
.legend span.sw { display: inline-block; width: 1.2em; height: 0.8em; margin: 0 0.3em 0 1em; vertical-align: middle; }
.thumbs a { display: inline-block; margin: 3px; text-align: center; font-size: 0.75em; text-decoration: none; }
.thumbs img { display: block; width: 240px; }
section.frame { display: none; }
section.frame:target { display: block; }
body:has(section.frame:target) #index, body:has(section.frame:target) header { display: none; }
.panels { display: flex; flex-wrap: wrap; }
.panels figure { width: 460px; margin: 0.3em; }
.panels img { width: 100%; }
figcaption { font-size: 0.8em; }
.siblings figure { display: inline-block; margin: 0.2em; }
.siblings img { width: 240px; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.5em; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
td.pass { color: #070; } td.fail { color: #b00; font-weight: bold; }
nav a { margin-right: 1em; }
"""


def _rgb(c) -> str:
    return "#{:02x}{:02x}{:02x}".format(*c)


def _mm(x: float) -> str:
    return "missed" if not math.isfinite(x) else f"{x * MM_PER_M:.1f}"


def anchor(key: FrameKey) -> str:
    return "f-" + frame_stem(key)


def _frame_name(key: FrameKey) -> str:
    return f"scene {key[0]}, image {key[1]}"


def _error_cells(err: EstimateErrors | None) -> str:
    if err is None:
        return "<td class=n>-</td>" * 4
    ok = "pass" if err.add_s_pass else "fail"
    n = len(BOP_THRESHOLDS)
    return (f"<td class=n>{_mm(err.add_s)}</td><td class={ok}>{ok}</td><td class=n>{_mm(err.mssd)}</td>"
            f"<td class=n>{round(err.mssd_recall * n)}/{n}</td>")


def _instance_table(insts: Sequence[Instance], res: Sequence[ResultsFile],
                    errors: Sequence[Mapping[InstanceKey, EstimateErrors]], ranks: Mapping[InstanceKey, int]) -> str:
    e = html.escape
    head = "<tr><th>worst #</th><th>GT #</th><th>obj_id</th><th>visib_fract</th>"
    head += "".join(f"<th>{e(r.name)} ADD(-S) mm</th><th>&lt; {ADD_FRACTION:g} d</th><th>{e(r.name)} MSSD mm</th>"
                    f"<th>MSSD recall</th>" for r in res) + "</tr>"
    rows = []
    for i in insts:
        cells = (f"<td class=n>{ranks.get(i.key, '')}</td><td class=n>{i.gt_index}</td><td class=n>{i.obj_id}</td>"
                 f"<td class=n>{i.visib_fract:.3f}</td>")
        cells += "".join(_error_cells(errs.get(i.key)) for errs in errors)
        rows.append(f"<tr id='{anchor((i.scene_id, i.im_id))}-g{i.gt_index}'>{cells}</tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def render_page(
    dataset: BopDataset,
    split: str,
    keys: Sequence[FrameKey],
    pictures: Mapping[FrameKey, FramePictures],
    shown: Mapping[FrameKey, Sequence[Instance]],
    res: Sequence[ResultsFile],
    errors: Sequence[Mapping[InstanceKey, EstimateErrors]],
    worst: Sequence[Instance],
    siblings: Mapping[FrameKey, Sequence[FrameCondition]],
) -> str:
    """The whole ``index.html``: legend, notes, the ``--worst`` table, thumbnails, then one section per frame."""
    e = html.escape
    ranks = {i.key: n + 1 for n, i in enumerate(worst)}
    legend = (f"<span class=sw style='background:{_rgb(GT_COLOR)}'></span>ground truth (visible silhouette, "
              f"obj_id)")
    legend += "".join(f"<span class=sw style='background:{_rgb(est_color(r))}'></span>{e(f.name)} "
                      f"(<code>{e(str(f.path))}</code>)" for r, f in enumerate(res))
    legend += f"<span class=sw style='background:{_rgb(INVALID_DEPTH_COLOR)}'></span>no depth measurement"
    notes = [f"{len(keys)} frame(s) of {len(shown)} with shown instances"]
    if res:
        notes.append(f"errors as s2r evaluate computes them (eval.protocols): ADD(-S) with its matching, pass = "
                     f"ADD(-S) &lt; {ADD_FRACTION:g} x diameter; MSSD of the same match; MSSD recall = BOP19 "
                     f"thresholds (0.05-0.5 x diameter) at which BOP19's matching found the instance")
    notes += [e(f"warning: {w}") for f in res for w in f.warnings]
    parts = ["<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>",
             f"<title>s2r show {e(dataset.root.name)} {e(split)}</title><style>{CSS}</style></head><body>",
             f"<header><h1>s2r show: <code>{e(str(dataset.root))}</code> split {e(split)}</h1>",
             f"<p class=legend>{legend}</p>", "<ul>" + "".join(f"<li>{n}</li>" for n in notes) + "</ul></header>",
             "<div id=index>"]
    if worst:
        rows = []
        for n, i in enumerate(worst):
            err = errors[0][i.key]
            rows.append(f"<tr><td class=n>{n + 1}</td><td><a href='#{anchor((i.scene_id, i.im_id))}'>"
                        f"{_frame_name((i.scene_id, i.im_id))}</a></td><td class=n>{i.gt_index}</td>"
                        f"<td class=n>{i.obj_id}</td><td class=n>{i.visib_fract:.3f}</td>{_error_cells(err)}</tr>")
        parts.append(f"<h2>The {len(worst)} worst instances of {e(res[0].name)} (largest ADD(-S) / diameter)</h2>"
                     "<table><tr><th>#</th><th>frame</th><th>GT #</th><th>obj_id</th><th>visib_fract</th>"
                     f"<th>ADD(-S) mm</th><th>&lt; {ADD_FRACTION:g} d</th><th>MSSD mm</th><th>MSSD recall</th></tr>"
                     + "".join(rows) + "</table>")
    parts.append("<h2>Frames</h2><div class=thumbs>")
    for k in keys:
        parts.append(f"<a href='#{anchor(k)}'><img loading=lazy alt='{_frame_name(k)}' "
                     f"src='img/{pictures[k].thumb}'>{_frame_name(k)}</a>")
    parts.append("</div></div>")
    for n, k in enumerate(keys):
        nav = "<nav><a href='#index'>index</a>"
        if n > 0:
            nav += f"<a href='#{anchor(keys[n - 1])}'>previous</a>"
        if n + 1 < len(keys):
            nav += f"<a href='#{anchor(keys[n + 1])}'>next</a>"
        nav += "</nav>"
        figs = "".join(f"<figure><img loading=lazy alt='{e(name)}' src='img/{e(f)}'><figcaption>{e(cap)}"
                       f"</figcaption></figure>" for name, f, cap in pictures[k].panels)
        sib = ""
        sibs = [c for c in siblings.get(k, ()) if (c.scene_id, c.im_id) in pictures]
        if len(sibs) > 1:
            sib = (f"<h3>The same view under each {e(sibs[0].factor)}</h3><div class=siblings>" + "".join(
                f"<figure><a href='#{anchor((c.scene_id, c.im_id))}'><img loading=lazy alt='{e(c.value)}' "
                f"src='img/{pictures[(c.scene_id, c.im_id)].thumb}'></a><figcaption>{e(c.value)}"
                f"{' (this frame)' if (c.scene_id, c.im_id) == k else ''}</figcaption></figure>" for c in sibs)
                + "</div>")
        value = next((c.value for c in siblings.get(k, ()) if (c.scene_id, c.im_id) == k), None)
        title = _frame_name(k) + (f" ({e(value)})" if value is not None else "")
        parts.append(f"<section class=frame id='{anchor(k)}'>{nav}<h2>{title}</h2><p class=legend>{legend}</p>"
                     f"<div class=panels>{figs}</div>"
                     f"{sib}{_instance_table(shown[k], res, errors, ranks)}</section>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
