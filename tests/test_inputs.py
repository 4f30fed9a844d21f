"""Inputs other than one grey channel: an RGB model from colour frames through quantize, budget,
emit (host, rv32, GVSoC) and verify, bit-exact; the frame layout of the C (planes); the input
normalisation options of quantize and a model's own per-channel normalisation; the colour
HM01B0's RGGB frame made RGB for an RGB model (C against its numpy twin), and the grey sensor
refused for it."""

from __future__ import annotations

import json
import subprocess

import cv2
import numpy as np
import onnx
import pytest
from onnx import numpy_helper as nh

from ddnd_deploy.emit.writer import TEMPLATES
from tests.host_c import build_driver
from tests.test_qdq import tiny_depth_model

H, W = 16, 20
MEAN, STD = "0.485,0.456,0.406", "0.229,0.224,0.225"


def colour_frames(n=3, h=32, w=40, seed=3) -> np.ndarray:
    """n x h x w x 3 RGB frames: smooth ramps of a different slope per channel plus noise (each
    channel differs from the others, so a channel mix-up shows in the outputs)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for _ in range(n):
        chans = [xx * (255 / w), yy * (255 / h), (xx + yy) * (255 / (h + w))]
        img = np.stack([c * rng.uniform(0.6, 1.0) + rng.normal(0, 18, c.shape) for c in chans], axis=-1)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return np.stack(out)


def write_colour(folder, frames) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"f{i}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))


def per_channel_model(channels=3) -> onnx.ModelProto:
    """The tiny depth model with its own normalisation per channel: Sub mean[c], Div std[c]."""
    m = tiny_depth_model(H, W, in_chans=channels)
    for init in m.graph.initializer:
        if init.name in ("mean", "std"):
            v = np.array([0.485, 0.456, 0.406] if init.name == "mean" else [0.229, 0.224, 0.225], np.float32)
            init.CopyFrom(nh.from_array(v[:channels].reshape(1, channels, 1, 1), init.name))
    return m


@pytest.fixture(scope="module")
def rgb(tmp_path_factory):
    """(folder, float model, QDQ model, colour calibration folder) of the tiny RGB model."""
    from tests.conftest import run_cli

    d = tmp_path_factory.mktemp("rgb")
    model = d / "rgb.onnx"
    model.write_bytes(tiny_depth_model(H, W, in_chans=3).SerializeToString())
    write_colour(d / "calib", colour_frames())
    qdq = d / "rgb.int8.onnx"
    res = run_cli("quantize", model, "--calib", d / "calib", "--no-adaround", "--method", "minmax",
                  "--no-cache", "-o", qdq, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["input"] == [1, 3, H, W]
    return d, model, qdq, d / "calib"


def test_frame_planes_is_the_input_tensors_layout():
    from ddnd_deploy.data.frames import frame_hw, frame_planes, frame_to_input

    f = colour_frames(1)[0]
    planes = frame_planes(f)
    assert planes.shape == (3, 32, 40) and frame_hw(f) == (32, 40)
    for c in range(3):
        assert np.array_equal(planes[c], f[..., c])
    # the float input is the same planes over 255
    assert np.array_equal(frame_to_input(f)[0], planes.astype(np.float32) / np.float32(255.0))
    grey = f[..., 0]
    assert frame_planes(grey).shape == (1, 32, 40) and np.array_equal(frame_planes(grey)[0], grey)


def test_colour_frames_load_as_rgb_and_grey_frames_are_refused_for_rgb(tmp_path):
    from ddnd_deploy.data.frames import load_frames
    from ddnd_deploy.errors import DDNDError

    frames = colour_frames(2)
    write_colour(tmp_path / "c", frames)
    got, names = load_frames(tmp_path / "c", 32, 40, channels=3)
    assert got.shape == (2, 32, 40, 3) and np.array_equal(got, frames)   # R, G, B order, PNG lossless
    (tmp_path / "g").mkdir()
    cv2.imwrite(str(tmp_path / "g" / "a.png"), frames[0][..., 0])
    with pytest.raises(DDNDError, match="frame has 1 channel.* the model needs 3; give colour frames"):
        load_frames(tmp_path / "g", 32, 40, channels=3)


def test_grey_calibration_frames_for_an_rgb_model_exit_2_and_write_nothing(rgb, cli_run, tmp_path):
    _, model, _, _ = rgb
    (tmp_path / "g").mkdir()
    cv2.imwrite(str(tmp_path / "g" / "a.png"), colour_frames(1)[0][..., 1])
    out = tmp_path / "x.onnx"
    res = cli_run("quantize", model, "--calib", tmp_path / "g", "--no-adaround", "--no-cache", "-o", out)
    assert res.exit_code == 2 and not out.exists()
    err = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "the model needs 3; give colour frames" in err[0]


def test_rgb_model_lowers_with_a_three_plane_input_and_budget_counts_it(rgb, cli_run, tmp_path):
    from ddnd_deploy.intops.oracle import run_oracle
    from ddnd_deploy.quant.lower import lower_qdq

    _, _, qdq, _ = rgb
    graph = lower_qdq(qdq)
    inp = graph.tensors[graph.inputs[0]]
    assert tuple(inp.shape) == (1, 3, H, W) and inp.dtype == "uint8" and graph.meta["input_channels"] == 3
    f = colour_frames(1, H, W)[0]
    a = run_oracle(graph, f)                                   # H x W x 3
    b = run_oracle(graph, f.transpose(2, 0, 1)[None])          # the tensor's 1 x 3 x H x W
    assert all(np.array_equal(a[o], b[o]) for o in graph.outputs)
    swapped = run_oracle(graph, np.ascontiguousarray(f[..., ::-1]))   # B and R swapped: another output
    assert not np.array_equal(a[graph.outputs[0]], swapped[graph.outputs[0]])
    res = cli_run("budget", qdq, "--target", "gap8", "--json", "-o", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    b = json.loads(res.stdout)
    assert b["input"] == [H, W] and b["input_channels"] == 3 and b["input_bytes"] == 3 * H * W
    first = b["layers"][0]             # the camera-code table reads and writes the three planes
    assert first["output_shape"] == [1, 3, H, W] and first["activation_bytes"] == 2 * 3 * H * W
    assert f"input 3x{H}x{W}" in cli_run("budget", qdq, "--target", "gap8", "-o", tmp_path / "rep").stdout


@pytest.mark.slow
def test_rgb_model_emit_check_host_and_verify_bit_exact(rgb, cli_run):
    d, model, qdq, calib = rgb
    out = d / "gap8"
    res = cli_run("emit", qdq, "-o", out, "--check", "host", "--frames", calib, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["c_host"]["bit_exact"] is True
    header = (out / "ddnd_network.h").read_text()
    assert "#define DDND_IN_CHANNELS 3\n" in header and "RGB frame (3 planes: R, G, B)" in header
    camera = (out / "ddnd_camera.h").read_text()       # an RGB model's default: the colour sensor
    assert "#define DDND_CAMERA_BAYER 1\n" in camera and "#define DDND_CAMERA_RGB 1\n" in camera
    res = cli_run("verify", model, qdq, "--frames", calib, "--calib", calib, "-o", d / "rep", "--c", out,
                  "--rv32-frames", "1", "--no-figures", "--json")
    summary = json.loads(res.stdout)
    assert summary["executors"]["c_host"]["bit_exact"] is True and summary["executors"]["c_host"]["frames"] == 3
    assert summary["executors"]["oracle"]["frames"] == 3 and "input_normalisation" not in summary


@pytest.mark.rv32
def test_rgb_model_is_bit_exact_on_rv32(rgb, cli_run):
    from ddnd_deploy.emit.build import rv32_missing

    if rv32_missing() is not None:
        pytest.skip(f"rv32 needs the cross compiler and qemu: {rv32_missing()}")
    d, _, qdq, calib = rgb
    res = cli_run("emit", qdq, "-o", d / "gap8_rv32", "--check", "rv32", "--frames", calib, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["c_rv32"]["bit_exact"] is True


def test_grey_sensor_for_an_rgb_model_is_refused_in_one_line(rgb, cli_run, tmp_path):
    _, _, qdq, _ = rgb
    out = tmp_path / "gap8"
    res = cli_run("emit", qdq, "-o", out, "--camera", "grey")
    assert res.exit_code == 2 and not out.exists()
    err = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "RGB input but --camera grey" in err[0] and "--camera bayer" in err[0]


def test_camera_header_of_a_grey_model_is_unchanged_by_rgb(tmp_path):
    from ddnd_deploy.emit.writer import camera_header, emitted_camera
    from ddnd_deploy.errors import DDNDError

    for camera, channels, name in (("grey", 1, "grey"), ("bayer", 1, "bayer"), ("bayer", 3, "rgb")):
        text = camera_header(camera, channels)
        assert f"#define DDND_CAMERA_RGB {int(name == 'rgb')}\n" in text
        (tmp_path / "ddnd_camera.h").write_text(text)
        assert emitted_camera(tmp_path) == name
    with pytest.raises(DDNDError, match="takes 4 input channels"):
        camera_header("bayer", 4)


RGB_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "ddnd_pgm.h"

/* argv: sw sh dw dh in out_whole out_team: the RGGB frame made RGB and resized, whole and by the
 * 8 cores' row shares (the last core's first) */
int main(int argc, char **argv)
{
    int32_t sw, sh, dw, dh, core;
    uint8_t *src, *a, *b;
    uint16_t *sx, *sy;
    FILE *f;
    if (argc != 8) return 2;
    sw = atoi(argv[1]); sh = atoi(argv[2]); dw = atoi(argv[3]); dh = atoi(argv[4]);
    src = malloc((size_t)sw * sh); a = malloc((size_t)3 * dw * dh); b = malloc((size_t)3 * dw * dh);
    sx = malloc(sizeof(uint16_t) * dw); sy = malloc(sizeof(uint16_t) * dh);
    f = fopen(argv[5], "rb");
    if (!f || fread(src, 1, (size_t)sw * sh, f) != (size_t)sw * sh) return 3;
    fclose(f);
    ddnd_bayer_rgb(src, sw, sh, a, dw, dh, sx, sy);
    ddnd_crop_resize_plan(sw / 2, sh / 2, dw, dh, sx, sy);
    for (core = 7; core >= 0; --core) {
        ddnd_bayer_rgb_rows(src, sw, sx, sy, b, dw, dh, dh * core / 8, dh * (core + 1) / 8);
    }
    f = fopen(argv[6], "wb"); fwrite(a, 1, (size_t)3 * dw * dh, f); fclose(f);
    f = fopen(argv[7], "wb"); fwrite(b, 1, (size_t)3 * dw * dh, f); fclose(f);
    free(src); free(a); free(b); free(sx); free(sy);
    return 0;
}
"""


