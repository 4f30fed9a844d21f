"""Calibration and evaluation frames, converted and resized exactly as the model sees them.

Sources: an image folder (sorted by name; png, jpg, jpeg, pgm, bmp), a video file (OpenCV),
or a text file listing image paths (one per line, relative to the list's folder; ``#`` starts
a comment). Frames are converted to the model's channel count (1: grey; 3: RGB, a colour
frame's channels in R, G, B order) and resized with ``cv2.INTER_AREA``; the model's float input
is ``pixel / 255``. A frame in memory is H x W (grey) or H x W x 3 (RGB); a frame file of the C
(host, rv32, GVSoC) holds its channels as planes, one after another (C x H x W,
``frame_planes``), the layout of the network's input tensor.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.fileio import LIST_SUFFIXES, MB, list_file_paths, regular_file

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".bmp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
MAX_IMAGE_BYTES = 256 * MB    # one frame file
MAX_IMAGE_PIXELS = 1 << 26     # 67 megapixels: a frame larger than this is not a camera frame
MAX_VIDEO_BYTES = 1 << 40      # a video is streamed, never read whole


def _convert(img: np.ndarray, channels: int, where: str) -> np.ndarray:
    """H x W (channels=1) or H x W x 3 RGB (channels=3) uint8 from any 8-bit image OpenCV reads."""
    if img.dtype != np.uint8:
        raise DDNDError(f"{where}: {img.dtype} pixels; give 8-bit images (convert it to 8-bit PNG)")
    have = 1 if img.ndim == 2 else img.shape[2]
    if channels == 1:
        if have == 1:
            return img.reshape(img.shape[:2])
        if have in (3, 4):
            return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if have == 3 else cv2.COLOR_BGRA2GRAY)
    elif channels == 3 and have in (3, 4):
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB if have == 3 else cv2.COLOR_BGRA2RGB)
    if channels not in (1, 3):
        raise DDNDError(f"{where}: the model takes {channels} input channels; frames give 1 (grey) or 3 (RGB)")
    raise DDNDError(
        f"{where}: frame has {have} channel(s) but the model needs {channels}; "
        f"give {'colour' if channels == 3 else 'grayscale or colour'} frames"
    )


def _resize(img: np.ndarray, height: int, width: int) -> np.ndarray:
    if img.shape[:2] == (height, width):
        return img
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)


def header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) a PNG or BMP header declares, read from its first bytes; None for other
    formats (OpenCV's own pixel limit guards them)."""
    with open(path, "rb") as f:
        head = f.read(32)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 24 and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    if head[:2] == b"BM" and len(head) >= 26:
        w, h = struct.unpack("<ii", head[18:26])
        return abs(w), abs(h)
    return None


def _read_image(path: Path, channels: int, height: int, width: int) -> np.ndarray:
    if not path.exists() and not path.is_symlink():
        raise DDNDError(f"{path}: no such frame file")
    regular_file(path, "frame", MAX_IMAGE_BYTES)
    size = header_size(path)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise DDNDError(f"{path}: its header declares {size[0]:,} x {size[1]:,} pixels, more than the "
                        f"{MAX_IMAGE_PIXELS:,} a frame may have; the file is damaged or not a camera frame")
    try:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except (cv2.error, MemoryError):
        img = None
    if img is None:
        raise DDNDError(f"{path}: unreadable image (not a valid png/jpg/pgm/bmp); remove or replace it")
    return _resize(_convert(img, channels, str(path)), height, width)


def _list_paths(src: Path) -> list[Path]:
    if src.is_dir():
        # a FIFO or device named like a frame is listed, so that reading it refuses it in one line
        paths = sorted(p for p in src.iterdir() if not p.is_dir() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not paths:
            raise DDNDError(f"{src}: no frames ({'/'.join(s[1:] for s in IMAGE_SUFFIXES)}) in this folder")
        return paths
    paths = list_file_paths(src)
    if not paths:
        raise DDNDError(f"{src}: the frame list names no files")
    return paths


def _read_video(src: Path, channels: int, height: int, width: int, limit: int | None):
    regular_file(src, "video", MAX_VIDEO_BYTES)
    cap = cv2.VideoCapture(str(src))
    if not cap.isOpened():
        raise DDNDError(f"{src}: unreadable video (OpenCV cannot open it)")
    frames, names = [], []
    try:
        while limit is None or len(frames) < limit:
            ok, img = cap.read()
            if not ok:
                break
            where = f"{src} frame {len(frames)}"
            frames.append(_resize(_convert(img, channels, where), height, width))
            names.append(f"{src.name}#{len(names):06d}")
    finally:
        cap.release()
    if not frames:
        raise DDNDError(f"{src}: the video has no readable frames")
    return frames, names


def load_frames(src, height: int, width: int, limit: int | None = None, channels: int = 1):
    """Frames from a folder, video or list -> (N x H x W uint8 array (N x H x W x 3 for RGB), names)."""
    src = Path(src)
    if not src.exists():
        raise DDNDError(f"{src}: no such frame folder, video or list")
    if limit is not None and limit < 1:
        raise DDNDError(f"limit must be at least 1 (got {limit})")
    if not src.is_dir():
        regular_file(src, "frame source", MAX_VIDEO_BYTES)
    if src.is_file() and src.suffix.lower() in VIDEO_SUFFIXES:
        frames, names = _read_video(src, channels, height, width, limit)
    elif src.is_file() and src.suffix.lower() in IMAGE_SUFFIXES:
        frames, names = [_read_image(src, channels, height, width)], [src.name]
    elif src.is_dir() or src.suffix.lower() in LIST_SUFFIXES:
        paths = _list_paths(src)[:limit]
        frames = [_read_image(p, channels, height, width) for p in paths]
        names = [p.name for p in paths]
    else:
        raise DDNDError(f"{src}: not an image folder, a video ({', '.join(VIDEO_SUFFIXES)}) or a list of paths (.txt)")
    return np.stack(frames).astype(np.uint8), names


def frame_planes(frame: np.ndarray) -> np.ndarray:
    """H x W or H x W x C uint8 -> C x H x W: the channels as planes, one after another (the
    network input tensor's layout, and that of a frame file for the C)."""
    f = np.asarray(frame)
    if f.ndim == 2:
        return np.ascontiguousarray(f[None])
    if f.ndim != 3:
        raise DDNDError(f"a frame is H x W or H x W x C; got shape {f.shape}")
    return np.ascontiguousarray(f.transpose(2, 0, 1))


def frame_hw(frame: np.ndarray) -> tuple[int, int]:
    """(H, W) of an H x W or H x W x C frame."""
    return tuple(np.shape(frame)[:2])


def frame_to_input(frame: np.ndarray) -> np.ndarray:
    """H x W (or H x W x 3) uint8 -> float32 1 x C x H x W in [0, 1], the model's input."""
    x = frame.astype(np.float32) / np.float32(255.0)
    if x.ndim == 2:
        return x[None, None]
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None])
