"""KITTI raw with monodepth2 split files, read as grayscale.

Layout under ROOT::

    ROOT/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000.png (or .jpg)
    ROOT/splits/eigen_zhou/{train,val}_files.txt    lines: "2011_09_26/..._sync 123 l"
    ROOT/splits/eigen/test_files.txt
    ROOT/splits/eigen/gt_depths.npz                 one depth map per test line ("data" or arr_N; no pickle)

Side ``l`` is camera 2 (image_02), ``r`` camera 3. Intrinsics are monodepth2's normalised
KITTI matrix, shared by all drives.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from ddnd_deploy.data.folders import read_image
from ddnd_deploy.data.triplets import Sequence
from ddnd_deploy.errors import DDNDError

KITTI_K_NORM = np.array([[0.58, 0.0, 0.5], [0.0, 1.92, 0.5], [0.0, 0.0, 1.0]])
SIDES = {"l": "image_02", "r": "image_03"}


def read_split(root: Path, split: str, which: str) -> list[tuple[str, int, str]]:
    """Lines of ``splits/SPLIT/WHICH_files.txt`` as (drive folder, frame index, side)."""
    path = root / "splits" / split / f"{which}_files.txt"
    if not path.is_file():
        raise DDNDError(f"KITTI split file not found: {path} (copy monodepth2's splits/ into {root})")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 3 or parts[2] not in SIDES or not parts[1].isdigit():
            raise DDNDError(f"{path}:{n}: expected 'DRIVE_FOLDER FRAME_INDEX l|r', got '{line}'")
        out.append((parts[0], int(parts[1]), parts[2]))
    return out


def frame_path(root: Path, folder: str, index: int, side: str) -> Path:
    """The image file of one frame (PNG, or JPEG as monodepth2 converts them)."""
    base = root / folder / SIDES[side] / "data" / f"{index:010d}"
    for suffix in (".png", ".jpg"):
        if base.with_suffix(suffix).is_file():
            return base.with_suffix(suffix)
    raise DDNDError(f"KITTI frame missing: {base}.png (or .jpg)")


def kitti_sequences(root: str, split: str, which: str, height: int, width: int) -> list[Sequence]:
    """One lazily read Sequence per (drive, side), targets restricted to the split's lines."""
    root_p = Path(root)
    by_drive: dict[tuple[str, str], list[int]] = {}
    for folder, index, side in read_split(root_p, split, which):
        by_drive.setdefault((folder, side), []).append(index)
    sequences = []
    for (folder, side), centres in sorted(by_drive.items()):
        data = root_p / folder / SIDES[side] / "data"
        if not data.is_dir():
            raise DDNDError(f"KITTI drive folder missing: {data}")
        n_frames = max(int(p.stem) for p in data.iterdir() if p.stem.isdigit()) + 1

        def load(i, folder=folder, side=side):
            return read_image(frame_path(root_p, folder, i, side), height, width)

        sequences.append(Sequence(n_frames, KITTI_K_NORM.copy(), load, None, f"{folder}:{side}", sorted(centres)))
    return sequences


def read_gt_depths(path: Path) -> list[np.ndarray]:
    """Ground-truth depth maps from ``gt_depths.npz``, read without pickle.

    Accepted layouts: ``data`` as one numeric (N, H, W) array, or one numeric array per map
    under ``arr_0``, ``arr_1``, ... (what ``np.savez(path, *maps)`` writes). monodepth2's own
    export stores ``data`` as an object array, which only pickle can read (and pickle runs
    code); such a file is refused with the one command that converts it.
    """
    if not path.is_file():
        raise DDNDError(f"KITTI ground truth not found: {path} (run monodepth2's export_gt_depth.py)")
    convert = (f"convert a file you trust once with: python3 -c \"import numpy as np; "
               f"d = np.load('{path}', allow_pickle=True)['data']; np.savez_compressed('{path}', *d)\"")
    if not zipfile.is_zipfile(path):
        raise DDNDError(f"cannot read {path}: not a numpy .npz file (give the gt_depths.npz that monodepth2 exports)")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "data" in z:
                maps = list(z["data"])
            else:
                keys = sorted((k for k in z.files if k.startswith("arr_") and k[4:].isdigit()),
                              key=lambda k: int(k[4:]))
                if not keys:
                    raise DDNDError(f"{path} has neither a 'data' array nor arr_0, arr_1, ... maps")
                maps = [z[k] for k in keys]
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise DDNDError(f"{path} stores its depth maps as a pickled object array, which is "
                            f"not loaded (pickle can run code); {convert}") from None
        raise DDNDError(f"cannot read {path}: {exc}") from None
    except (OSError, EOFError) as exc:  # not a zip / truncated
        raise DDNDError(f"cannot read {path}: not a numpy .npz file ({type(exc).__name__})") from None
    for i, d in enumerate(maps):
        if d.dtype.kind not in "fiu" or d.ndim != 2:
            raise DDNDError(f"{path}: depth map {i} is {d.dtype} of shape {d.shape}; "
                            "expected a 2-D numeric array")
    return [np.asarray(d, dtype=np.float32) for d in maps]


def kitti_test_set(root: str, height: int, width: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Eigen test images (model size, grayscale) and their ground truth (original size)."""
    root_p = Path(root)
    lines = read_split(root_p, "eigen", "test")
    gt = read_gt_depths(root_p / "splits" / "eigen" / "gt_depths.npz")
    if len(gt) != len(lines):
        raise DDNDError(f"gt_depths.npz holds {len(gt)} maps but test_files.txt lists {len(lines)} frames")
    images = np.stack([read_image(frame_path(root_p, f, i, s), height, width) for f, i, s in lines])
    return images, gt