@pytest.mark.parametrize("sw,sh,dw,dh", [(324, 244, 20, 16), (324, 244, 160, 128), (40, 30, 7, 9), (64, 24, 12, 10)])
def test_bayer_rgb_in_c_equals_its_numpy_twin(tmp_path, sw, sh, dw, dh):
    from ddnd_deploy.verify.gvsoc import bayer_mosaic, bayer_rgb_preprocess

    src = TEMPLATES / "common"
    exe = build_driver(tmp_path, RGB_DRIVER, [src / "ddnd_pgm.c"], src)
    raw = np.random.default_rng(sw * dh).integers(0, 256, (sh, sw), dtype=np.uint8)
    (tmp_path / "in.raw").write_bytes(raw.tobytes())
    subprocess.run([str(exe), str(sw), str(sh), str(dw), str(dh), str(tmp_path / "in.raw"),
                    str(tmp_path / "a.raw"), str(tmp_path / "b.raw")], check=True)
    twin = bayer_rgb_preprocess(raw, dh, dw)
    assert twin.shape == (dh, dw, 3)
    for name in ("a.raw", "b.raw"):
        planes = np.fromfile(tmp_path / name, np.uint8).reshape(3, dh, dw)
        assert np.array_equal(planes.transpose(1, 2, 0), twin)
    # each pixel is its quad's R, rounded mean of the two G, B: on a mosaic of a flat colour, that colour
    flat = np.zeros((sh, sw, 3), np.uint8)
    flat[...] = (200, 101, 7)
    assert np.all(bayer_rgb_preprocess(bayer_mosaic(flat), dh, dw) == (200, 101, 7))
    g = np.zeros((sh, sw), np.uint8)
    g[0::2, 1::2], g[1::2, 0::2] = 10, 13           # G1 + G2 = 23: rounded half up, 12
    assert np.all(bayer_rgb_preprocess(g, dh, dw)[..., 1] == 12)


