"""Progress bars of long library runs (generation, labelling): tqdm when enabled, else a silent stand-in."""

from __future__ import annotations


class _NoBar:
    """The part of tqdm's interface the runs use, doing nothing."""

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, desc: str, enabled: bool, unit: str = "scene"):
    """A tqdm bar over ``total`` items, or a silent stand-in when disabled or there is nothing to do.

    tqdm is imported only when a bar is shown.
    """
    if not enabled or total == 0:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit)
