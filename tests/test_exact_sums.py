"""The oracle's integer sums done by float64 matrix products: equal to int64 ones, and int64 where
float64 could not hold every partial sum."""

import subprocess

import numpy as np
import pytest

from ddnd_deploy.emit import sdk
from ddnd_deploy.intops import kernels
from ddnd_deploy.intops.kernels import EXACT_F64, _conv_sums, exact_matmul

I64 = np.int64


def _conv_sums_int64(d, wg, kh, kw, stride, dilation, ho, wo):
    groups, cout_g = wg.shape[:2]
    acc = np.zeros((groups, cout_g, ho, wo), dtype=I64)
    for g in range(groups):
        for ky, kx, patch in kernels._windows(d[g], kh, kw, stride, dilation, ho, wo):
            acc[g] += np.tensordot(wg[g, :, :, ky, kx], patch, axes=([1], [0]))
    return acc


@pytest.mark.parametrize("groups,cin_g,cout_g,k,stride,dil,lim", [
    (1, 5, 7, 3, (1, 1), (1, 1), 255),          # int8 codes
    (1, 3, 4, 5, (2, 1), (1, 2), 65535),        # int16 codes
    (6, 1, 1, 3, (1, 1), (1, 1), 255),          # depthwise
    (2, 3, 2, 3, (2, 2), (1, 1), 255),          # grouped
    (1, 4, 3, 3, (1, 1), (1, 1), 2 ** 40),      # partial sums past 2^53: the int64 path
])
def test_conv_sums_equal_int64(groups, cin_g, cout_g, k, stride, dil, lim):
    rng = np.random.default_rng(groups * 100 + cin_g)
    h, w = 11, 9
    d = rng.integers(-lim, lim + 1, size=(groups, cin_g, h, w), dtype=I64)
    wg = rng.integers(-127, 128, size=(groups, cout_g, cin_g, k, k), dtype=I64)
    ho = (h - dil[0] * (k - 1) - 1) // stride[0] + 1
    wo = (w - dil[1] * (k - 1) - 1) // stride[1] + 1
    got = _conv_sums(d, wg, k, k, stride, dil, ho, wo)
    assert got.dtype == I64
    np.testing.assert_array_equal(got, _conv_sums_int64(d, wg, k, k, stride, dil, ho, wo))


def test_exact_matmul_at_and_past_the_float64_bound():
    rng = np.random.default_rng(3)
    a = rng.integers(-255, 256, size=(2, 7, 33), dtype=I64)
    b = rng.integers(-127, 128, size=(33, 5), dtype=I64)
    np.testing.assert_array_equal(exact_matmul(a, b), a @ b)
    # sums that float64 would round (2^60 + 1 is not a float64): kept in int64
    big = np.array([[2 ** 60, 1]], dtype=I64)
    one = np.array([[1], [1]], dtype=I64)
    assert 2 * 2 ** 60 >= EXACT_F64
    assert int(exact_matmul(big, one)[0, 0]) == 2 ** 60 + 1


def _planned():
    calls = []

    def fake(args, c_dir, env, timeout, wanted, whole):
        calls.append(args)
        return subprocess.CompletedProcess(args, 1 if "fail" in args else 0, "", "")

    return calls, fake


@pytest.mark.parametrize("targets,steps", [
    (["all", "run"], [["-jN", "build"], ["all", "run"]]),
    (["build"], [["-jN", "build"]]),
    (["clean", "build", "image"], [["clean"], ["-jN", "build"], ["image"]]),
    (["image", "flash_fs", "run"], [["image", "flash_fs", "run"]]),
])
def test_run_make_builds_the_elf_in_parallel_then_the_targets_in_order(monkeypatch, tmp_path, targets, steps):
    calls, fake = _planned()
    monkeypatch.setattr(sdk, "_make", fake)
    monkeypatch.setattr(sdk, "sdk_environ", lambda board: {})
    monkeypatch.setattr(sdk, "make_jobs", lambda: 5)
    proc = sdk.run_make(tmp_path, targets, {"N_FRAMES": "2"})
    assert proc.returncode == 0
    want = [["make", *[("-j5" if t == "-jN" else t) for t in step], "N_FRAMES=2"] for step in steps]
    assert calls == want


def test_a_timed_out_make_takes_its_children_with_it(tmp_path):
    # make's child sleeps far past the timeout; the whole process group is killed with it
    (tmp_path / "Makefile").write_text("build:\n\tsleep 60 & echo $$! > child.pid; wait\n")
    with pytest.raises(sdk.DDNDError, match="took longer than"):
        sdk._make(["make", "build"], tmp_path, None, 1.0, ["build"], 1.0)
    pid = int((tmp_path / "child.pid").read_text())
    proc = subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True)
    assert proc.stdout.strip() in ("", "Z"), f"sleep {pid} still runs: {proc.stdout!r}"
