"""``simulate``: every executor flown through seeded held-out scenes, with figures and a report.

Scene seeds: held-out flights use ``EVAL_SEEDS[5000:]`` (``scene_seeds``); gain tuning uses
``TRAIN_SEEDS[95000:]`` (``train_seeds``), disjoint from them by construction. The metric
scale of the networks' depth is fixed once from views of the first training flight scene, so
nothing about the held-out scenes enters the flights but their pixels.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ddnd_deploy.control.arbitration import ControlConfig
from ddnd_deploy.data.scenes import EVAL_SEEDS, TRAIN_SEEDS, make_path, make_scene, render
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.fileio import write_text
from ddnd_deploy.sim.estimators import metric_scale
from ddnd_deploy.sim.figures import trajectory_figure
from ddnd_deploy.sim.flight import fly_batch
from ddnd_deploy.sim.report import markdown
from ddnd_deploy.sim.world import FlightConfig, flight_scene

SIM_SEED_OFFSET = 5_000  # simulator scenes: EVAL_SEEDS[5000:], apart from the evaluation scenes
TUNE_SEED_OFFSET = 95_000  # tuning scenes: TRAIN_SEEDS[95000:]


def scene_seeds(n: int, seed: int) -> list[int]:
    """Held-out flight scenes: block ``seed`` of EVAL_SEEDS[5000:] (1000 scenes a block)."""
    first = EVAL_SEEDS.start + SIM_SEED_OFFSET + seed * 1000
    if n > 1000 or first + n > EVAL_SEEDS.stop:
        raise DDNDError(f"--scenes {n} with --seed {seed} leaves the held-out seed range; use fewer scenes")
    return list(range(first, first + n))


def train_seeds(n: int) -> list[int]:
    """Training flight scenes for tuning gains (never held out)."""
    first = TRAIN_SEEDS.start + TUNE_SEED_OFFSET
    if first + n > TRAIN_SEEDS.stop:
        raise DDNDError(f"at most {TRAIN_SEEDS.stop - first} tuning scenes, asked for {n}")
    return list(range(first, first + n))


def calibrate_scale(estimators, height: int, width: int, hfov_deg: float, scale_estimator=None) -> float:
    """Metres per network depth unit on a training scene: from ``scale_estimator``, else the float
    estimator, else the first network one (1.0 without any)."""
    networks = [e for e in estimators if not getattr(e, "uses_truth", False)]
    if scale_estimator is None and not networks:
        return 1.0
    if scale_estimator is None:
        scale_estimator = next((e for e in networks if e.name == "float"), networks[0])
    s0 = train_seeds(1)[0]
    scene0 = make_scene(s0)
    views = [render(scene0, p, height, width, hfov_deg) for p in make_path(scene0, 4, s0)]
    return metric_scale(scale_estimator, np.stack([v[0] for v in views]), np.stack([v[1] for v in views]))


def fly_scenes(estimators, seeds, scale, height, width, flight: FlightConfig, control: ControlConfig,
               progress=None) -> tuple[list, dict]:
    """(scenes, flights by executor): every estimator through every seed's flight scene."""
    say = progress or (lambda msg: None)
    scenes = [flight_scene(s, flight) for s in seeds]
    flights = {}
    for est in estimators:
        t0 = time.perf_counter()
        flights[est.name] = fly_batch(scenes, est, scale, control, flight, height, width)
        say(f"flew {len(seeds)} scenes: {est.name} ({est.backend}) in {time.perf_counter() - t0:.1f} s")
    return scenes, flights


def totals(flights, dt: float) -> dict:
    """Per executor: collisions, worst and mean minimum clearance, distance flown, time stalled."""
    out = {}
    for name, fl in flights.items():
        out[name] = {
            "collisions": int(sum(f.collided for f in fl)),
            "min_clearance_m": round(float(min(f.min_clearance for f in fl)), 4),
            "mean_min_clearance_m": round(float(np.mean([f.min_clearance for f in fl])), 4),
            "distance_m": round(float(sum(f.distance for f in fl)), 3),
            "stalled_s": round(float(sum(f.stalled_s for f in fl)), 3),
        }
    return out


def simulate(estimators, n_scenes=20, seed=0, height=128, width=160, flight=FlightConfig(),
             control=ControlConfig(hfov_deg=80.0), out_dir="reports", figures=True, progress=None,
             scale_estimator=None) -> dict:
    """Fly every estimator through ``n_scenes`` held-out scenes; write simulate.{md,json} and figures."""
    seeds = scene_seeds(n_scenes, seed)
    scale = calibrate_scale(estimators, height, width, control.hfov_deg, scale_estimator)
    scenes, flights = fly_scenes(estimators, seeds, scale, height, width, flight, control, progress)
    out_dir = Path(out_dir)
    per_scene, fig_paths = [], []
    for i, (s, (scene, _, _)) in enumerate(zip(seeds, scenes)):
        these = [flights[e.name][i] for e in estimators]
        per_scene.append({"seed": s, "kind": scene.kind, "flights": {f.executor: f.summary() for f in these}})
        if figures:
            p = out_dir / "figures" / "simulate" / f"scene_{s}.png"
            trajectory_figure(p, scene, these, flight.radius, f"scene {s} ({scene.kind})")
            fig_paths.append(p)
    summary = {
        "scenes": len(seeds),
        "seeds": seeds,
        "size": [height, width],
        "metric_scale": round(scale, 6),
        "backends": {e.name: e.backend for e in estimators},
        "fallbacks": {e.name: e.reason for e in estimators if getattr(e, "reason", "")},
        "flight": flight.__dict__,
        "control": {k: v for k, v in control.__dict__.items()},
        "totals": totals(flights, flight.dt),
        "per_scene": per_scene,
        "figures": [str(p) for p in fig_paths],
    }
    write_text(out_dir / "simulate.json", json.dumps(summary, indent=2) + "\n")

    write_text(out_dir / "simulate.md", markdown(summary, out_dir))
    return summary
