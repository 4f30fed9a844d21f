"""Losses and geometry pinned to hand-computed cases."""

import math

import numpy as np
import pytest
import torch

from ddnd_deploy.train import geometry, losses


def _img(seed=0, b=1, c=1, h=12, w=16):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, c, h, w, generator=g, dtype=torch.float64)


def test_identical_images_give_zero_photometric_loss():
    x = _img()
    assert torch.all(losses.ssim_loss(x, x).abs() < 1e-12)
    assert float(losses.photometric_error(x, x).max()) == pytest.approx(0.0, abs=1e-12)


def test_photometric_error_of_constant_images_is_l1_plus_ssim_by_hand():
    a = torch.full((1, 1, 5, 5), 0.2, dtype=torch.float64)
    b = torch.full((1, 1, 5, 5), 0.6, dtype=torch.float64)
    # constant windows: sigma = 0, SSIM = (2 mu_a mu_b + C1) / (mu_a^2 + mu_b^2 + C1)
    c1 = 0.01**2
    ssim = (2 * 0.2 * 0.6 + c1) / (0.2**2 + 0.6**2 + c1)
    expected = 0.85 * (1 - ssim) / 2 + 0.15 * 0.4
    assert torch.allclose(losses.photometric_error(a, b), torch.full_like(a, expected))


def test_smoothness_of_constant_disparity_is_zero_and_of_a_ramp_by_hand():
    img = _img(h=6, w=6)
    assert float(losses.smoothness_loss(torch.full((1, 1, 6, 6), 0.3, dtype=torch.float64), img)) == 0.0
    # horizontal ramp 1..6 on a flat image: mean 3.5, |dx| of d* = 1/3.5 everywhere, dy = 0
    ramp = torch.arange(1, 7, dtype=torch.float64).repeat(6, 1)[None, None]
    flat = torch.zeros_like(ramp)
    assert float(losses.smoothness_loss(ramp, flat)) == pytest.approx(1 / 3.5, rel=1e-6)
    # a strong image edge where the disparity changes damps the penalty by e^{-|dI|}
    edge = torch.ones_like(ramp) * torch.arange(6, dtype=torch.float64)
    assert float(losses.smoothness_loss(ramp, edge)) == pytest.approx(math.exp(-1) / 3.5, rel=1e-6)


def test_min_reprojection_takes_the_per_pixel_minimum_and_automask():
    target = torch.zeros(1, 1, 8, 8, dtype=torch.float64)
    good = target.clone()
    good[..., :, 4:] = 1.0  # right half wrong
    other = target.clone()
    other[..., :, :4] = 1.0  # left half wrong
    pe_good, pe_other = losses.photometric_error(good, target), losses.photometric_error(other, target)
    loss, mask = losses.min_reprojection_loss([good, other], [good + 1, other + 1], target, automask=True)
    assert float(loss) == pytest.approx(float(torch.minimum(pe_good, pe_other).mean()))
    assert float(loss) < 0.5 * min(float(pe_good.mean()), float(pe_other.mean()))
    assert torch.all(mask == 1)  # the unwarped sources (all ones) are worse everywhere
    # a static source (identity reprojection equal to the target) masks the wrong pixels out
    loss, mask = losses.min_reprojection_loss([good], [target], target, automask=True)
    assert torch.all(mask[..., :, 4:] == 0) and torch.all(mask[..., :, :2] == 1)
    assert float(loss) < 1e-4


def test_identity_pose_warp_returns_the_target():
    img = _img(h=8, w=10)
    depth = torch.rand(1, 1, 8, 10, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 5 + 1
    k = geometry.intrinsics_to_pixels(torch.tensor([[0.6, 0, 0.5], [0, 0.8, 0.5], [0, 0, 1.0]], dtype=torch.float64), 8, 10)
    pose = geometry.pose_to_matrix(torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    assert torch.allclose(pose[0], torch.eye(4, dtype=torch.float64))
    assert torch.allclose(geometry.warp(img, depth, k, pose), img, atol=1e-6)


def test_pure_translation_shifts_by_focal_times_baseline_over_depth():
    h, w = 6, 12
    img = _img(h=h, w=w)
    k = geometry.intrinsics_to_pixels(torch.tensor([[0.5, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1.0]], dtype=torch.float64), h, w)
    depth = torch.full((1, 1, h, w), 3.0, dtype=torch.float64)
    # fx = 6 px; moving the points -0.5 m in x shifts them by 6 * 0.5 / 3 = 1 pixel left
    t = geometry.pose_to_matrix(torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[-0.5, 0, 0]], dtype=torch.float64))
    out = geometry.warp(img, depth, k, t)
    assert torch.allclose(out[..., 1:], img[..., :-1], atol=1e-6)


def test_axis_angle_gives_a_rotation_and_inverse_pose_undoes_it():
    aa = torch.tensor([[0.1, -0.3, 0.2]], dtype=torch.float64)
    tr = torch.tensor([[0.5, 0.1, -0.2]], dtype=torch.float64)
    m = geometry.pose_to_matrix(aa, tr)
    r = m[0, :3, :3]
    assert torch.allclose(r @ r.T, torch.eye(3, dtype=torch.float64), atol=1e-6)
    assert float(torch.det(r)) == pytest.approx(1.0, abs=1e-6)
    # a rotation of pi/2 about z maps x to y
    rz = geometry.axis_angle_to_matrix(torch.tensor([[0, 0, math.pi / 2]], dtype=torch.float64))[0, :3, :3]
    assert torch.allclose(rz @ torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0, 1.0, 0], dtype=torch.float64), atol=1e-12)
    inv = geometry.pose_to_matrix(aa, tr, invert=True)
    assert torch.allclose(inv[0] @ m[0], torch.eye(4, dtype=torch.float64), atol=1e-6)


def test_backproject_then_project_is_the_pixel_grid():
    h, w = 5, 7
    k = geometry.intrinsics_to_pixels(torch.tensor([[0.7, 0, 0.45], [0, 0.9, 0.55], [0, 0, 1.0]], dtype=torch.float64), h, w)
    depth = torch.rand(1, 1, h, w, dtype=torch.float64) + 0.5
    pts = geometry.backproject(depth, torch.linalg.inv(k))
    assert torch.allclose(pts[0, 2], depth.reshape(-1))
    grid = geometry.project(pts, k, torch.eye(4, dtype=torch.float64)[None], h, w)
    u = (grid[0, ..., 0] + 1) / 2 * (w - 1)
    v = (grid[0, ..., 1] + 1) / 2 * (h - 1)
    assert torch.allclose(u, torch.arange(w, dtype=torch.float64).expand(h, w), atol=1e-9)
    assert torch.allclose(v, torch.arange(h, dtype=torch.float64)[:, None].expand(h, w), atol=1e-9)


def test_self_supervised_loss_is_zero_for_a_static_identical_triplet():
    from ddnd_deploy.nn.depthnet import disp_to_depth

    img = _img(h=16, w=16).float()
    disps = [torch.full((1, 1, 16 // 2**s, 16 // 2**s), 0.5) for s in range(3)]
    k = geometry.intrinsics_to_pixels(torch.tensor([[0.6, 0, 0.5], [0, 0.6, 0.5], [0, 0, 1.0]]), 16, 16)
    eye = torch.eye(4)[None]
    out = losses.self_supervised_loss(disps, img, [img, img], [eye, eye], k, disp_to_depth)
    assert float(out["smoothness"]) == 0.0
    assert float(out["loss"]) < 1e-4
