"""Closed-loop flight in a procedural indoor scene: pose, obstacles in the way, clearance."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ddnd_deploy.data.scenes import Box, Scene, make_path, make_scene


@dataclass(frozen=True)
class FlightConfig:
    """Forward speed (m/s), control period (s), yaw-rate limit (rad/s), drone radius (m), step budget."""

    speed: float = 0.3
    dt: float = 0.5
    max_yaw_rate: float = 1.5
    radius: float = 0.15
    steps: int = 60
    blockers: int = 2


def camera_pose(x: float, y: float, z: float, heading: float) -> np.ndarray:
    """Camera-to-world 4x4 for a level camera looking along (sin h, 0, cos h)."""
    c, s = np.cos(heading), np.sin(heading)
    pose = np.eye(4)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    pose[:3, 3] = (x, y, z)
    return pose


VARIANTS = ("pillars", "gap", "low-texture", "open")  # flight scenario of seed s: VARIANTS[s % 4]


def flight_scene(seed: int, cfg: FlightConfig) -> tuple[Scene, np.ndarray, float]:
    """The flight scenario of a seed: a procedural corridor or room plus its variant.

    Returns (scene, start position xyz, start heading); ``scene.kind`` is "<enclosure>, <variant>":
    pillars: ``cfg.blockers`` floor-to-ceiling pillars 2.5 to 6 m ahead of the start, offset
    sideways so that one side is freer (flying straight collides); gap: a wall across the way
    3 to 5 m ahead with one gap of 0.8 to 1.1 m; low-texture: pillars as above, and walls and
    obstacles almost without texture (contrast and pattern nearly 0); open: the scene's own
    obstacles and walls only.
    """
    scene = make_scene(seed)
    start = make_path(scene, 2, seed, step=0.1)
    pos = start[0, :3, 3].copy()
    fwd = start[0, :3, 2]
    heading = float(np.arctan2(fwd[0], fwd[2]))
    variant = VARIANTS[seed % len(VARIANTS)]
    rng = np.random.default_rng([seed, 0xB10C])
    boxes, textures = list(scene.obstacles), list(scene.textures)
    if variant in ("pillars", "low-texture"):
        _add_pillars(scene, pos, heading, cfg.blockers, rng, boxes, textures)
    elif variant == "gap":
        _add_gap_wall(scene, pos, heading, rng, boxes, textures)
    textures = np.stack(textures)
    if variant == "low-texture":
        textures = textures.copy()
        flat = [i for i in range(len(textures)) if i not in (1, 2)]  # walls and obstacles
        textures[flat, 1] = 0.02   # noise contrast
        textures[flat, 5] = 0.02   # pattern strength
    kind = f"{scene.kind}, {variant}"
    return dataclasses.replace(scene, kind=kind, obstacles=tuple(boxes), textures=textures), pos, heading


def _add_pillars(scene, pos, heading, n, rng, boxes, textures) -> None:
    floor_y = scene.bounds.hi[1]
    top = scene.bounds.lo[1]  # floor to ceiling: a pillar
    d, right = np.array([np.sin(heading), np.cos(heading)]), np.array([np.cos(heading), -np.sin(heading)])
    for k in range(n):
        dist = rng.uniform(2.5, 6.0) + 2.5 * k
        side = rng.uniform(-0.35, 0.35)
        cx, cz = np.array([pos[0], pos[2]]) + dist * d + side * right
        half = rng.uniform(0.25, 0.45)
        # keep it 0.05 m inside the enclosure (moved sideways in a narrow corridor, not dropped)
        lo, hi = scene.bounds.lo, scene.bounds.hi
        cx = float(np.clip(cx, lo[0] + half + 0.05, hi[0] - half - 0.05))
        cz = float(np.clip(cz, lo[2] + half + 0.05, hi[2] - half - 0.05))
        textures.append(textures[-1] if len(textures) > 3 else textures[0])
        box = Box((cx - half, top, cz - half), (cx + half, floor_y, cz + half), len(textures) - 1)
        if _inside(scene.bounds, box):
            boxes.append(box)


def _add_gap_wall(scene, pos, heading, rng, boxes, textures) -> None:
    """Two wall pieces across the way (along the world axis nearest to square with the heading)."""
    lo, hi = scene.bounds.lo, scene.bounds.hi
    dist, width, offset = rng.uniform(3.0, 5.0), rng.uniform(0.8, 1.1), rng.uniform(-0.5, 0.5)
    along = 2 if abs(np.cos(heading)) >= abs(np.sin(heading)) else 0   # the wall's normal axis
    across = 0 if along == 2 else 2
    xz = {0: pos[0], 2: pos[2]}
    step = np.cos(heading) if along == 2 else np.sin(heading)
    wall_at = xz[along] + dist * np.sign(step)
    eps = 1e-3
    g_lo = float(np.clip(xz[across] + offset - width / 2, lo[across] + 0.3, hi[across] - 0.3 - width))
    g_hi = g_lo + width
    textures.append(textures[0])
    tex = len(textures) - 1
    for a, b in ((lo[across] + eps, g_lo), (g_hi, hi[across] - eps)):
        if b - a <= eps:
            continue
        box_lo, box_hi = [0.0, lo[1], 0.0], [0.0, hi[1], 0.0]
        box_lo[across], box_hi[across] = a, b
        box_lo[along], box_hi[along] = wall_at - 0.1, wall_at + 0.1
        box = Box(tuple(box_lo), tuple(box_hi), tex)
        if lo[along] < box.lo[along] and box.hi[along] < hi[along]:
            boxes.append(box)


def _inside(bounds: Box, box: Box) -> bool:
    return bounds.lo[0] < box.lo[0] and box.hi[0] < bounds.hi[0] and bounds.lo[2] < box.lo[2] and box.hi[2] < bounds.hi[2]


def clearance(scene: Scene, x: float, z: float, y: float | None = None) -> float:
    """Horizontal distance (m) from (x, z) to the nearest wall or obstacle (negative inside one).

    With the flight height ``y``, obstacles entirely below or above it are flown over or under.
    """
    lo, hi = scene.bounds.lo, scene.bounds.hi
    best = min(x - lo[0], hi[0] - x, z - lo[2], hi[2] - z)
    for b in scene.obstacles:
        if y is not None and not b.lo[1] <= y <= b.hi[1]:
            continue
        dx = max(b.lo[0] - x, 0.0, x - b.hi[0])
        dz = max(b.lo[2] - z, 0.0, z - b.hi[2])
        if dx == 0.0 and dz == 0.0:
            return -min(x - b.lo[0], b.hi[0] - x, z - b.lo[2], b.hi[2] - z)
        best = min(best, float(np.hypot(dx, dz)))
    return float(best)
