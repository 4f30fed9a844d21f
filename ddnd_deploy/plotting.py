"""The one place figures are drawn and written: matplotlib on the Agg backend, PNGs written
atomically and without a version string, so identical inputs give identical files.

``verify`` (per-frame depth and LSB histograms) and ``sim`` (trajectories) both draw with it.
"""

from __future__ import annotations

from pathlib import Path

from ddnd_deploy.fileio import atomic_path

PNG_META = {"Software": None}  # no version string: identical inputs give identical files


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    # imported here, not at the top: matplotlib costs about a second and only figure writers need it
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` as a PNG (atomically) and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata=PNG_META)
    pyplot().close(fig)
