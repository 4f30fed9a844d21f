"""Procedural indoor scenes: corridors and rooms with boxes and pillars, rendered by ray casting.

World frame: x right, y down (gravity), z forward; camera frame as OpenCV (x right, y down,
z forward). A pose is the 4x4 camera-to-world matrix ``T_wc``. Depth is the z distance in the
camera frame (what a depth sensor and the metrics use), exact at every pixel centre.

Intrinsics follow the monodepth2 convention: ``K_norm`` is 3x3 with fx, cx divided by the width
and fy, cy by the height; pixel (u, v) has integer coordinates 0..W-1, 0..H-1 and the ray
``K^-1 [u, v, 1]``. The training warp uses the same convention, so a rendered sequence warped
with its exact depth and pose reproduces the target wherever nothing is occluded.

    scene = make_scene(seed)
    poses = make_path(scene, n_frames, seed)
    image, depth = render(scene, poses[i], height, width)

Everything is deterministic from the seed. Scenes with seeds in ``EVAL_SEEDS`` are held out:
training uses ``TRAIN_SEEDS``, which never overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TRAIN_SEEDS = range(0, 100_000)
EVAL_SEEDS = range(1_000_000, 1_000_000 + 10_000)
DEFAULT_HFOV_DEG = 80.0
RENDER_VERSION = 1  # bump when rendering changes, so cached renders are not reused


@dataclass(frozen=True)
class Box:
    """An axis-aligned box [lo, hi] (metres, world frame) with a texture id."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    texture: int


@dataclass(frozen=True)
class Scene:
    """An enclosure (we see its inside: walls, floor, ceiling), solid obstacles and lights."""

    kind: str  # "corridor" or "room"
    bounds: Box  # enclosure; texture ids: walls, floor = texture + 1, ceiling = texture + 2
    obstacles: tuple[Box, ...]
    lights: np.ndarray = field(repr=False)  # L x 3 point-light positions
    textures: np.ndarray = field(repr=False)  # T x 8 texture parameters
    seed: int = 0


def normalised_intrinsics(height: int, width: int, hfov_deg: float = DEFAULT_HFOV_DEG) -> np.ndarray:
    """3x3 monodepth2-normalised intrinsics for square pixels with horizontal FOV ``hfov_deg``."""
    fx_px = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[fx_px / width, 0.0, 0.5], [0.0, fx_px / height, 0.5], [0.0, 0.0, 1.0]])


def pixel_intrinsics(k_norm: np.ndarray, height: int, width: int) -> np.ndarray:
    """Scale normalised intrinsics to pixels of an ``height`` x ``width`` image."""
    k = np.array(k_norm, dtype=np.float64).copy()
    k[0, :] *= width
    k[1, :] *= height
    k[2] = [0.0, 0.0, 1.0]
    return k


def _random_texture(rng: np.random.Generator, surface: str) -> np.ndarray:
    # albedo, contrast, noise scale (m), pattern kind, pattern period (m), pattern strength,
    # noise seed, line width fraction
    pattern = {"wall": rng.choice([0, 1, 2]), "floor": rng.choice([1, 3]), "ceiling": 3,
               "obstacle": rng.choice([0, 1, 2, 3])}[surface]
    return np.array([
        rng.uniform(0.35, 0.8), rng.uniform(0.25, 0.6), rng.uniform(0.08, 0.4), pattern,
        rng.uniform(0.25, 1.2), rng.uniform(0.15, 0.45), rng.integers(0, 2**31 - 1),
        rng.uniform(0.04, 0.12),
    ])


