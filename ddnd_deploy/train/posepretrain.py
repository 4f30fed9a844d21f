"""Pose pretraining: PoseNet learns ego-motion from procedural scenes' exact poses.

The paper's PoseNet starts from ImageNet weights (monodepth2); none can be fetched here.
``--pose-pretrain-steps N`` is the stand-in: N supervised steps of PoseNet alone on procedural
scenes, whose poses the renderer knows, before the self-supervised training (in which the depth
network never sees a label and PoseNet learns from the photometric loss alone).

What it buys, measured (models/README.md): 300 steps give the right translation direction
(cosine 0.986) but not the frame-to-frame rotation (0.02 rad left of 0.033) nor the step length
(about 40% off); at 128x160 those errors shift pixels as much as the depth parallax does, and
the depth network did not learn in 200 steps after it. The shipped model therefore trains with
exact poses (``--pose-source gt``).

``pose_loss`` compares the two target-to-source transforms PoseNet predicts for a triplet with
the exact ones; ``pose_agreement`` reports how close they are.
"""

from __future__ import annotations

import math
import sys

import torch
from tqdm import tqdm

from ddnd_deploy.train.geometry import pose_to_matrix


def predict_relative_poses(posenet, frames: torch.Tensor) -> torch.Tensor:
    """PoseNet on a batch of triplets (B x 3 x C x H x W) -> B x 2 x 4 x 4 target-to-source poses.

    Same pairing as training: (t-1, t) inverted for the previous frame, (t, t+1) for the next.
    """
    prev, target, nxt = frames[:, 0], frames[:, 1], frames[:, 2]
    b = frames.shape[0]
    axis_angle, translation = posenet(torch.cat([prev, target]), torch.cat([target, nxt]))
    t_prev = pose_to_matrix(axis_angle[:b], translation[:b], invert=True)
    t_next = pose_to_matrix(axis_angle[b:], translation[b:])
    return torch.stack([t_prev, t_next], dim=1)


ROTATION_WEIGHT = 10.0


def pose_loss(pred: torch.Tensor, exact: torch.Tensor, rotation_weight: float = ROTATION_WEIGHT) -> torch.Tensor:
    """L1 between predicted and exact B x 2 x 4 x 4 poses: rotation entries (weighted) + translation.

    Frame-to-frame rotations are small (about 0.03 rad here), so unweighted matrix entries let
    PoseNet settle on the identity rotation; the weight makes a rotation error of 0.01 rad cost
    about as much as a translation error of a third of a typical 0.08 m step.
    """
    rot = (pred[..., :3, :3] - exact[..., :3, :3]).abs().mean()
    trans = (pred[..., :3, 3] - exact[..., :3, 3]).abs().mean()
    return rotation_weight * rot + trans


@torch.no_grad()
def pose_agreement(pred: torch.Tensor, exact: torch.Tensor) -> dict[str, float]:
    """Translation direction cosine, relative translation-length error and rotation error (rad)."""
    tp, te = pred[..., :3, 3].reshape(-1, 3), exact[..., :3, 3].reshape(-1, 3)
    cos = torch.nn.functional.cosine_similarity(tp, te, dim=1, eps=1e-9).mean()
    length = ((tp.norm(dim=1) - te.norm(dim=1)).abs() / te.norm(dim=1).clamp_min(1e-9)).mean()
    r_rel = pred[..., :3, :3].reshape(-1, 3, 3) @ exact[..., :3, :3].reshape(-1, 3, 3).transpose(1, 2)
    trace = r_rel.diagonal(dim1=1, dim2=2).sum(dim=1)
    angle = torch.arccos(((trace - 1) / 2).clamp(-1.0, 1.0)).mean()
    return {"t_cos": float(cos), "t_len_err": float(length), "rot_err": float(angle)}


def pretrain_posenet(posenet, dataset, steps: int, batch_size: int = 8, lr: float = 1e-3, seed: int = 0,
                     device="cpu", progress: bool = True) -> dict[str, float]:
    """``steps`` AdamW steps of supervised pose learning on a dataset with ``rel_poses``.

    Cosine schedule from ``lr`` to ``lr / 20``; inputs are the augmented frames (jitter and flips,
    with the poses mirrored to match). Returns the agreement over the last (up to) 50 steps.
    """
    generator = torch.Generator().manual_seed(seed + 7919)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True,
                                         drop_last=len(dataset) >= batch_size, generator=generator)
    optimizer = torch.optim.AdamW(posenet.parameters(), lr=lr, weight_decay=1e-4)
    posenet.train()
    bar = tqdm(total=steps, desc="pretrain PoseNet", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    step, recent, epoch = 0, [], 0
    while step < steps:
        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(10_000 + epoch)
        for batch in loader:
            if step >= steps:
                break
            for group in optimizer.param_groups:
                group["lr"] = lr / 20 + (lr - lr / 20) * 0.5 * (1 + math.cos(math.pi * step / steps))
            exact = batch["rel_poses"].to(device)
            pred = predict_relative_poses(posenet, batch["frames_aug"].to(device))
            loss = pose_loss(pred, exact)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            recent = (recent + [pose_agreement(pred.detach(), exact)])[-50:]
            bar.update(1)
            bar.set_postfix({"pose_l1": f"{loss.item():.4f}", "t_cos": f"{recent[-1]['t_cos']:.3f}"})
        epoch += 1
    bar.close()
    return {k: sum(r[k] for r in recent) / max(len(recent), 1) for k in ("t_cos", "t_len_err", "rot_err")}
