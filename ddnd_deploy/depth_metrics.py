"""Depth metrics and depth ranges: the seven standard metrics with per-image median scaling
(Eigen et al., the monodepth2 protocol), the KITTI crop and the ranges of each dataset family.

Pure numpy, so that ``data`` (the ranges of its evaluation sets), ``train`` (evaluation) and
``verify`` (float against int8 depth) all read the same definitions.
"""

from __future__ import annotations

import numpy as np

METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
# Depth ranges used to mask the ground truth and clip the prediction, per dataset family.
KITTI_RANGE = (1e-3, 80.0)
INDOOR_RANGE = (0.1, 20.0)


def depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Metrics between matching 1-D arrays of valid ground-truth and predicted depths."""
    ratio = np.maximum(gt / pred, pred / gt)
    log_diff = np.log(gt) - np.log(pred)
    return {
        "abs_rel": float(np.mean(np.abs(gt - pred) / gt)),
        "sq_rel": float(np.mean((gt - pred) ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean((gt - pred) ** 2))),
        "rmse_log": float(np.sqrt(np.mean(log_diff**2))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25**2)),
        "a3": float(np.mean(ratio < 1.25**3)),
    }


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """The Garg/Eigen crop used for KITTI evaluation, as a boolean H x W mask."""
    mask = np.zeros((height, width), dtype=bool)
    top, bottom = int(0.40810811 * height), int(0.99189189 * height)
    left, right = int(0.03594771 * width), int(0.96405229 * width)
    mask[top:bottom, left:right] = True
    return mask


def image_metrics(gt_depth: np.ndarray, pred_depth: np.ndarray, depth_range: tuple[float, float],
                  crop: np.ndarray | None = None) -> dict[str, float] | None:
    """Metrics of one image: mask gt to the range (and crop), median-scale, clip pred to the range."""
    lo, hi = depth_range
    valid = (gt_depth > lo) & (gt_depth < hi) & np.isfinite(gt_depth)
    if crop is not None:
        valid &= crop
    if not valid.any():
        return None
    gt, pred = gt_depth[valid].astype(np.float64), pred_depth[valid].astype(np.float64)
    pred = pred * (np.median(gt) / np.median(pred))
    return depth_errors(gt, np.clip(pred, lo, hi))


def mean_metrics(per_image: list[dict[str, float]]) -> dict[str, float]:
    """Average per-image metrics; adds ``n_images``."""
    out = {k: float(np.mean([m[k] for m in per_image])) for k in METRIC_KEYS}
    out["n_images"] = len(per_image)
    return out


def format_table(rows: dict[str, dict[str, float]]) -> str:
    """A fixed-width table: one row per named result, the seven metrics and the image count."""
    head = f"{'model':<28}" + "".join(f"{k:>10}" for k in METRIC_KEYS) + f"{'images':>8}"
    lines = [head, "-" * len(head)]
    for name, m in rows.items():
        lines.append(f"{name:<28}" + "".join(f"{m[k]:>10.4f}" for k in METRIC_KEYS) + f"{m['n_images']:>8d}")
    return "\n".join(lines)