def make_scene(seed: int) -> Scene:
    """A random corridor or room with obstacles placed clear of the path ``make_path`` flies."""
    rng = np.random.default_rng([seed, 0x5CE2E])
    kind = "corridor" if rng.random() < 0.6 else "room"
    height = rng.uniform(2.4, 3.2)
    floor_y = rng.uniform(0.9, 1.3)
    ceil_y = floor_y - height
    if kind == "corridor":
        half_w, length = rng.uniform(0.9, 1.8), rng.uniform(12.0, 30.0)
        bounds_lo, bounds_hi = (-half_w, ceil_y, -2.0), (half_w, floor_y, length)
    else:
        half_w, half_d = rng.uniform(3.0, 6.0), rng.uniform(3.0, 6.0)
        bounds_lo, bounds_hi = (-half_w, ceil_y, -half_d), (half_w, floor_y, half_d)
    textures = [_random_texture(rng, "wall"), _random_texture(rng, "floor"), _random_texture(rng, "ceiling")]
    bounds = Box(bounds_lo, bounds_hi, 0)
    scene0 = Scene(kind, bounds, (), np.zeros((0, 3)), np.zeros((0, 8)), seed)
    path_xz = _path_xz(scene0, 400, np.random.default_rng([seed, 0xA7]))

    obstacles = []
    n_obstacles = int(rng.integers(5, 16))
    for _ in range(n_obstacles * 8):
        if len(obstacles) >= n_obstacles:
            break
        pillar = rng.random() < 0.35
        sx, sz = rng.uniform(0.25, 0.7, size=2) if pillar else rng.uniform(0.3, 1.4, size=2)
        sy = height if pillar else rng.uniform(0.3, 1.6)
        cx = rng.uniform(bounds_lo[0] + sx / 2, bounds_hi[0] - sx / 2)
        cz = rng.uniform(bounds_lo[2] + sz / 2, bounds_hi[2] - sz / 2)
        # keep 0.5 m between the box and every path point
        dx = np.maximum(np.abs(path_xz[:, 0] - cx) - sx / 2, 0)
        dz = np.maximum(np.abs(path_xz[:, 1] - cz) - sz / 2, 0)
        if np.min(np.hypot(dx, dz)) < 0.5:
            continue
        textures.append(_random_texture(rng, "obstacle"))
        lo = (cx - sx / 2, floor_y - sy, cz - sz / 2)
        hi = (cx + sx / 2, floor_y, cz + sz / 2)
        obstacles.append(Box(lo, hi, len(textures) - 1))

    # ceiling lights on a grid, 0.1 m under the ceiling
    xs = np.arange(bounds_lo[0] + 1.0, bounds_hi[0], 3.0) if kind == "room" else np.array([0.0])
    zs = np.arange(bounds_lo[2] + 1.0, bounds_hi[2], rng.uniform(3.0, 5.0))
    lights = np.array([(x, ceil_y + 0.1, z) for x in xs for z in zs], dtype=np.float64)
    return Scene(kind, bounds, tuple(obstacles), lights, np.stack(textures), seed)


