"""The three thesis pipelines at equal budgets: ``python -m benchmarks.bench_equal_budget --data DIR --test TEST
--epochs E --out OUT``.

Trains PointPoseNet, G2L-Net and FS-Net (instance level, every object its own class, as in thesis Table 5.5) from
scratch on the same training split of DIR for the same number of epochs, so each sees the same training objects
the same number of times (the objects of an epoch are the split's GT instances above the data cut's visibility
threshold; the script prints each run's count from its own log line, and the table's "samples seen" is that count x
epochs). Each is then scored the same way on the test split of TEST, network alone and with depth ICP
(``s2r predict --icp``, not in the thesis): ``s2r predict RUN/last.pt --data TEST --split test --boxes gt`` and
``s2r evaluate add TEST CSV --split test --min-visib 0.5``. Every figure comes from those commands, which are
printed as they run, so any row can be re-made by hand.

The pipelines keep their own data cuts and the settings of their zoo models (width ``small``; PointPoseNet 512
points in the jittered box, G2L-Net 128 points in the sphere, FS-Net 256 points, ``rot_head=pointwise_xyz``), batch
16, Adam with a cosine schedule, one torch thread. A run folder that already holds a finished run is reused and an
interrupted one is resumed (``--resume``), so the script can be stopped and started again. Prints a Markdown table;
``--json`` writes the figures. A benchmark that prints figures, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

PIPELINES = ("pointposenet", "g2l", "fsnet")
NAMES = {"pointposenet": "PointPoseNet", "g2l": "G2L-Net", "fsnet": "FS-Net (instance level)"}
# (lr, extra `s2r train` arguments) of each pipeline: the settings of its zoo model's first stage
SETTINGS = {
    "pointposenet": (1e-3, ["--set", "width=small", "--data-set", "num_points=512", "--data-set", "sphere=false",
                            "--box-source", "jitter"]),
    "g2l": (2e-3, ["--set", "width=small", "--data-set", "num_points=128"]),
    "fsnet": (1e-3, ["--set", "widths=small", "--set", "support_num=3", "--set", "neighbours=8",
                     "--set", "rot_head=pointwise_xyz", "--data-set", "num_points=256"]),
}
OBJECTS_LINE = re.compile(r"train \w+: (\d+) objects")


def _s2r() -> list[str]:
    return [sys.executable, "-m", "posemodels.commands"]


def _run(cmd: list[str], log: Path | None = None) -> str:
    """Run an ``s2r`` command (printed first); its stdout, also appended to ``log``; exit on failure."""
    shown = shlex.join(["s2r", *cmd[3:]] if cmd[:3] == _s2r() else cmd)
    print(f"$ {shown}", flush=True)
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if log is not None:
        with log.open("a", encoding="utf-8") as f:
            f.write(f"$ {shown}\n{proc.stdout}")
    if proc.returncode != 0:
        sys.exit(f"bench_equal_budget: failed (exit {proc.returncode}): {shown}\n{proc.stdout[-2000:]}")
    return proc.stdout


def fsnet_objects(data: Path) -> list[str]:
    """``--set`` arguments that make FS-Net instance level on ``data``'s meshes (classes = objects)."""
    from posemodels.fsnet import objects_table
    from synth.assets.io import load_bop_models

    classes, objects = objects_table(load_bop_models(data / "models"), instance_level=True)
    return ["--set", f"classes={json.dumps(classes)}", "--set", f"objects={json.dumps(objects)}"]


def history(run: Path) -> list[dict]:
    """The epoch records of ``run``'s ``log.jsonl`` (none when it has no log yet)."""
    log = run / "log.jsonl"
    if not log.is_file():
        return []
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]


