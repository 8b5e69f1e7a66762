"""What a run of ``s2r validate`` records: :class:`Problem` findings, collected per dataset by :class:`Collector`,
about :class:`Frame` records (one frame's JSON records and files). Used by :mod:`synth.validate` (files, JSON,
headers, poses) and :mod:`synth.validate_content` (decoded images, rendered silhouettes, model meshes).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from synth.bop_records import ERROR


@dataclass(frozen=True)
class Problem:
    """One finding.

    Attributes:
        file: path relative to the dataset root (``"."`` for the root itself).
        frame: image id it concerns, or None.
        check: short category, e.g. ``missing-file``, ``truncated-image``, ``pose-units``.
        message: what is wrong, with the values, and where possible what to do.
        level: ``"error"`` or ``"warning"`` (warnings do not fail validation).
    """

    file: str
    frame: int | None
    check: str
    message: str
    level: str = ERROR

    def __str__(self) -> str:
        where = self.file if self.frame is None else f"{self.file} [frame {self.frame}]"
        return f"{self.level.upper()} {where}: {self.check}: {self.message}"


class Collector:
    """The problems of one run, with paths relative to the dataset root."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.problems: list[Problem] = []

    def rel(self, p: Path) -> str:
        try:
            return p.relative_to(self.root).as_posix() or "."
        except ValueError:
            return str(p)

    def add(self, path: Path, frame: int | None, check: str, message: str, level: str = ERROR) -> None:
        self.problems.append(Problem(self.rel(path), frame, check, message, level))


@dataclass
class Frame:
    """One frame to check: its scene folder, JSON records and the files found for it (None: missing)."""

    scene_dir: Path
    im_id: int
    cam: dict
    gt: list[dict]
    info: list[dict | None] | None
    rgb: Path | None
    depth: Path | None
    masks: dict[str, list[Path | None]]
