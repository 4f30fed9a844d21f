"""Simulator geometry and control direction."""

import numpy as np

from ddnd_deploy.control.arbitration import ControlConfig, steer_from_depth
from ddnd_deploy.data.scenes import Box, make_scene
from ddnd_deploy.sim.world import FlightConfig, camera_pose, clearance, flight_scene


def test_clearance_to_walls_and_boxes():
    scene = make_scene(1_005_000)
    lo, hi = scene.bounds.lo, scene.bounds.hi
    x = (lo[0] + hi[0]) / 2
    assert abs(clearance(scene.__class__(scene.kind, scene.bounds, (), scene.lights, scene.textures), x, lo[2] + 1.0)
               - min(1.0, x - lo[0])) < 1e-9
    box = Box((x - 0.5, lo[1], lo[2] + 2.0), (x + 0.5, hi[1], lo[2] + 3.0), 0)
    s2 = scene.__class__(scene.kind, scene.bounds, (box,), scene.lights, scene.textures)
    assert abs(clearance(s2, x, lo[2] + 1.5) - 0.5) < 1e-9
    assert clearance(s2, x, lo[2] + 2.5) < 0  # inside the box


def test_low_box_is_flown_over():
    scene = make_scene(1_005_000)
    lo, hi = scene.bounds.lo, scene.bounds.hi
    x = (lo[0] + hi[0]) / 2
    low = Box((x - 0.5, hi[1] - 0.3, lo[2] + 2.0), (x + 0.5, hi[1], lo[2] + 3.0), 0)
    s2 = scene.__class__(scene.kind, scene.bounds, (low,), scene.lights, scene.textures)
    assert clearance(s2, x, lo[2] + 2.5, y=hi[1] - 1.0) > 0


def test_pose_looks_along_heading():
    pose = camera_pose(1.0, 0.0, 2.0, np.pi / 2)
    assert np.allclose(pose[:3, 2], [1, 0, 0])  # heading pi/2 looks along +x
    assert np.allclose(pose[:3, 0], [0, 0, -1])  # and its right is -z


def test_obstacle_on_the_right_turns_left():
    depth = np.full((40, 80), 10.0)
    depth[:, 50:] = 1.0  # near obstacle in the right half
    _, phi_dot = steer_from_depth(depth, ControlConfig(hfov_deg=80, c_avoid=1.0))
    assert phi_dot > 0  # positive: turn left (the simulator turns heading by -phi_dot * dt)


def test_blockers_are_placed_ahead():
    seed = 1_005_004   # seed % 4 == 0: a pillar scene
    scene, start, heading = flight_scene(seed, FlightConfig(blockers=2))
    base = make_scene(seed)
    assert scene.kind.endswith("pillars")
    assert len(scene.obstacles) > len(base.obstacles)
    ahead = np.array([np.sin(heading), np.cos(heading)])
    added = scene.obstacles[len(base.obstacles):]
    for b in added:
        centre = np.array([(b.lo[0] + b.hi[0]) / 2, (b.lo[2] + b.hi[2]) / 2]) - start[[0, 2]]
        assert centre @ ahead > 2.0


def test_flight_scenarios_cover_every_variant():
    from ddnd_deploy.sim.world import VARIANTS

    kinds = [flight_scene(s, FlightConfig())[0].kind for s in range(1_005_000, 1_005_020)]
    for v in VARIANTS:
        assert sum(k.endswith(v) for k in kinds) == 5
    assert any(k.startswith("corridor") for k in kinds) and any(k.startswith("room") for k in kinds)


def test_gap_wall_blocks_the_way_but_for_one_gap():
    seed = 1_005_001   # seed % 4 == 1: a wall with a gap
    scene, start, heading = flight_scene(seed, FlightConfig())
    base = make_scene(seed)
    walls = scene.obstacles[len(base.obstacles):]
    assert scene.kind.endswith("gap") and 1 <= len(walls) <= 2
    lo, hi = scene.bounds.lo, scene.bounds.hi
    across = 0 if walls[0].hi[2] - walls[0].lo[2] < 0.3 else 2
    covered = sum(w.hi[across] - w.lo[across] for w in walls)
    gap = (hi[across] - lo[across]) - covered
    assert 0.8 - 0.01 <= gap <= 1.1 + 0.01
    y = start[1]
    assert all(w.lo[1] <= y <= w.hi[1] for w in walls)   # floor to ceiling: it cannot be flown over


def test_low_texture_scene_is_flat():
    seed = 1_005_002   # seed % 4 == 2
    scene, _, _ = flight_scene(seed, FlightConfig())
    assert scene.kind.endswith("low-texture")
    walls = [0] + [b.texture for b in scene.obstacles]
    assert np.all(scene.textures[walls, 1] <= 0.02) and np.all(scene.textures[walls, 5] <= 0.02)


def test_tuning_and_held_out_seeds_are_disjoint():
    from ddnd_deploy.data.scenes import EVAL_SEEDS, TRAIN_SEEDS
    from ddnd_deploy.sim.run import scene_seeds, train_seeds

    held_out, train = set(scene_seeds(1000, 0)) | set(scene_seeds(20, 4)), set(train_seeds(5000))
    assert not held_out & train
    assert all(s in EVAL_SEEDS for s in held_out) and all(s in TRAIN_SEEDS for s in train)


def test_view_culling_leaves_the_render_unchanged(monkeypatch):
    from ddnd_deploy.data import scenes

    views = []
    for seed in (1_005_000, 1_005_001, 1_005_002, 1_005_003):
        scene, start, heading = flight_scene(seed, FlightConfig())
        for turn in (0.0, 1.3, 3.1):
            views.append((scene, camera_pose(*start, heading + turn)))
    culled = [scenes.render(s, p, 32, 40, 80.0) for s, p in views]
    depth_only = [scenes.render_depth(s, p, 32, 40, 80.0) for s, p in views]
    assert sum(len(scenes._in_view(s, p, np.array([[0.0, 0.0, 1.0]])).obstacles) < len(s.obstacles)
               for s, p in views) > 0
    monkeypatch.setattr(scenes, "_in_view", lambda scene, pose, rays: scene)
    full = [scenes.render(s, p, 32, 40, 80.0) for s, p in views]
    for (ci, cd), (fi, fd), d in zip(culled, full, depth_only):
        assert np.array_equal(ci, fi) and np.array_equal(cd, fd) and np.array_equal(d, fd)