def train(pipeline: str, args: argparse.Namespace, run: Path) -> int:
    """Train (or resume) ``pipeline`` into ``run``; the number of training objects per epoch."""
    lr, extra = SETTINGS[pipeline]
    if pipeline == "fsnet":
        extra = [*extra, *fsnet_objects(Path(args.data))]
    log = run.parent / f"{pipeline}_train.log"
    done = len(history(run))
    if done >= args.epochs and (run / "last.pt").is_file():
        print(f"{pipeline}: {run} holds {done} epochs: reused", flush=True)
    else:
        cmd = [*_s2r(), "train", pipeline, "--data", str(args.data), "--out", str(run), "--epochs", str(args.epochs),
               "--batch-size", "16", "--lr", f"{lr:g}", "--threads", str(args.threads), "--workers", "1",
               "--val-max", "150", "--seed", str(args.seed), "--quiet", *extra]
        if (run / "last.pt").is_file():
            cmd.append("--resume")
        _run(cmd, log)
    counts = OBJECTS_LINE.findall(log.read_text()) if log.is_file() else []
    if not counts:
        sys.exit(f"bench_equal_budget: {log} does not say how many objects {pipeline} trained on")
    return int(counts[-1])


def score(pipeline: str, args: argparse.Namespace, run: Path, icp: bool) -> dict:
    """``s2r predict`` (GT boxes) and ``s2r evaluate add`` (visib >= 0.5) on the test split -> its scores.json."""
    tag = f"{pipeline}{'icp' if icp else ''}"
    csv = run.parent / f"{tag}_eval-test.csv"
    out = run.parent / f"eval_{tag}"
    if not (out / "scores.json").is_file():
        _run([*_s2r(), "predict", str(run / "last.pt"), "--data", str(args.test), "--split", "test", "--boxes", "gt",
              "--min-visib", "0", "--threads", str(args.threads), "--out", str(csv), *(["--icp"] if icp else [])])
        _run([*_s2r(), "evaluate", "add", str(args.test), str(csv), "--split", "test", "--min-visib",
              str(args.min_visib), "--out", str(out), "--quiet"])
    return json.loads((out / "scores.json").read_text())


def table(rows: list[dict]) -> str:
    objs = sorted({o for r in rows for o in r["per_object"]}, key=int)
    head = ("| pipeline | epochs | training objects | samples seen | training s | ADD(-S), visib >= 0.5 | + ICP | "
            f"per object ({', '.join(objs)}), network alone |")
    lines = [head, "|" + " --- |" * 8]
    for r in rows:
        per = ", ".join(f"{100 * r['per_object'].get(o, float('nan')):.0f}" for o in objs)
        lines.append(f"| {NAMES[r['pipeline']]} | {r['epochs']} | {r['objects']:,} | {r['samples_seen']:,} | "
                     f"{r['train_s']:.0f} | {100 * r['add_s']:.1f} % ({r['instances']}) | "
                     f"{100 * r['add_s_icp']:.1f} % | {per} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset whose train split the three pipelines train on")
    p.add_argument("--test", required=True, help="dataset whose test split scores them")
    p.add_argument("--epochs", type=int, required=True, help="epochs of each pipeline (the equal budget)")
    p.add_argument("--out", required=True, help="folder of the runs, results and scores (reused on a re-run)")
    p.add_argument("--pipelines", nargs="+", default=list(PIPELINES), choices=PIPELINES)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-visib", type=float, default=0.5)
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    if args.epochs < 1:
        p.error(f"--epochs {args.epochs}: must be >= 1")
    for flag, path in (("--data", args.data), ("--test", args.test)):
        if not (Path(path) / "models").is_dir():
            p.error(f"{flag} {path}: not a dataset folder (no models/)")
    from synth.machine import describe_machine

    print(f"machine: {describe_machine()}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for pipeline in args.pipelines:
        run = out / pipeline
        n = train(pipeline, args, run)
        epochs = history(run)
        plain, icp = score(pipeline, args, run, False), score(pipeline, args, run, True)
        rows.append({"pipeline": pipeline, "epochs": args.epochs, "objects": n, "samples_seen": n * args.epochs,
                     "train_s": sum(float(h.get("seconds", 0.0)) for h in epochs),
                     "add_s": plain["add_s_accuracy"], "add_s_icp": icp["add_s_accuracy"],
                     "instances": plain["instances"],
                     "per_object": {k: v["add_s_accuracy"] for k, v in plain["per_object"].items()}})
        print(table(rows[-1:]), flush=True)
    print("\n" + table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": describe_machine(), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
