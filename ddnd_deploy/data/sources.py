"""Data specs -> training sequences and evaluation sets.

A spec names a source: ``synthetic`` (procedural scenes), ``kitti:ROOT`` (KITTI raw with
monodepth2 split files), ``folder:PATH`` (ordered frames with an intrinsics file) or
``video:FILE`` (a video with an intrinsics file beside it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddnd_deploy.data import scenes
from ddnd_deploy.data.folders import folder_eval_set, folder_sequence, video_sequence
from ddnd_deploy.data.kitti import kitti_sequences, kitti_test_set
from ddnd_deploy.data.triplets import Sequence, scene_sequences
from ddnd_deploy.depth_metrics import INDOOR_RANGE, KITTI_RANGE
from ddnd_deploy.errors import DDNDError


@dataclass
class EvalSet:
    """Images at the model size, ground-truth depths (any size), the depth range and crop rule."""

    images: np.ndarray
    depths: list[np.ndarray]
    depth_range: tuple[float, float]
    kitti_crop: bool
    name: str


def parse_spec(spec: str) -> tuple[str, str | None]:
    """'kind' or 'kind:path' -> (kind, path); raises DDNDError on an unknown kind."""
    kind, _, path = spec.partition(":")
    if kind not in ("synthetic", "kitti", "folder", "video"):
        raise DDNDError(f"unknown data '{spec}': use synthetic, kitti:PATH, folder:PATH or video:PATH")
    if kind != "synthetic" and not path:
        raise DDNDError(f"data '{spec}' needs a path: {kind}:PATH")
    return kind, path or None


def synthetic_eval_set(height: int, width: int, n_scenes: int = 16, n_frames: int = 48, every: int = 6,
                       first_seed: int | None = None) -> EvalSet:
    """Held-out procedural frames (seeds from ``scenes.EVAL_SEEDS``, never used in training)."""
    start = scenes.EVAL_SEEDS.start if first_seed is None else first_seed
    images, depths = [], []
    for seed in range(start, start + n_scenes):
        scene = scenes.make_scene(seed)
        poses = scenes.make_path(scene, n_frames, seed)
        for i in range(0, n_frames, every):
            img, depth = scenes.render(scene, poses[i], height, width)
            images.append(img)
            depths.append(depth)
    return EvalSet(np.stack(images), depths, INDOOR_RANGE, False, "synthetic")


def training_sequences(spec: str, height: int, width: int, n_scenes: int = 64, n_frames: int = 40,
                       first_seed: int = 0, progress: bool = True, cache_dir: str | None = None) -> list[Sequence]:
    """Training sequences of a data spec, every frame resized to ``height`` x ``width``."""
    kind, path = parse_spec(spec)
    if kind == "synthetic":
        if not (scenes.TRAIN_SEEDS.start <= first_seed and first_seed + n_scenes <= scenes.TRAIN_SEEDS.stop):
            raise DDNDError(f"training scene seeds must lie in {scenes.TRAIN_SEEDS}")
        return scene_sequences(range(first_seed, first_seed + n_scenes), n_frames, height, width, progress=progress,
                               cache_dir=cache_dir)
    if kind == "kitti":
        return kitti_sequences(path, "eigen_zhou", "train", height, width)

    return [folder_sequence(path, height, width) if kind == "folder" else video_sequence(path, height, width)]


def evaluation_set(spec: str, height: int, width: int, n_scenes: int = 16) -> EvalSet:
    """The evaluation images and ground truth of a data spec."""
    kind, path = parse_spec(spec)
    if kind == "synthetic":
        return synthetic_eval_set(height, width, n_scenes=n_scenes)
    if kind == "kitti":
        images, depths = kitti_test_set(path, height, width)
        return EvalSet(images, depths, KITTI_RANGE, True, "kitti-eigen")

    images, depths = folder_eval_set(path, height, width)
    return EvalSet(images, depths, INDOOR_RANGE, False, f"folder:{path}")
