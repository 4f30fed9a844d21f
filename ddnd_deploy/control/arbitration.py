"""Behaviour arbitration (the paper's avoid behaviour), float reference of ``ddnd_control.c``.

    phi_dot = lambda_avoid * sum_i (phi - psi_i) * exp(-c_avoid * d_i)
                                   * exp(-(phi - psi_i)^2 / (2 * sigma_i^2))

phi is the current bearing (0: straight ahead), psi_i the bearing of obstacle-map bin i
(positive to the left, so a positive phi_dot turns left, counter-clockwise seen from above),
d_i the bin's mean depth in metres and sigma_i the camera's horizontal field of view.
An obstacle on the right (psi_i < 0) pushes phi_dot positive: the drone turns away from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ddnd_deploy.control.obstacle_map import bin_bearings, disp_to_depth, obstacle_map
from ddnd_deploy.errors import DDNDError


@dataclass(frozen=True)
class ControlConfig:
    """Settings of the obstacle map and the avoid behaviour.

    hfov_deg: horizontal field of view of the camera (also sigma); 87 is an estimate for the
    AI deck's HM01B0 lens, set it for the camera at hand. lambda_avoid in 1/s gives phi_dot
    in rad/s. min_depth/max_depth map the sigmoid disparity to depth (monodepth2).

    The options of ``ddnd_deploy.control.law`` (all off by default: the paper's law exactly):
    speed_law: forward speed factor ramps from 0 at stop_depth to 1 at slow_depth (metres) of
    d_near, the smallest bin of the central bins (|psi| <= center_deg); tie_break: near an
    obstacle (d_near < tie_depth) the yaw rate is raised towards tie_rate (rad/s) on the side
    away from the nearer wall (tie_sharpness sets how little asymmetry decides the side);
    lowpass: first-order filter phi_dot += alpha * (raw - phi_dot) per control step; commit:
    stop-and-turn on a latched side (d_near <= stop_depth latches the side the law turns to, the
    drone turns in place at tie_rate until d_near >= release_depth). cruise_speed (m/s) is the
    forward speed at speed factor 1: the emitted application sends factor * cruise_speed.
    """

    hfov_deg: float = 87.0
    window: int = 10
    c_avoid: float = 0.1
    lambda_avoid: float = 1.0
    phi: float = 0.0
    min_depth: float = 0.1
    max_depth: float = 100.0
    speed_law: bool = False
    tie_break: bool = False
    lowpass: bool = False
    commit: bool = False
    center_deg: float = 15.0
    stop_depth: float = 0.6
    slow_depth: float = 2.0
    tie_depth: float = 1.5
    tie_rate: float = 0.8
    tie_sharpness: float = 8.0
    alpha: float = 0.5
    release_depth: float = 2.5
    cruise_speed: float = 0.3

    def __post_init__(self):
        for name in ("hfov_deg", "c_avoid", "lambda_avoid", "phi", "min_depth", "max_depth", "center_deg",
                     "stop_depth", "slow_depth", "tie_depth", "tie_rate", "tie_sharpness", "alpha", "release_depth",
                     "cruise_speed"):
            if not math.isfinite(getattr(self, name)):
                raise DDNDError(f"control setting {name} must be a finite number, got {getattr(self, name)}")
        if not 0.0 < self.stop_depth < self.slow_depth:
            raise DDNDError(f"need 0 < stop_depth < slow_depth, got {self.stop_depth}, {self.slow_depth}")
        if not self.stop_depth < self.tie_depth:
            raise DDNDError(f"need stop_depth < tie_depth, got {self.stop_depth}, {self.tie_depth}")
        if self.commit and not self.stop_depth < self.release_depth:
            raise DDNDError(f"need stop_depth < release_depth, got {self.stop_depth}, {self.release_depth}")
        if self.slow_depth > 1000.0 or self.tie_depth > 1000.0 or self.release_depth > 1000.0:
            raise DDNDError("slow_depth, tie_depth and release_depth must be at most 1000 m")
        if not 0.0 <= self.tie_rate <= 10.0 or not 0.0 <= self.tie_sharpness <= 64.0:
            raise DDNDError(f"need tie_rate in [0, 10] rad/s and tie_sharpness in [0, 64], "
                            f"got {self.tie_rate}, {self.tie_sharpness}")
        if not 0.0 < self.cruise_speed <= 10.0:
            raise DDNDError(f"cruise_speed must be in (0, 10] m/s, got {self.cruise_speed}")
        if not 0.0 < self.alpha <= 1.0:
            raise DDNDError(f"low-pass alpha must be in (0, 1], got {self.alpha}")
        if self.center_deg <= 0.0:
            raise DDNDError(f"center_deg must be positive, got {self.center_deg}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise DDNDError(f"hfov_deg must be in (0, 180), got {self.hfov_deg}")
        if self.c_avoid < 0.0:
            raise DDNDError(f"c_avoid must be >= 0, got {self.c_avoid}")
        if not 0.0 < self.min_depth < self.max_depth:
            raise DDNDError(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")

    @property
    def hfov_rad(self) -> float:
        return math.radians(self.hfov_deg)

    @property
    def sigma(self) -> float:
        return self.hfov_rad


def arbitrate(omap: np.ndarray, width: int, cfg: ControlConfig = ControlConfig()) -> float:
    """Yaw rate phi_dot (rad/s) from an obstacle map of mean depths (metres)."""
    omap = np.asarray(omap, dtype=np.float64)
    psi = bin_bearings(len(omap), width, cfg.hfov_rad, cfg.window)
    dphi = cfg.phi - psi
    terms = dphi * np.exp(-cfg.c_avoid * omap) * np.exp(-dphi**2 / (2.0 * cfg.sigma**2))
    return float(cfg.lambda_avoid * terms.sum())


def steer_from_depth(depth: np.ndarray, cfg: ControlConfig = ControlConfig()) -> tuple[np.ndarray, float]:
    """(obstacle map, phi_dot) from an H x W depth map in metres."""
    depth = np.squeeze(np.asarray(depth, dtype=np.float64))
    omap = obstacle_map(depth, cfg.window)
    return omap, arbitrate(omap, depth.shape[-1], cfg)


def steer_from_disparity(disp: np.ndarray, cfg: ControlConfig = ControlConfig()) -> tuple[np.ndarray, float]:
    """(obstacle map, phi_dot) from a sigmoid disparity map in (0, 1) (float or dequantized)."""
    return steer_from_depth(disp_to_depth(disp, cfg.min_depth, cfg.max_depth), cfg)


def steer_from_quantized(q: np.ndarray, scale: float, zero_point: int,
                         cfg: ControlConfig = ControlConfig()) -> tuple[np.ndarray, float]:
    """(obstacle map, phi_dot) from an integer disparity map with its scale and zero point."""
    disp = scale * (np.asarray(q, dtype=np.float64) - zero_point)
    return steer_from_disparity(np.clip(disp, 0.0, 1.0), cfg)
