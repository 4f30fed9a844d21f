"""The flying control law: the paper's arbitration plus its options (float reference of the C).

    raw      = arbitrate(omap)                                   (the paper's phi_dot, rad/s)
    d_near   = min of the central bins (|psi_i| <= center_deg, at least the middle bin(s))
    tie_break:  w = clip((tie_depth - d_near) / (tie_depth - stop_depth), 0, 1)
                s = clip(tie_sharpness * (L - R) / (L + R), -1, 1), s = +1 when L == R
                raw += s * w * max(tie_rate - |raw|, 0)
                (L, R: sums of the left (psi > 0) and right (psi < 0) bins; s > 0 turns left,
                towards the deeper side, away from the nearer wall)
    commit:     stop-and-turn with a committed side (state ``side``, 0 at start):
                side == 0 and d_near <= stop_depth: side = +1 if raw >= 0 else -1 (latch)
                side != 0 and d_near >= release_depth: side = 0 (release)
                while side != 0: raw = side * tie_rate, speed = 0
                (turning in place the same way until the way ahead reads clear: a depth that
                cannot read nearer than a floor flickers around stop_depth, and a side chosen
                afresh each step dithers left-right in front of the obstacle)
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


# The flying law: the paper's arbitration with every option on and the gains that
# ``simulate --tune`` chose on training scenes (its report: simulate-tune.md). ``simulate`` flies
# it by default; ``emit --flying-law`` writes it into the application (ControlConfig fields).
FLYING_LAW = dict(lambda_avoid=5.0, c_avoid=1.0, speed_law=True, tie_break=True, lowpass=True, commit=True,
                  stop_depth=2.0, slow_depth=3.0, release_depth=3.0, tie_depth=3.0, tie_rate=1.4, tie_sharpness=8.0,
                  alpha=0.6, center_deg=15.0)


@dataclass(frozen=True)
class Command:
    """One control step's output: yaw rate (rad/s, + left), speed factor in [0, 1], d_near (m) and
    the committed turn side (+1 left, -1 right, 0 none: the commit state of the next step)."""

    phi_dot: float
    speed: float
    d_near: float
    side: int = 0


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


def command(omap: np.ndarray, width: int, cfg: ControlConfig = ControlConfig(), prev: float = 0.0,
            side: int = 0) -> Command:
    """The control command for one obstacle map (metres); ``prev`` is the last phi_dot (low-pass
    state), ``side`` the last command's committed side (commit state)."""
    omap = np.asarray(omap, dtype=np.float64)
    raw = arbitrate(omap, width, cfg)
    lo, hi = center_bins(len(omap), width, cfg)
    d_near = float(np.min(omap[lo:hi]))
    if cfg.tie_break:
        w = min(max((cfg.tie_depth - d_near) / (cfg.tie_depth - cfg.stop_depth), 0.0), 1.0)
        left, right = side_sums(omap)
        s = 1.0 if left == right else min(max(cfg.tie_sharpness * (left - right) / (left + right), -1.0), 1.0)
        raw += s * w * max(cfg.tie_rate - abs(raw), 0.0)
    new_side = 0
    if cfg.commit:
        if side != 0:
            new_side = 0 if d_near >= cfg.release_depth else (1 if side > 0 else -1)
        elif d_near <= cfg.stop_depth:
            new_side = 1 if raw >= 0.0 else -1
        if new_side != 0:
            raw = new_side * cfg.tie_rate
    phi_dot = prev + cfg.alpha * (raw - prev) if cfg.lowpass else raw
    speed = 1.0
    if cfg.speed_law:
        speed = min(max((d_near - cfg.stop_depth) / (cfg.slow_depth - cfg.stop_depth), 0.0), 1.0)
    if new_side != 0:
        speed = 0.0
    return Command(float(phi_dot), float(speed), d_near, new_side)


def command_sequence(omaps, width: int, cfg: ControlConfig = ControlConfig()) -> list[Command]:
    """Commands for consecutive obstacle maps, the low-pass and commit state carried from one to the next."""
    out, prev, side = [], 0.0, 0
    for m in omaps:
        c = command(m, width, cfg, prev, side)
        out.append(c)
        prev, side = c.phi_dot, c.side
    return out
