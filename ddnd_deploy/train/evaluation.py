"""Evaluation of a depth network: predict depths with PyTorch and score them with
``ddnd_deploy.depth_metrics`` (the evaluate verb and the training loop's eval)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ddnd_deploy.data.sources import evaluation_set
from ddnd_deploy.depth_metrics import garg_crop_mask, image_metrics, mean_metrics
from ddnd_deploy.nn.checkpoint import load_checkpoint, load_model
from ddnd_deploy.nn.depthnet import build_model, disp_to_depth


@torch.no_grad()
def predict_depths(model, images: np.ndarray, min_depth: float, max_depth: float, batch_size: int = 8,
                   device: str = "cpu") -> np.ndarray:
    """Depth (N x H x W float32) of grayscale uint8 images N x H x W already at the model's input size."""
    model.eval()
    out = []
    for start in range(0, len(images), batch_size):
        x = torch.from_numpy(images[start:start + batch_size].astype(np.float32) / 255.0)[:, None].to(device)
        if getattr(getattr(model, "cfg", None), "in_chans", 1) == 3:  # an RGB model sees gray as R = G = B
            x = x.repeat(1, 3, 1, 1)
        disp = model(x)[0]
        _, depth = disp_to_depth(disp, min_depth, max_depth)
        out.append(depth[:, 0].cpu().numpy())
    return np.concatenate(out)


def evaluate_depths(model, images: np.ndarray, gt_depths, depth_range: tuple[float, float], min_depth: float,
                    max_depth: float, kitti_crop: bool = False, device: str = "cpu") -> dict[str, float]:
    """Mean metrics of ``model`` over images; gt may have another size (prediction resized to it)."""
    preds = predict_depths(model, images, min_depth, max_depth, device=device)
    per_image = []
    for pred, gt in zip(preds, gt_depths):
        gt = np.asarray(gt, dtype=np.float32)
        if pred.shape != gt.shape:
            # resize the disparity, not the depth, as monodepth2's evaluation does
            disp = F.interpolate(torch.from_numpy(1.0 / pred)[None, None], gt.shape, mode="bilinear",
                                 align_corners=False)[0, 0].numpy()
            pred = 1.0 / disp
        crop = garg_crop_mask(*gt.shape) if kitti_crop else None
        m = image_metrics(gt, pred, depth_range, crop)
        if m is not None:
            per_image.append(m)
    return mean_metrics(per_image)


def evaluate_checkpoint(source, data: str = "synthetic", preset: str | None = None, height: int | None = None,
                        width: int | None = None, eval_scenes: int = 16, untrained: bool = False) -> dict:
    """Metrics of a checkpoint (or official folder + preset) on a data spec.

    Returns ``{"model": metrics, "untrained": metrics (when asked), "data": name, "depth_range"}``;
    the disparity-to-depth range comes from the checkpoint's training metadata (0.1..100 m by default).
    """
    model, cfg = load_model(source, preset=preset, height=height, width=width)
    meta = load_checkpoint(source)[2] if Path(source).is_file() else {}
    min_depth, max_depth = float(meta.get("min_depth", 0.1)), float(meta.get("max_depth", 100.0))
    ev = evaluation_set(data, cfg.height, cfg.width, eval_scenes)
    out = {"data": ev.name, "depth_range": list(ev.depth_range), "min_depth": min_depth, "max_depth": max_depth,
           "model": evaluate_depths(model, ev.images, ev.depths, ev.depth_range, min_depth, max_depth, ev.kitti_crop)}
    if untrained:
        torch.manual_seed(0)
        fresh = build_model(cfg).eval()
        out["untrained"] = evaluate_depths(fresh, ev.images, ev.depths, ev.depth_range, min_depth, max_depth,
                                           ev.kitti_crop)
    return out