def _path_xz(scene: Scene, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points (x, z) of a smooth drone path inside the enclosure, about 0.12 m apart."""
    lo, hi = scene.bounds.lo, scene.bounds.hi
    s = np.arange(n) * 0.12
    if scene.kind == "corridor":
        half_w = hi[0] - 0.6
        amp, omega, phase = rng.uniform(0.1, 0.9) * half_w, rng.uniform(0.15, 0.5), rng.uniform(0, 2 * np.pi)
        z = lo[2] + 1.5 + s * (hi[2] - lo[2] - 4.0) / s[-1]  # stop 2.5 m before the end wall
        x = amp * np.sin(omega * s + phase)
    else:
        rx, rz = (hi[0] - lo[0]) / 2 - 1.2, (hi[2] - lo[2]) / 2 - 1.2
        r_scale = rng.uniform(0.5, 0.9)
        perimeter = 2 * np.pi * np.sqrt((rx * rx + rz * rz) / 2) * r_scale
        theta = rng.uniform(0, 2 * np.pi) + 2 * np.pi * s / perimeter
        x, z = r_scale * rx * np.cos(theta), r_scale * rz * np.sin(theta)
    return np.stack([x, z], axis=1)


def make_path(scene: Scene, n_frames: int, seed: int, step: float | None = None) -> np.ndarray:
    """n_frames camera-to-world poses (n x 4 x 4) flying forward with yaw, as a drone does.

    The heading follows the path tangent plus a slow yaw oscillation; height and pitch vary a
    little. ``step`` is the forward motion per frame in metres (random 0.08..0.2 by default).
    """
    rng = np.random.default_rng([seed, 0xA7])
    dense = _path_xz(scene, 400, rng)
    step = rng.uniform(0.08, 0.2) if step is None else step
    idx = np.clip(np.arange(n_frames) * step / 0.12, 0, len(dense) - 2)
    i0, frac = idx.astype(int), (idx - idx.astype(int))[:, None]
    xz = dense[i0] * (1 - frac) + dense[i0 + 1] * frac
    tangent = dense[i0 + 1] - dense[i0]
    heading = np.arctan2(tangent[:, 0], tangent[:, 1])  # yaw about +y, 0 looks along +z
    t = np.arange(n_frames)
    yaw = heading + rng.uniform(0.05, 0.35) * np.sin(rng.uniform(0.05, 0.2) * t + rng.uniform(0, 6.3))
    pitch = rng.uniform(0.0, 0.06) * np.sin(rng.uniform(0.05, 0.2) * t + rng.uniform(0, 6.3))
    cam_y = rng.uniform(-0.3, 0.3) + 0.1 * np.sin(rng.uniform(0.03, 0.1) * t)
    poses = np.zeros((n_frames, 4, 4))
    for i in range(n_frames):
        cy, sy, cp, sp = np.cos(yaw[i]), np.sin(yaw[i]), np.cos(pitch[i]), np.sin(pitch[i])
        r_yaw = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        r_pitch = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        poses[i, :3, :3] = r_yaw @ r_pitch
        poses[i, :3, 3] = (xz[i, 0], cam_y[i], xz[i, 1])
        poses[i, 3, 3] = 1.0
    return poses


def _hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer lattice point (integer hash)."""
    h = (ix.astype(np.int64) * 374761393 + iy.astype(np.int64) * 668265263 + seed * 2246822519) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF).astype(np.float64) / float(1 << 24)


