"""Synthetic RGB-D scene generation with exact BOP ground truth.

``synth`` depends on neither ``posemodels`` nor ``eval``. Conventions have one owner each:

- camera frames, projection, rigid transforms, rotations: :mod:`synth.geometry`
- units and their conversion at I/O: :mod:`synth.units`
- random streams and per-scene seeds: :mod:`synth.seeds`
"""

__version__ = "0.1.0"
