"""The flying control law: the paper's arbitration plus its options (float reference of the C).

    raw      = arbitrate(omap)                                   (the paper's phi_dot, rad/s)
    d_near   = min of the central bins (|psi_i| <= center_deg, at least the middle bin(s))
    tie_break:  w = clip((tie_depth - d_near) / (tie_depth - stop_depth), 0, 1)
                s = clip(tie_sharpness * (L - R) / (L + R), -1, 1), s = +1 when L == R
                raw += s * w * max(tie_rate - |raw|, 0)
                (L, R: sums of the left (psi > 0) and right (psi < 0) bins; s > 0 turns left,
                towards the deeper side, away from the nearer wall)
    lowpass:    phi_dot = prev + alpha * (raw - prev)      (prev: the last command, 0 at start)
    speed_law:  speed = clip((d_near - stop_depth) / (slow_depth - stop_depth), 0, 1)
                (a factor of the cruise speed; 0 below stop_depth: stop and turn), else 1

Every piece is continuous in the obstacle map except the sign convention at L == R exactly,
so the fixed-point C (``ddnd_control_command``) agrees with it to its rounding. With every
option off the command is ``arbitrate`` exactly and the speed factor is 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ddnd_deploy.control.arbitration import ControlConfig, arbitrate
from ddnd_deploy.control.obstacle_map import bin_bearings


@dataclass(frozen=True)
class Command:
    """One control step's output: yaw rate (rad/s, + left), speed factor in [0, 1], and d_near (m)."""

    phi_dot: float
    speed: float
    d_near: float


def center_bins(n_bins: int, width: int, cfg: ControlConfig) -> tuple[int, int]:
    """[lo, hi) of the central bins: |psi| <= center_deg, widened to the middle bin(s) if empty."""
    psi = np.abs(bin_bearings(n_bins, width, cfg.hfov_rad, cfg.window))
    limit = max(math.radians(cfg.center_deg), float(psi.min()))
    inside = np.flatnonzero(psi <= limit + 1e-12)
    return int(inside[0]), int(inside[-1]) + 1


def side_sums(omap: np.ndarray) -> tuple[float, float]:
    """(L, R): sums of the left half and the right half of the bins (the middle bin of an odd count out)."""
    n = len(omap)
    half = n // 2
    return float(np.sum(omap[:half])), float(np.sum(omap[n - half:]))


def command(omap: np.ndarray, width: int, cfg: ControlConfig = ControlConfig(), prev: float = 0.0) -> Command:
    """The control command for one obstacle map (metres); ``prev`` is the last phi_dot (low-pass state)."""
    omap = np.asarray(omap, dtype=np.float64)
    raw = arbitrate(omap, width, cfg)
    lo, hi = center_bins(len(omap), width, cfg)
    d_near = float(np.min(omap[lo:hi]))
    if cfg.tie_break:
        w = min(max((cfg.tie_depth - d_near) / (cfg.tie_depth - cfg.stop_depth), 0.0), 1.0)
        left, right = side_sums(omap)
        s = 1.0 if left == right else min(max(cfg.tie_sharpness * (left - right) / (left + right), -1.0), 1.0)
        raw += s * w * max(cfg.tie_rate - abs(raw), 0.0)
    phi_dot = prev + cfg.alpha * (raw - prev) if cfg.lowpass else raw
    speed = 1.0
    if cfg.speed_law:
        speed = min(max((d_near - cfg.stop_depth) / (cfg.slow_depth - cfg.stop_depth), 0.0), 1.0)
    return Command(float(phi_dot), float(speed), d_near)


def command_sequence(omaps, width: int, cfg: ControlConfig = ControlConfig()) -> list[Command]:
    """Commands for consecutive obstacle maps, the low-pass state carried from one to the next."""
    out, prev = [], 0.0
    for m in omaps:
        c = command(m, width, cfg, prev)
        out.append(c)
        prev = c.phi_dot
    return out
