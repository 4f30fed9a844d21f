"""Prepare calibration and held-out frames: grayscale, resized to the model input, split by scene.

Stereo pairs and numbered shots of one scene share a group key (the file stem without a
trailing ``_left``/``_right``/``_l``/``_r``/``_NNN``), and a whole group goes to one side of the
split, so no held-out frame shows a scene the calibration saw.
"""

from __future__ import annotations

import re
import shutil
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from ddnd_deploy.data.frames import load_frames
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.fileio import atomic_dir, check_output, check_replaceable, resolve_output_dir

GROUP_SUFFIX = re.compile(r"([_-](left|right|l|r|\d+))+$", re.IGNORECASE)
MARKER = ".ddnd-frames"  # written into every frames folder; only such a folder is replaced
LICENCE_FILES = ("LICENSE", "LICENSE.txt", "LICENCE", "COPYING")


def group_key(name: str) -> str:
    stem = Path(name).stem
    return GROUP_SUFFIX.sub("", stem) or stem


def split_groups(names: list[str], holdout_every: int) -> tuple[list[int], list[int]]:
    """Indices for (calibration, held out): every ``holdout_every``-th scene group is held out."""
    groups = sorted({group_key(n) for n in names})
    if holdout_every <= 0:
        held = set()
    else:
        held = {g for i, g in enumerate(groups) if i % holdout_every == holdout_every - 1}
    calib = [i for i, n in enumerate(names) if group_key(n) not in held]
    hold = [i for i, n in enumerate(names) if group_key(n) in held]
    return calib, hold


def output_stems(names: list[str]) -> list[str]:
    """A distinct PNG stem for every frame name: the name's stem, or, where two frames share it
    (``scene.png`` and ``scene.bmp``, or one name in two folders of a list), the stem and the
    source's extension, then a count; compared case-insensitively, as some file systems do."""
    def stem_of(n):
        video, _, idx_text = n.partition("#")
        return f"{Path(video).stem}_{idx_text}" if idx_text else Path(n).stem

    stems = [stem_of(n) for n in names]
    clash = Counter(s.lower() for s in stems)
    out, taken = [], set()
    for n, st in zip(names, stems):
        if clash[st.lower()] > 1:
            ext = Path(n.partition("#")[0]).suffix.lstrip(".").lower() or "frame"
            st = f"{st}_{ext}"
        cand, k = st, 1
        while cand.lower() in taken:
            k += 1
            cand = f"{st}_{k}"
        taken.add(cand.lower())
        out.append(cand)
    return out


def prepare_frames(src, out, height: int = 128, width: int = 160, holdout_every: int = 3, limit: int | None = None,
                   channels: int = 1):
    """Write ``out/*.png`` (calibration) and ``out/holdout/*.png``, grey (``channels`` 1) or RGB
    colour (3); copy the source's licence beside them."""
    if channels not in (1, 3):
        raise DDNDError(f"--channels {channels}: frames are 1 (grey) or 3 (RGB) channels")
    src, out = Path(src), Path(out)
    check_output(out, [src], replaces_folder=True)
    check_replaceable(resolve_output_dir(out), MARKER)
    frames, names = load_frames(src, height, width, limit=limit, channels=channels)
    if "#" in names[0]:  # video frames: consecutive frames are one scene; split by blocks of 30
        keys = [f"clip{int(n.split('#')[1]) // 30:04d}" for n in names]
    else:
        keys = names
    calib, hold = split_groups(keys, holdout_every)
    if not calib:
        raise DDNDError(f"{src}: every frame fell in the held-out split; lower --holdout-every or add frames")
    stems = output_stems(names)
    with atomic_dir(out, MARKER) as tmp:
        for part, idx in (("", calib), ("holdout", hold)):
            folder = tmp / part if part else tmp
            folder.mkdir(parents=True, exist_ok=True)
            for i in idx:
                img = frames[i] if channels == 1 else cv2.cvtColor(frames[i], cv2.COLOR_RGB2BGR)
                ok, buf = cv2.imencode(".png", img)
                (folder / f"{stems[i]}.png").write_bytes(buf.tobytes())
            written = len(list(folder.glob("*.png")))
            if written != len(idx):  # the report says what is on disk, or nothing is written
                raise DDNDError(f"{len(idx)} frames but {written} files in {part or 'the calibration folder'}; "
                                "give frames with distinct names")
        base = src if src.is_dir() else src.parent
        copied = []
        for lic in LICENCE_FILES:
            if (base / lic).is_file():
                shutil.copyfile(base / lic, tmp / lic)
                copied.append(lic)
        if (base / "README.md").is_file():  # the source's own description and attribution
            shutil.copyfile(base / "README.md", tmp / "SOURCE.md")
            copied.append("SOURCE.md")
        (tmp / "README.md").write_text(_readme(src, height, width, names, calib, hold, holdout_every, copied,
                                               channels))
    return {
        "out": str(out),
        "size": [height, width],
        "channels": channels,
        "calibration": [names[i] for i in calib],
        "holdout": [names[i] for i in hold],
        "files": {names[i]: f"{'holdout/' if i in set(hold) else ''}{stems[i]}.png" for i in calib + hold},
        "licence": copied,
    }


def _readme(src, height, width, names, calib, hold, every, copied, channels: int = 1) -> str:
    colour = " --channels 3" if channels == 3 else ""
    lines = [
        "# Frames",
        "",
        f"Made by `ddnd-deploy frames {src.name} --height {height} --width {width} --holdout-every {every}{colour}`:",
        f"{'RGB colour' if channels == 3 else 'grayscale'}, resized to {width}x{height} (cv2.INTER_AREA), 8-bit PNG.",
        "",
        f"- calibration ({len(calib)}): this folder",
        f"- held out ({len(hold)}, whole scenes never used for calibration): `holdout/`",
        "",
    ]
    if copied:
        lines.append(f"The source's licence and notes travel with the frames: {', '.join(copied)}.")
    return "\n".join(lines) + "\n"
