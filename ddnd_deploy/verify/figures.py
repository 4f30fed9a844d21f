"""Verification figures (PNG): per-frame input / float depth / int8 depth / error, and the LSB histogram."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ddnd_deploy.control.obstacle_map import disp_to_depth
from ddnd_deploy.plotting import pyplot, save_png


def frame_figure(path: Path, frame: np.ndarray, ref_disp: np.ndarray, test_disp: np.ndarray, title: str) -> None:
    """Input, float depth, int8 depth and the relative depth error of one frame."""
    plt = pyplot()
    ref = disp_to_depth(ref_disp)
    test = disp_to_depth(np.clip(test_disp, 1e-6, 1.0))
    err = np.abs(test - ref) / ref
    fig, axes = plt.subplots(1, 4, figsize=(13, 2.8), dpi=80)
    vmin, vmax = (float(v) for v in np.percentile(ref, [2, 98]))
    panels = [
        (frame, "input", "gray", 0, 255),
        (ref, "float depth (m)", "magma_r", vmin, vmax),
        (test, "int8 depth (m)", "magma_r", vmin, vmax),
        (err, f"|rel. error| (max {err.max():.3f})", "viridis", 0, max(float(err.max()), 1e-6)),
    ]
    for ax, (img, name, cmap, lo, hi) in zip(axes, panels):
        im = ax.imshow(img, cmap=cmap, vmin=lo, vmax=hi)
        ax.set_title(name, fontsize=9)
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.035)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_png(fig, path)


def histogram_figure(path: Path, diffs: np.ndarray, title: str) -> None:
    """Bar chart of integer LSB differences (oracle minus ORT QDQ)."""
    plt = pyplot()
    values, counts = np.unique(diffs.astype(np.int64), return_counts=True)
    fig, ax = plt.subplots(figsize=(5, 3), dpi=80)
    ax.bar(values, counts / counts.sum(), color="#3b6ea8")
    ax.set_yscale("log")
    ax.set_xlabel("oracle - ORT QDQ (output LSBs)")
    ax.set_ylabel("fraction of elements")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_png(fig, path)