def _value_noise(u: np.ndarray, v: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Smooth lattice noise in [0, 1) with unit cell size; bilinear with smoothstep weights."""
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    a, b = _hash01(iu, iv, seed), _hash01(iu + 1, iv, seed)
    c, d = _hash01(iu, iv + 1, seed), _hash01(iu + 1, iv + 1, seed)
    return (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv


def _albedo(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Albedo of surface points with 2D surface coordinates (u, v) in metres; tex is P x 8."""
    base, contrast, scale, kind, period, strength, nseed, line = tex.T
    nseed = nseed.astype(np.int64)
    noise = np.zeros_like(u)
    amp, total = 1.0, 0.0
    for octave in range(4):  # fractal noise: 4 octaves, each twice the frequency, half the amplitude
        f = (2.0**octave) / scale
        noise += amp * _value_noise(u * f, v * f, nseed + octave)
        total += amp
        amp *= 0.5
    noise = noise / total - 0.5
    pu, pv = u / period, v / period
    stripes = (np.abs(pu - np.round(pu)) < line * 2).astype(np.float64) - 0.3
    tiles = ((np.abs(pu - np.round(pu)) < line) | (np.abs(pv - np.round(pv)) < line)).astype(np.float64) * -1.0
    checker = ((np.floor(pu) + np.floor(pv)) % 2) - 0.5
    blotch = _value_noise(pu, pv, nseed + 17) - 0.5
    pattern = np.select([kind == 0, kind == 1, kind == 2], [stripes, tiles, checker], blotch)
    return np.clip(base + contrast * noise * 1.6 + strength * pattern, 0.02, 1.0)


def _cast(scene: Scene, origin: np.ndarray, dirs: np.ndarray):
    """Nearest hit of rays o + t d (dirs P x 3, z_cam = 1): t, hit axis, texture id, outward normal sign."""
    lo, hi = np.array(scene.bounds.lo), np.array(scene.bounds.hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        # inside the enclosure: exit distance along each axis, the nearest one is the hit
        t_axes = np.where(dirs > 0, (hi - origin) * inv, (lo - origin) * inv)
    t_axes = np.where(np.isfinite(t_axes) & (t_axes > 0), t_axes, np.inf)
    rows = np.arange(len(dirs))
    axis = np.argmin(t_axes, axis=1)
    t = t_axes[rows, axis]
    dir_on_axis = dirs[rows, axis]
    # texture: walls (x or z) -> 0, floor (y > 0, looking down) -> 1, ceiling -> 2
    texture = np.where(axis == 1, np.where(dir_on_axis > 0, 1, 2), 0)
    sign = -np.sign(dir_on_axis)  # the enclosure's inner normal faces the camera
    if scene.obstacles:
        # slab test against every box at once: P x B x 3
        blo = np.array([b.lo for b in scene.obstacles])[None]
        bhi = np.array([b.hi for b in scene.obstacles])[None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (blo - origin) * inv[:, None, :], (bhi - origin) * inv[:, None, :]
        t_near = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf)
        t_far = np.nan_to_num(np.maximum(t1, t2), nan=np.inf)
        t_enter, t_exit = t_near.max(axis=2), t_far.min(axis=2)
        t_box = np.where((t_enter <= t_exit) & (t_enter > 1e-6), t_enter, np.inf)
        nearest = np.argmin(t_box, axis=1)
        t_hit = t_box[rows, nearest]
        hit = t_hit < t
        enter_axis = np.argmax(t_near[rows, nearest], axis=1)
        box_tex = np.array([b.texture for b in scene.obstacles])[nearest]
        t = np.where(hit, t_hit, t)
        axis = np.where(hit, enter_axis, axis)
        texture = np.where(hit, box_tex, texture)
        sign = np.where(hit, -np.sign(dirs[rows, enter_axis]), sign)
    return t, axis, texture, sign


def render(scene: Scene, pose: np.ndarray, height: int, width: int, hfov_deg: float = DEFAULT_HFOV_DEG,
           supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Render (image H x W uint8, depth H x W float32 metres) from camera-to-world ``pose``.

    The image is averaged over ``supersample``^2 sub-pixel rays (anti-aliasing); the depth is
    exact at the pixel centres, the points the training warp uses.
    """
    k = pixel_intrinsics(normalised_intrinsics(height, width, hfov_deg), height, width)
    ss = max(int(supersample), 1)
    offsets = (np.arange(ss) + 0.5) / ss - 0.5
    v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    shape = (height, width, ss, ss)
    uu = np.broadcast_to(u[:, :, None, None] + offsets[None, None, None, :], shape).reshape(-1)
    vv = np.broadcast_to(v[:, :, None, None] + offsets[None, None, :, None], shape).reshape(-1)
    rays_cam = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones_like(uu)], axis=1)
    rot, origin = pose[:3, :3], pose[:3, 3]
    dirs = rays_cam @ rot.T
    scene = _in_view(scene, pose, rays_cam)
    t, axis, texture, sign = _cast(scene, origin, dirs)
    points = origin + dirs * t[:, None]
    # surface coordinates: the two world axes other than the hit axis
    u_axis = np.where(axis == 0, 2, 0)
    w_axis = np.where(axis == 1, 2, 1)
    rows = np.arange(len(t))
    albedo = _albedo(scene.textures[texture], points[rows, u_axis], points[rows, w_axis])
    normal = np.zeros_like(points)
    normal[rows, axis] = sign
    # ambient plus point lights: Lambert term with inverse-square falloff, softened near the lamp
    to_light = scene.lights[None, :, :] - points[:, None, :]  # P x L x 3
    dist2 = np.einsum("plc,plc->pl", to_light, to_light)
    lambert = np.maximum(np.einsum("pc,plc->pl", normal, to_light), 0) / np.sqrt(dist2 + 1e-9)
    shade = 0.25 + 2.2 * np.sum(lambert / (1.0 + dist2), axis=1)
    value = albedo * np.minimum(shade, 1.6) / 1.6
    image = value.reshape(height, width, ss * ss).mean(axis=2)
    image = np.clip(np.round(255.0 * image ** (1 / 2.2)), 0, 255).astype(np.uint8)  # gamma
    if ss > 1:
        t, *_ = _cast(scene, origin, pixel_rays_world(k, rot, height, width))
    depth = t.reshape(height, width).astype(np.float32)  # rays have z_cam = 1, so t is depth
    return image, depth


def render_depth(scene: Scene, pose: np.ndarray, height: int, width: int,
                 hfov_deg: float = DEFAULT_HFOV_DEG) -> np.ndarray:
    """The depth of ``render`` alone (H x W float32 metres, the same values): no shading."""
    k = pixel_intrinsics(normalised_intrinsics(height, width, hfov_deg), height, width)
    dirs = pixel_rays_world(k, pose[:3, :3], height, width)
    t, *_ = _cast(_in_view(scene, pose, dirs @ pose[:3, :3]), pose[:3, 3], dirs)
    return t.reshape(height, width).astype(np.float32)


def _in_view(scene: Scene, pose: np.ndarray, rays_cam: np.ndarray) -> Scene:
    """The scene without the obstacles no ray can hit (a speed-up; the render is unchanged).

    A ray's points are t * (x, y, 1) in the camera frame with t > 0 and x, y within the rays'
    ranges, so they lie in z > 0, x <= x_max z, x >= x_min z, y <= y_max z, y >= y_min z. A
    box (convex) whose 8 corners all lie outside one of those half-spaces cannot be hit; its
    slab test would give no hit, so dropping it changes no pixel.
    """
    if not scene.obstacles:
        return scene
    lo = np.array([b.lo for b in scene.obstacles])
    hi = np.array([b.hi for b in scene.obstacles])
    corners = np.stack([np.where(np.array([i & 1, i & 2, i & 4]) > 0, hi, lo) for i in range(8)], axis=1)
    cam = (corners - pose[:3, 3]) @ pose[:3, :3]  # B x 8 x 3, camera frame
    x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
    (x_min, y_min), (x_max, y_max) = rays_cam[:, :2].min(axis=0), rays_cam[:, :2].max(axis=0)
    eps = 1e-6
    outside = [z < -eps, x > x_max * z + eps, x < x_min * z - eps, y > y_max * z + eps, y < y_min * z - eps]
    hidden = np.any(np.stack([o.all(axis=1) for o in outside]), axis=0)
    if not hidden.any():
        return scene
    kept = tuple(b for b, h in zip(scene.obstacles, hidden) if not h)
    return Scene(scene.kind, scene.bounds, kept, scene.lights, scene.textures, scene.seed)


def pixel_rays_world(k: np.ndarray, rot: np.ndarray, height: int, width: int) -> np.ndarray:
    """World-frame ray directions (H*W x 3, z_cam = 1) through the pixel centres."""
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], axis=-1).reshape(-1, 3)
    return rays @ rot.T


def render_sequence(seed: int, n_frames: int, height: int, width: int, hfov_deg: float = DEFAULT_HFOV_DEG,
                    supersample: int = 1) -> dict[str, np.ndarray]:
    """A whole sequence: images (N x H x W uint8), depths (N x H x W float32), poses, K_norm."""
    scene = make_scene(seed)
    poses = make_path(scene, n_frames, seed)
    frames = [render(scene, p, height, width, hfov_deg, supersample) for p in poses]
    return {
        "images": np.stack([f[0] for f in frames]),
        "depths": np.stack([f[1] for f in frames]),
        "poses": poses,
        "K": normalised_intrinsics(height, width, hfov_deg),
    }


def clearance(scene: Scene, position) -> float:
    """Distance (metres) from a world point to the nearest wall, floor, ceiling or obstacle surface.

    Negative inside an obstacle or outside the enclosure: a simulator's collision test is
    ``clearance(scene, p) < radius``.
    """
    p = np.asarray(position, dtype=np.float64)
    lo, hi = np.array(scene.bounds.lo), np.array(scene.bounds.hi)
    best = float(np.min(np.minimum(p - lo, hi - p)))
    for box in scene.obstacles:
        blo, bhi = np.array(box.lo), np.array(box.hi)
        outside = np.maximum(np.maximum(blo - p, p - bhi), 0.0)
        if np.any(outside > 0):
            dist = float(np.linalg.norm(outside))
        else:
            dist = -float(np.min(np.minimum(p - blo, bhi - p)))
        best = min(best, dist)
    return best
