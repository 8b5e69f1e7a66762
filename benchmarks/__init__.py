"""Benchmark scripts: they print figures, they are not tests and they are not shipped in the wheel.

Run them from the repository root as modules, ``python -m benchmarks.<script> --help``:

- ``bench_generate``: generation throughput (frames/s with everything written, CPU ms per stage);
- ``bench_render``: rendering throughput on the real LM-O meshes;
- ``bench_scale``: local worker scaling and the Ray backend's overhead;
- ``bench_scoring``: time to score estimates with ADD(-S) and BOP19 MSSD + MSPD;
- ``bench_detector``, ``bench_g2l``, ``bench_pointposenet``, ``bench_fsnet``, ``bench_icp``: the pose pipelines'
  accuracy and speed.

Their reports, with the commands and the machines that gave each figure, are in ``docs/benchmarks/``. Inputs
(datasets, runs, output folders) are arguments; the one default is the real LM-O slice of the shared folder
beside the repository (:data:`SHARED_LMO`, as the tests read it), used when present.
"""

from pathlib import Path

SHARED_LMO = Path(__file__).resolve().parents[1].parent / "shared" / "real" / "lmo"
