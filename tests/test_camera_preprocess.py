"""The camera-frame preprocessing in C (ddnd_pgm.c: ddnd_crop_resize, and its table-driven form
ddnd_crop_resize_plan + _rows that the GAP8 application runs, the rows split between the 8
cluster cores) against its numpy twin (verify.gvsoc.camera_preprocess, what the oracle is fed in
the board flow), on the AI deck's 324 x 244 frames at the model sizes and on random sizes, wider
and taller than the model; and the grey input of a Bayer frame (ddnd_bayer_resize, emit
--camera bayer) against its twin (bayer_preprocess)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from ddnd_deploy.emit.writer import TEMPLATES
from tests.host_c import build_driver
from ddnd_deploy.verify.gvsoc import bayer_preprocess, camera_preprocess

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "ddnd_pgm.h"

static void put(const char *path, const uint8_t *p, size_t n)
{
    FILE *f = fopen(path, "wb");
    fwrite(p, 1, n, f);
    fclose(f);
}

/* argv: sw sh dw dh in out_direct out_table out_team out_bayer: the frame resized whole, by the
 * tables, by the tables in the 8 cores' row shares (the last core's first), and (sides even)
 * the Bayer frame's grey */
int main(int argc, char **argv)
{
    int32_t sw, sh, dw, dh, core;
    uint8_t *src, *a, *b, *c, *d;
    uint16_t *sx, *sy, *bx, *by;
    FILE *f;
    if (argc != 10) return 2;
    sw = atoi(argv[1]); sh = atoi(argv[2]); dw = atoi(argv[3]); dh = atoi(argv[4]);
    src = malloc((size_t)sw * sh); a = malloc((size_t)dw * dh); b = malloc((size_t)dw * dh);
    c = malloc((size_t)dw * dh); d = malloc((size_t)dw * dh);
    sx = malloc(sizeof(uint16_t) * dw); sy = malloc(sizeof(uint16_t) * dh);
    bx = malloc(sizeof(uint16_t) * dw); by = malloc(sizeof(uint16_t) * dh);
    f = fopen(argv[5], "rb");
    if (!f || fread(src, 1, (size_t)sw * sh, f) != (size_t)sw * sh) return 3;
    fclose(f);
    ddnd_crop_resize(src, sw, sh, a, dw, dh);
    ddnd_crop_resize_plan(sw, sh, dw, dh, sx, sy);
    ddnd_crop_resize_apply(src, sw, sx, sy, b, dw, dh);
    for (core = 7; core >= 0; --core) {
        ddnd_crop_resize_rows(src, sw, sx, sy, c, dw, dh * core / 8, dh * (core + 1) / 8);
    }
    put(argv[6], a, (size_t)dw * dh);
    put(argv[7], b, (size_t)dw * dh);
    put(argv[8], c, (size_t)dw * dh);
    if (sw % 2 == 0 && sh % 2 == 0) {
        ddnd_bayer_resize(src, sw, sh, d, dw, dh, bx, by);
        put(argv[9], d, (size_t)dw * dh);
    }
    free(src); free(a); free(b); free(c); free(d); free(sx); free(sy); free(bx); free(by);
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    src = TEMPLATES / "common"
    return build_driver(tmp_path_factory.mktemp("crop"), DRIVER, [src / "ddnd_pgm.c"], src)


def _run(driver, tmp_path, cam: np.ndarray, dh: int, dw: int) -> dict[str, np.ndarray]:
    """The driver's outputs: 'direct', 'table', 'team' and, for even sides, 'bayer'."""
    sh, sw = cam.shape
    src = tmp_path / "src.raw"
    outs = {k: tmp_path / f"{k}.raw" for k in ("direct", "table", "team", "bayer")}
    for p in outs.values():
        p.unlink(missing_ok=True)
    src.write_bytes(np.ascontiguousarray(cam).tobytes())
    proc = subprocess.run([str(driver), str(sw), str(sh), str(dw), str(dh), str(src), *map(str, outs.values())],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return {k: np.frombuffer(p.read_bytes(), np.uint8).reshape(dh, dw) for k, p in outs.items() if p.exists()}


SIZES = [((244, 324), (128, 160)), ((244, 324), (224, 320)), ((244, 324), (96, 128)), ((244, 324), (200, 200)),
         ((128, 160), (128, 160)), ((50, 100), (32, 48)), ((300, 90), (64, 64)), ((7, 5), (3, 2))]


@pytest.mark.parametrize("src, dst", SIZES, ids=[f"{s[1]}x{s[0]}-to-{d[1]}x{d[0]}" for s, d in SIZES])
def test_crop_resize_equals_its_numpy_twin(driver, tmp_path, src, dst):
    cam = np.random.default_rng(sum(src) + sum(dst)).integers(0, 256, src, dtype=np.uint8)
    got = _run(driver, tmp_path, cam, *dst)
    want = camera_preprocess(cam, *dst)
    for k in ("direct", "table", "team"):
        assert np.array_equal(got[k], want), k
    if src == dst:
        assert np.array_equal(got["direct"], cam)          # identity when the sizes match
    if src[0] % 2 == 0 and src[1] % 2 == 0:
        assert np.array_equal(got["bayer"], bayer_preprocess(cam, *dst))


def test_crop_resize_on_random_sizes(driver, tmp_path):
    rng = np.random.default_rng(7)
    for _ in range(12):
        sh, sw = (int(v) for v in rng.integers(2, 400, 2))
        dh, dw = int(rng.integers(1, sh + 1)), int(rng.integers(1, sw + 1))
        cam = rng.integers(0, 256, (sh, sw), dtype=np.uint8)
        got = _run(driver, tmp_path, cam, dh, dw)
        want = camera_preprocess(cam, dh, dw)
        for k in ("direct", "table", "team"):
            assert np.array_equal(got[k], want), (k, sh, sw, dh, dw)
        if sh % 2 == 0 and sw % 2 == 0:
            assert np.array_equal(got["bayer"], bayer_preprocess(cam, dh, dw)), (sh, sw, dh, dw)


def _mosaic(r: np.ndarray, g: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The RGGB frame of a colour image (H/2 x W/2 planes): R G on even rows, G B on odd ones."""
    h, w = r.shape
    raw = np.empty((2 * h, 2 * w), np.uint8)
    raw[0::2, 0::2], raw[0::2, 1::2], raw[1::2, 0::2], raw[1::2, 1::2] = r, g, g, b
    return raw


def test_bayer_grey_is_the_quads_mean(driver, tmp_path):
    """A flat colour gives (R + 2G + B + 2) // 4 everywhere; a grey scene (R = G = B) its grey at
    the quad of each sampled pixel, at the AI deck's frame and the shipped model's input."""
    for rgb, want in (((200, 100, 40), (200 + 200 + 40 + 2) // 4), ((255, 255, 255), 255), ((1, 0, 2), 1)):
        planes = [np.full((122, 162), v, np.uint8) for v in rgb]
        got = _run(driver, tmp_path, _mosaic(*planes), 128, 160)
        assert np.all(got["bayer"] == want), rgb
        assert np.array_equal(bayer_preprocess(_mosaic(*planes), 128, 160), got["bayer"])
    grey = np.random.default_rng(3).integers(0, 256, (122, 162), dtype=np.uint8)
    got = _run(driver, tmp_path, _mosaic(grey, grey, grey), 128, 160)
    # the quad of each sampled pixel, from frames holding each pixel's quad row and quad column
    qy = camera_preprocess(np.repeat(np.arange(244)[:, None] // 2, 324, 1).astype(np.uint8), 128, 160)
    qx = camera_preprocess(np.repeat(np.arange(324)[None, :] // 2, 244, 0).astype(np.uint8), 128, 160)
    assert np.array_equal(got["bayer"], grey[qy, qx])


def test_bayer_twin_refuses_odd_sides():
    with pytest.raises(ValueError, match="even sides"):
        bayer_preprocess(np.zeros((5, 6), np.uint8), 2, 2)


def test_emit_camera_header_names_the_preprocessing(tmp_path):
    from ddnd_deploy.emit.writer import camera_header, emitted_camera
    from ddnd_deploy.errors import DDNDError

    for camera, bayer in (("grey", 0), ("bayer", 1)):
        (tmp_path / "ddnd_camera.h").write_text(camera_header(camera))
        assert f"#define DDND_CAMERA_BAYER {bayer}\n" in camera_header(camera)
        assert emitted_camera(tmp_path) == camera
    with pytest.raises(DDNDError, match="unknown camera 'rgb'"):
        camera_header("rgb")
    with pytest.raises(DDNDError, match="no ddnd_camera.h"):
        emitted_camera(tmp_path / "elsewhere")
