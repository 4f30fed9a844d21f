"""The board flow on GVSoC, on both boards (gapuino_v3, ai_deck): the image the SDK builds, with
the weight image in its HyperFlash readfs partition, boots, checks the weights, captures frames
through the Himax camera model from 324x244 PGM files, crops and resizes them on the GAP8, runs
the network and sends the setpoint frame on the UART. Every graph output equals the numpy
oracle's on the camera frame preprocessed the GAP8's way (camera_preprocess); a weight image with
one flipped byte, and none at all, are refused before any inference.

The model is the tiny seeded student (32 x 48) of tests/test_emit.py: one board's build takes
one to two minutes and a boot over 2 frames 6 to 20 s on GVSoC here; docs/flying.md says why the
suite runs it rather than the shipped model, and gives the shipped model's board-flow figures.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddnd_deploy.emit import flash_image
from ddnd_deploy.emit.writer import emit
from ddnd_deploy.intops.oracle import run_oracle
from ddnd_deploy.verify.gvsoc import (CAM_H, CAM_W, BoardApp, camera_preprocess, crc16_ccitt_false, fnv1a,
                                      gvsoc_missing, loop_figures, outputs_by_name)
from tests.test_emit import H, W, tiny  # noqa: F401  (the module fixture)

pytestmark = [pytest.mark.slow, pytest.mark.gvsoc,
              pytest.mark.skipif(gvsoc_missing() is not None, reason=str(gvsoc_missing()))]

FAULT_WEIGHTS = 1          # DDND_LINK_FAULT_WEIGHTS (ddnd_link.h)
STEP_FS, STEP_IMAGE = 4, 5  # main.c's boot steps
E_CRC = -7                 # DDND_IMAGE_E_CRC (ddnd_image.h)
FS_NO_PARTITIONS = -4      # open_fs (main.c): the flash's partition table has no entry


def camera_frames(oakd_dir, names=("corridor_left.png", "desk_right.png", "bedroom_chair_left.png",
                                   "donkey_toy_left.png")) -> list[np.ndarray]:
    """Real frames blown up to the HM01B0's 324 x 244 (nearest), as the camera would give them."""
    from PIL import Image

    cams = []
    for n in names:
        a = np.asarray(Image.open(oakd_dir / n).convert("L"))
        ys = (np.arange(CAM_H) * a.shape[0]) // CAM_H
        xs = (np.arange(CAM_W) * a.shape[1]) // CAM_W
        cams.append(np.ascontiguousarray(a[ys][:, xs]))
    return cams