# ---- input normalisation -------------------------------------------------------------------

@pytest.mark.parametrize("args,why", [
    (("--input-std", "0"), "--input-std 0 must be > 0"),
    (("--input-std", "1,-2,1"), "--input-std -2 must be > 0"),
    (("--input-mean", "0.4,0.5"), "--input-mean has 2 values but the model has 3 input channels: give 1 or 3"),
    (("--input-std", "1,2,3,4"), "--input-std has 4 values but the model has 3 input channels"),
    (("--input-scale", "0"), "--input-scale 0 must be > 0"),
    (("--input-scale", "nan"), "--input-scale 'nan' is not a finite number"),
    (("--input-mean", "a,b,c"), "--input-mean 'a' is not a number"),
    (("--input-mean", "1,,2"), "give one number, or one per channel"),
])
def test_bad_normalisation_values_are_one_line_exit_2_and_no_file(rgb, cli_run, tmp_path, args, why):
    _, model, _, calib = rgb
    out = tmp_path / "x.onnx"
    res = cli_run("quantize", model, "--calib", calib, "--no-adaround", "--no-cache", "-o", out, *args)
    assert res.exit_code == 2 and not out.exists(), res.output
    err = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and why in err[0], res.stderr


def test_normalisation_options_equal_the_same_nodes_in_the_float_model(rgb, tmp_path):
    """--input-mean/--input-std on a model without normalisation give the QDQ file of the same
    model exported with that normalisation (the same scales, weights, integer graph), plus the
    metadata; the QDQ file runs in ORT as it is, and its normalisation is exact in the lowering."""
    from ddnd_deploy.intops.oracle import run_oracle
    from ddnd_deploy.quant.api import qdq_bytes
    from ddnd_deploy.quant.input_norm import META, InputNorm, normalised_model
    from ddnd_deploy.quant.lower import lower_qdq
    from ddnd_deploy.quant.settings import NEAREST

    raw = tiny_depth_model(H, W, in_chans=3)
    for init in raw.graph.initializer:       # the model without its own normalisation: x - 0, / 1
        if init.name in ("mean", "std"):
            init.CopyFrom(nh.from_array(np.array(0.0 if init.name == "mean" else 1.0, np.float32), init.name))
    frames = colour_frames(3, H, W)
    settings = NEAREST.but(method="minmax", input_mean=MEAN, input_std=STD)
    data, _ = qdq_bytes(raw, frames, settings, use_cache=False)
    norm = InputNorm(1 / 255, (0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
    ref, _ = qdq_bytes(normalised_model(raw, norm), frames, NEAREST.but(method="minmax"), use_cache=False)
    a, b = onnx.load_from_string(data), onnx.load_from_string(ref)
    meta = {p.key: p.value for p in a.metadata_props}
    assert meta[META["mean"]] == MEAN and meta[META["std"]] == STD and float(meta[META["scale"]]) == 1 / 255
    assert {p.key for p in b.metadata_props}.isdisjoint(META.values())
    assert [i.SerializeToString() for i in a.graph.initializer] == [i.SerializeToString() for i in b.graph.initializer]
    assert list(a.graph.node) == list(b.graph.node)
    ga, gb = lower_qdq(a), lower_qdq(b)
    for f in frames:
        ea, eb = run_oracle(ga, f), run_oracle(gb, f)
        assert all(np.array_equal(ea[o], eb[o]) for o in ga.outputs)
    # deterministic
    assert qdq_bytes(raw, frames, settings, use_cache=False)[0] == data


@pytest.mark.slow
def test_normalisation_options_survive_into_emit_and_verify(rgb, cli_run, tmp_path):
    d, model, _, calib = rgb
    qdq = tmp_path / "n.int8.onnx"
    res = cli_run("quantize", model, "--calib", calib, "--no-adaround", "--method", "minmax", "--no-cache",
                  "-o", qdq, "--input-mean", MEAN, "--input-std", STD, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["input_normalisation"] == \
        "(pixel * 0.00392157 - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]"
    out = tmp_path / "gap8"
    res = cli_run("emit", qdq, "-o", out, "--check", "host", "--frames", calib, "--json")
    assert res.exit_code == 0 and json.loads(res.stdout)["c_host"]["bit_exact"] is True, res.output
    res = cli_run("verify", model, qdq, "--frames", calib, "--calib", calib, "-o", tmp_path / "rep", "--c", out,
                  "--rv32-frames", "1", "--no-figures", "--json")
    summary = json.loads(res.stdout)
    assert summary["float_model"] == str(model)
    assert summary["input_normalisation"].startswith("(pixel * 0.00392157 - [0.485")
    assert summary["executors"]["c_host"]["bit_exact"] is True
    # the float reference is the model behind the same normalisation: the oracle is close to it,
    # while the raw model (fed pixel / 255) is not what was quantized
    good = summary["executors"]["oracle"]["sqnr_db"]
    from ddnd_deploy.verify.executors import run_ort
    from ddnd_deploy.data.frames import load_frames

    frames, _ = load_frames(calib, H, W, channels=3)
    raw = run_ort("float", model, frames).disp
    from ddnd_deploy.quant.lower import lower_qdq
    from ddnd_deploy.verify.executors import run_oracle_all
    from ddnd_deploy.verify.compare import sqnr_db

    oracle, _ = run_oracle_all(lower_qdq(qdq), frames)
    assert good is not None and good > sqnr_db(raw, oracle.disp) + 6
    assert "its input normalised as the QDQ file's first nodes do" in (tmp_path / "rep" / "verify.md").read_text()


def test_a_models_own_per_channel_normalisation_lowers_bit_exact(tmp_path):
    """A model whose graph starts with Sub mean[c], Div std[c] on its input: the float IR folds
    them into one per-channel 1x1 layer, the lowering keeps it on the input's exact grid, and the
    oracle in the ort rounding equals ONNX Runtime's integer kernels on the QDQ file bit for bit."""
    from ddnd_deploy.intops.oracle import dequantize, run_oracle
    from ddnd_deploy.quant.api import qdq_bytes
    from ddnd_deploy.quant.lower import lower_qdq
    from ddnd_deploy.quant.settings import NEAREST
    from ddnd_deploy.verify.executors import run_ort

    m = per_channel_model()
    frames = colour_frames(3, H, W)
    data, info = qdq_bytes(m, frames, NEAREST.but(method="minmax"), use_cache=False)
    q = onnx.load_from_string(data)
    exact = {p.key: p.value for p in q.metadata_props}["ddnd.quant.exact_input"]
    assert exact == "xn"                 # the folded normalisation's output, on the input's exact grid
    graph = lower_qdq(q, rounding="ort")
    assert graph.nodes[1].op == "dwconv2d" and graph.tensors[graph.nodes[1].outputs[0]].shape[1] == 3
    out = graph.tensors["disp_0"]
    ort = run_ort("ort_qdq", data, frames, (out.scale, out.zero_point), int8_kernels=True)
    got = np.stack([run_oracle(graph, f)["disp_0"].reshape(H, W) for f in frames]).astype(np.int64)
    assert np.array_equal(got, ort.q)
    assert np.allclose(dequantize(graph, "disp_0", got), ort.disp, atol=out.scale / 2)


def test_quantize_uses_the_models_own_input_size(cli_run, tmp_path):
    """Frames of another size are resized to the model's input (no --height/--width needed)."""
    model = tmp_path / "m.onnx"
    model.write_bytes(tiny_depth_model(12, 18, in_chans=3).SerializeToString())
    write_colour(tmp_path / "calib", colour_frames(2, 50, 60))
    res = cli_run("quantize", model, "--calib", tmp_path / "calib", "--no-adaround", "--no-cache", "--json",
                  "-o", tmp_path / "m.int8.onnx")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["input"] == [1, 3, 12, 18]


@pytest.mark.gvsoc
def test_rgb_model_on_gvsoc_files_and_board_flow_bit_exact(rgb, cli_run):
    """The RGB model's GAP8 application on GVSoC: one frame from a host file (its three planes),
    and one through the board flow on gapuino_v3 (the colour frame as the sensor's RGGB mosaic,
    bayer_mosaic, made RGB on the GAP8's cluster): every output equals the oracle's."""
    from ddnd_deploy.verify.gvsoc import gvsoc_missing

    if gvsoc_missing() is not None:
        pytest.skip(str(gvsoc_missing()))
    d, model, qdq, calib = rgb
    out = d / "gap8_gvsoc"
    assert cli_run("emit", qdq, "-o", out).exit_code == 0
    res = cli_run("verify", model, qdq, "--frames", calib, "--limit", "1", "--no-peer", "-o", d / "rep_gvsoc",
                  "--c", out, "--rv32-frames", "1", "--gvsoc-frames", "1", "--board", "gapuino_v3",
                  "--no-figures", "--json")
    summary = json.loads(res.stdout)
    gv = summary["executors"]["c_gvsoc"]
    assert gv["bit_exact"] is True and gv["frames"] == 1 and gv["cycles_per_frame"] > 0
    assert gv["board"]["bit_exact"] is True and gv["board"]["captured"] == [0]
    assert gv["board"]["setpoints_on_uart"] == 1
    # the random tiny model may miss the float-accuracy thresholds; no executor differs from the oracle
    assert not [f for f in summary["failures"] if "bit-exact" in f]


def test_frames_verb_writes_rgb_frames_for_an_rgb_model(cli_run, tmp_path):
    src = tmp_path / "src"
    frames = colour_frames(4, 40, 50)
    write_colour(src, frames)
    res = cli_run("frames", src, "-o", tmp_path / "out", "--height", "32", "--width", "40", "--channels", "3",
                  "--holdout-every", "0", "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["channels"] == 3
    from ddnd_deploy.data.frames import load_frames

    got, _ = load_frames(tmp_path / "out", 32, 40, channels=3)
    want, _ = load_frames(src, 32, 40, channels=3)
    assert got.shape == (4, 32, 40, 3) and np.array_equal(got, want)     # R, G, B kept, PNG lossless
    assert "RGB colour, resized to 40x32" in (tmp_path / "out" / "README.md").read_text()
    res = cli_run("frames", src, "-o", tmp_path / "out2", "--channels", "2")
    assert res.exit_code == 2 and not (tmp_path / "out2").exists()
