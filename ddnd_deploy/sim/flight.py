"""Closed-loop flights: render, estimate depth, obstacle map, the control law, move.

``fly_batch`` flies one estimator through several scenes in lock step, so that an estimator
with a batch entry point (the float model) sees every active flight's frame in one call.
Each flight is independent of the others; the integer executors and exact depth give the same
trajectories flown together or one at a time, the float model's batched forward pass may round
differently from a single frame's (the run is reproducible: the batches are the same each time).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ddnd_deploy.control.arbitration import ControlConfig
from ddnd_deploy.control.law import command
from ddnd_deploy.control.obstacle_map import disp_to_depth, obstacle_map
from ddnd_deploy.data.scenes import Scene, render, render_depth
from ddnd_deploy.sim.world import FlightConfig, camera_pose, clearance

STALL_SPEED = 0.01  # a step whose speed factor is below this counts as stalled


@dataclass
class Flight:
    """Trajectory (T x 2, x and z), yaw rates and speed factors, and the outcome of one flight."""

    executor: str
    path: np.ndarray
    yaw_rates: np.ndarray
    speeds: np.ndarray
    collided: bool
    min_clearance: float
    distance: float
    stalled_s: float

    def summary(self) -> dict:
        return {
            "collided": self.collided,
            "min_clearance_m": round(self.min_clearance, 4),
            "distance_m": round(self.distance, 4),
            "stalled_s": round(self.stalled_s, 3),
            "steps": int(len(self.yaw_rates)),
            "mean_abs_yaw_rate": round(float(np.mean(np.abs(self.yaw_rates))) if len(self.yaw_rates) else 0.0, 5),
        }


@dataclass
class _State:
    scene: Scene
    x: float
    y: float
    z: float
    heading: float
    path: list = field(default_factory=list)
    yaws: list = field(default_factory=list)
    speeds: list = field(default_factory=list)
    prev: float = 0.0
    side: int = 0
    min_clear: float = np.inf
    collided: bool = False
    distance: float = 0.0
    stalled: int = 0


def _depths(estimator, states, scale, control, height, width) -> list[np.ndarray]:
    """Metric depth maps of the active flights' current views."""
    poses = [camera_pose(s.x, s.y, s.z, s.heading) for s in states]
    if getattr(estimator, "uses_truth", False):
        return [render_depth(s.scene, p, height, width, control.hfov_deg).astype(np.float64)
                for s, p in zip(states, poses)]
    frames = np.stack([render(s.scene, p, height, width, control.hfov_deg)[0] for s, p in zip(states, poses)])
    disps = estimator.disparity_batch(frames)
    return [scale * disp_to_depth(d, control.min_depth, control.max_depth) for d in disps]


def fly_batch(jobs, estimator, scale: float, control: ControlConfig, cfg: FlightConfig,
              height: int, width: int) -> list[Flight]:
    """Fly ``jobs`` (scene, start xyz, heading) at up to ``cfg.speed`` until collision or ``cfg.steps``.

    Each step: the estimator's depth, the obstacle map, ``control.law.command`` (yaw rate and
    speed factor; the low-pass state is the last unclipped command, the commit state its side),
    the yaw rate clipped to ``cfg.max_yaw_rate``, then ``cfg.dt`` of motion in 5 sub-steps (a thin
    obstacle is not jumped over), each checked for collision.
    """
    states = []
    for scene, start, heading in jobs:
        st = _State(scene, *(float(v) for v in start), float(heading))
        st.path.append((st.x, st.z))
        st.min_clear = clearance(scene, st.x, st.z, st.y)
        st.collided = st.min_clear < cfg.radius
        states.append(st)
    for _ in range(cfg.steps):
        active = [s for s in states if not s.collided]
        if not active:
            break
        for st, depth in zip(active, _depths(estimator, active, scale, control, height, width)):
            cmd = command(obstacle_map(depth, control.window), depth.shape[-1], control, st.prev, st.side)
            st.prev, st.side = cmd.phi_dot, cmd.side
            phi_dot = float(np.clip(cmd.phi_dot, -cfg.max_yaw_rate, cfg.max_yaw_rate))
            st.yaws.append(phi_dot)
            st.speeds.append(cmd.speed)
            st.stalled += cmd.speed < STALL_SPEED
            st.heading -= phi_dot * cfg.dt  # phi_dot > 0 turns left, towards -x of the camera
            v = cfg.speed * cmd.speed
            n_sub = 5
            for _ in range(n_sub):
                st.x += v * cfg.dt / n_sub * np.sin(st.heading)
                st.z += v * cfg.dt / n_sub * np.cos(st.heading)
                st.distance += v * cfg.dt / n_sub
                c = clearance(st.scene, st.x, st.z, st.y)
                st.min_clear = min(st.min_clear, c)
                if c < cfg.radius:
                    st.collided = True
                    break
            st.path.append((st.x, st.z))
    return [Flight(estimator.name, np.array(s.path), np.array(s.yaws), np.array(s.speeds), bool(s.collided),
                   float(s.min_clear), float(s.distance), float(s.stalled * cfg.dt)) for s in states]


def fly(scene: Scene, start: np.ndarray, heading: float, estimator, scale: float, control: ControlConfig,
        cfg: FlightConfig, height: int, width: int) -> Flight:
    """One flight (``fly_batch`` of one job)."""
    return fly_batch([(scene, start, heading)], estimator, scale, control, cfg, height, width)[0]
