"""Benchmark scripts: they print figures, they are not tests and they are not shipped in the wheel.

Run them from the repository root as modules, ``python -m benchmarks.<script> --help``:

- ``bench_generate``: generation throughput (frames/s with everything written, CPU ms per stage);
- ``bench_render``: rendering throughput on the real LM-O meshes;
- ``bench_scale``: local worker scaling and the Ray backend's overhead;
- ``bench_scoring``: time to score estimates with ADD(-S) and BOP19 MSSD + MSPD;
- ``bench_study_scoring``: a study's scoring time per estimate (ADD(-S), MSSD, MSPD, VSD) on a generated stress
  set, against an older checkout;
- ``bench_detector``, ``bench_g2l``, ``bench_pointposenet``, ``bench_fsnet``, ``bench_icp``: the pose pipelines'
  accuracy and speed;
- ``fsnet_red_vector``: whether FS-Net's red vector can be learnt from the centred object points (a PointNet probe);
- ``bench_precision``: training-step time in fp32 and bf16 per pipeline and width, and an fp32/bf16 parity run.

Their accuracy figures come from ``s2r evaluate`` on results files they write under ``--out`` (outside the
repository), with ``s2r predict``'s writer or ``s2r predict`` itself, both run in-process by :mod:`benchmarks.figures`;
each script prints the equivalent ``s2r`` commands.

Their reports, with the commands and the machines that gave each figure, are in ``docs/benchmarks/``. Inputs
(datasets, runs, output folders) are arguments. Like the ``s2r`` command line these scripts read ``$BOP_PATH``
(configs' ``${BOP_PATH}``); as in the tests it defaults to the shared folder beside the repository
(``../shared/real``), and the real LM-O slice :data:`LMO_ROOT` under it is used when present.
"""

from __future__ import annotations

import os
from pathlib import Path

BOP_PATH = Path(os.environ.get("BOP_PATH") or Path(__file__).resolve().parents[1].parent / "shared" / "real")
LMO_ROOT = BOP_PATH / "lmo"


def config_variables() -> dict[str, str]:
    """What ``${NAME}`` in a scene config expands from: the environment, with :data:`BOP_PATH` as above."""
    return {**os.environ, "BOP_PATH": str(BOP_PATH)}