@pytest.fixture(scope="module")
def board_c(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("board") / "gap8"
    emit(tiny[1], out)
    return out


@pytest.fixture(scope="module", params=["gapuino_v3", "ai_deck"])
def board(request, board_c, tmp_path_factory):
    """(board name, the board image built once for it under GVSoC)."""
    return request.param, BoardApp(board_c, tmp_path_factory.mktemp(f"work_{request.param}"),
                                   board=request.param, n_frames=2, timeout=900)


def test_board_flow_is_bit_exact_on_camera_frames(board, board_c, tiny, oakd_dir):
    name, app = board
    graph = tiny[1]
    # 4 images in the camera model's stream for the 2 frames the application captures: the
    # model streams on between captures, so a capture may get a later image
    cams = camera_frames(oakd_dir)
    assert cams[0].shape == (CAM_H, CAM_W) and len({c.tobytes() for c in cams}) == 4
    rc, res, log = app.run(cams, tag="frames")
    assert rc == 0 and res["fault"] is None, log[-2000:]
    payload = flash_image.unpack((board_c / "ddnd_l3.bin").read_bytes())
    assert res["boot"] is not None and res["boot"]["image_bytes"] == len(payload["payload"])
    assert len(res["frames"]) == 2
    by_sum = {fnv1a(c.tobytes()): k for k, c in enumerate(cams)}
    seen = set()
    for k, got in enumerate(res["frames"]):
        # the frame the camera model delivered, by its checksum
        assert got["camera_fnv1a"] in by_sum, (k, got["camera_fnv1a"])
        cam = cams[by_sum[got["camera_fnv1a"]]]
        seen.add(by_sum[got["camera_fnv1a"]])
        x = camera_preprocess(cam, H, W)
        env = run_oracle(graph, x)
        outs = outputs_by_name(graph, got)
        assert set(outs) == set(graph.outputs)
        for o in graph.outputs:
            assert np.array_equal(outs[o], env[o]), (name, k, o, int(np.count_nonzero(outs[o] != env[o])))
        # the setpoint frame: the one printed is the one on the UART, with the frame's command
        sp = got["setpoint"]
        assert sp is not None and len(sp) == 14 and sp[0] == 0xDD and sp[1] == 0x03
        assert crc16_ccitt_false(sp[1:12]) == int.from_bytes(sp[12:14], "little")
        assert sp[2] == k and sp[3] == 0
        assert int.from_bytes(sp[4:8], "little", signed=True) == got["yaw_deg_q16"]
        assert int.from_bytes(sp[8:12], "little", signed=True) == got["speed_m_s_q16"]
    assert len(seen) == 2                  # two different frames
    assert [f["bytes"] for f in res["uart"]] == [f["setpoint"] for f in res["frames"]]
    # every phase of the loop timed, the network the largest
    fig = loop_figures(res, int(np.mean([f["cycles"] for f in res["frames"]])), res["frames"][-1]["cluster_hz"])
    ph = fig["loop_phases_us"]
    assert all(ph[p] > 0 for p in ("capture_us", "preprocess_us", "network_us", "control_us", "send_us")), ph
    assert ph["network_us"] == max(ph.values())
    assert 0.5 < fig["loop_over_network_fps"] <= 1.0, fig


def test_board_refuses_a_flipped_byte_and_a_missing_partition(board, board_c):
    name, app = board
    cams = [np.full((CAM_H, CAM_W), 128, np.uint8)]
    image = bytearray((board_c / "ddnd_l3.bin").read_bytes())
    image[flash_image.HEADER_BYTES + (len(image) - flash_image.HEADER_BYTES) // 2] ^= 0x01  # a payload byte
    for tag, kwargs, step, detail in (("flipped", {"image": bytes(image)}, STEP_IMAGE, E_CRC),
                                      ("missing", {"partition": False}, STEP_FS, FS_NO_PARTITIONS)):
        rc, res, log = app.run(cams, tag=tag, **kwargs)
        assert rc == 16 + FAULT_WEIGHTS, (name, tag, rc, log[-2000:])
        f = res["fault"]
        assert f is not None and f["status"] == FAULT_WEIGHTS, (name, tag, f)
        assert (f["step"], f["detail"]) == (step, detail), (name, tag, f)
        assert res["frames"] == [] and res["boot"] is None      # no inference ran
        # the status frame went out on the UART: status = the fault, yaw = speed = 0
        sp = res["fault_setpoint"]
        assert sp is not None and sp[3] == FAULT_WEIGHTS and sp[4:12] == bytes(8)
        assert [u["bytes"] for u in res["uart"]] == [sp]


def bayer_frames(oakd_dir, names=("corridor_left.png", "desk_right.png")) -> list[np.ndarray]:
    """Colour frames as the colour HM01B0 gives them: 324 x 244 RGGB mosaics (R G on even rows,
    G B on odd ones) of 162 x 122 quads: camera_frames' real frames at every second row and
    column. They are grey, so the three planes are made to differ: R the frame, G the frame
    upside down, B its negative."""
    raws = []
    for grey in camera_frames(oakd_dir, names):
        q = grey[0::2, 0::2]
        raw = np.empty((CAM_H, CAM_W), np.uint8)
        raw[0::2, 0::2], raw[0::2, 1::2], raw[1::2, 0::2], raw[1::2, 1::2] = q, q[::-1], q[::-1], 255 - q
        raws.append(raw)
    return raws


def test_bayer_board_flow_is_bit_exact_on_the_quads_grey(tiny, oakd_dir, tmp_path):
    """emit --camera bayer on ai_deck: the captured RGGB frames averaged to grey over their 2x2
    quads on the cluster, every output bit-exact against the oracle on bayer_preprocess's input
    (which the plain crop/resize of the same frames is not)."""
    from ddnd_deploy.emit.writer import emitted_camera
    from ddnd_deploy.verify.gvsoc import bayer_preprocess, board_outputs

    graph = tiny[1]
    out = tmp_path / "gap8"
    emit(graph, out, camera="bayer")
    assert emitted_camera(out) == "bayer"
    raws = bayer_frames(oakd_dir)
    for raw in raws:
        assert not np.array_equal(bayer_preprocess(raw, H, W), camera_preprocess(raw, H, W))
    res = board_outputs(out, graph, raws, tmp_path / "work", board="ai_deck", timeout=900)
    assert res["bit_exact"] and res["mismatched_elements"] == 0, res
    assert res["setpoints_on_uart"] == 2 and res["frames"] == 2
