"""Bilinear Resize by integer factors other than 2 (upsample_bilinear) through the chain: the
numpy kernels against ONNX Runtime's Resize (coordinates, weights, the clamped borders), the
lowered QDQ graph against ORT's QDQ codes (ort rounding: equal at power-of-two factors; gap8:
within an LSB), the ELU -> Resize table form, the refusals at ``quantize`` and ``budget``, and a
tiny network (bench/bilinear.py) through quantize, budget, emit and verify (host and rv32 C, and
the GAP8 application on GVSoC where the kit is set up), bit-exact with the numpy oracle."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import onnx
import pytest
from onnx import helper as h
from onnx import numpy_helper as nh

from bench.bilinear import bilinear_net, random_frames
from ddnd_deploy.emit import build
from ddnd_deploy.emit.link import sdk_missing
from ddnd_deploy.emit.writer import emit
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.fixedpoint import float32_parts, quantize_multiplier
from ddnd_deploy.intops.oracle import run_oracle
from ddnd_deploy.plan.program import build_program
from ddnd_deploy.plan.tiles import band
from ddnd_deploy.quant.api import qdq_bytes
from ddnd_deploy.quant.lower import lower_qdq
from ddnd_deploy.quant.settings import NEAREST
from ddnd_deploy.targets.profile import load_target
from tests.bad_input_helpers import one_line
from tests.test_networks import tiny_chain
from tests.test_onnx_registry import _conv_then, _frames, _qdq, _quantize_refused
from tests.test_qdq import session

SCALES = [(3, 3), (4, 4), (2, 3), (1, 2), (3, 1), (5, 2), (1, 1)]


def _ort_resize(x, scale, ctm="half_pixel", sizes=False):
    """ONNX Runtime's float32 Resize (linear) of x by integer factors, given by scales or sizes."""
    sh, sw = scale
    if sizes:
        ins, init = ["x", "", "", "sz"], nh.from_array(np.array([*x.shape[:2], sh * x.shape[2], sw * x.shape[3]],
                                                                np.int64), "sz")
    else:
        ins, init = ["x", "", "sc"], nh.from_array(np.array([1, 1, sh, sw], np.float32), "sc")
    g = h.make_graph([h.make_node("Resize", ins, ["y"], mode="linear", coordinate_transformation_mode=ctm)], "r",
                     [h.make_tensor_value_info("x", onnx.TensorProto.FLOAT, list(x.shape))],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, None)], [init])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    m.ir_version = 8
    return session(m).run(None, {"x": x})[0]


@pytest.mark.parametrize("scale", SCALES)
@pytest.mark.parametrize("hw", [(1, 1), (1, 3), (4, 1), (5, 7)])
def test_the_taps_are_orts_resize(scale, hw):
    """The gap8 sum with the exact half-pixel weights over 4 sh sw is ORT's float32 Resize up to
    float32's rounding of its coordinates (both half_pixel and pytorch_half_pixel, scales or
    sizes), borders included (the clamped coordinate, ORT's 1/2 and 1/2 where both taps are the
    edge); at power-of-two factors the ort kernel is ORT's float32 bit for bit."""
    sh, sw = scale
    x = np.random.default_rng(sh * 7 + sw).integers(-128, 128, (1, 2, *hw))
    sx, sy = 1 / 37, 1 / 41
    exact = K.upsample_bilinear_gap8(x, 0, *quantize_multiplier(1.0), scale, 0, -10**9, 10**9) * sx / (4 * sh * sw)
    im, ex = float32_parts(sx)
    om, ey = float32_parts(sy)
    for ctm in ("half_pixel", "pytorch_half_pixel"):
        for sizes in (False, True):
            want = _ort_resize((x * np.float32(sx)).astype(np.float32), scale, ctm, sizes)
            assert want.shape == exact.shape
            assert np.abs(exact - want).max() <= 1e-6
            if (sh * sw) & (sh * sw - 1) == 0:
                e = ex - (4 * sh * sw).bit_length() + 1 - ey
                got = K.upsample_bilinear(x, 0, im, om, e, scale, 0, -10**6, 10**6)
                assert np.array_equal(got, np.rint(want / np.float32(sy)))


def test_at_x2_the_general_kernels_are_upsample2x():
    rng = np.random.default_rng(5)
    x = rng.integers(-128, 128, (1, 3, 4, 5))
    m, s = quantize_multiplier(1.13 / 16)
    assert np.array_equal(K.upsample_bilinear_gap8(x, 3, m, s, (2, 2), -1, -128, 127),
                          K.upsample2x_gap8(x, 3, m, s, -1, -128, 127))
    (im, ex), (om, ey) = float32_parts(1 / 68), float32_parts(1 / 69)
    assert np.array_equal(K.upsample_bilinear(x, 3, im, om, ex - 4 - ey, (2, 2), -1, -128, 127),
                          K.upsample2x(x, 3, im, om, ex - 4 - ey, -1, -128, 127))


def _resize_model(scale, sizes=False, ctm="half_pixel", hw=(12, 14), mode="linear", name="up"):
    """image -> 3x3 conv (4 channels) -> Resize of H and W by ``scale`` -> y."""
    sh, sw = scale
    out = (1, 4, int(hw[0] * sh), int(hw[1] * sw))
    if sizes:
        node = h.make_node("Resize", ["c", "", "", "sz"], ["y"], mode=mode, coordinate_transformation_mode=ctm,
                           name=name)
        inits = {"sz": np.array(out, np.int64)}
    else:
        node = h.make_node("Resize", ["c", "", "sc"], ["y"], mode=mode, coordinate_transformation_mode=ctm,
                           name=name)
        inits = {"sc": np.array([1, 1, sh, sw], np.float32)}
    return _conv_then([node], out_shape=out, extra_inits=inits), out


def _ort_codes(q, ig, x):
    y = ig.tensors["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    return np.rint(want.astype(np.float64) / y.scale).astype(np.int64) + y.zero_point


RESIZES = [((3, 3), False, "half_pixel"), ((4, 4), True, "half_pixel"), ((2, 3), False, "pytorch_half_pixel"),
           ((1, 2), True, "half_pixel"), ((2, 4), False, "half_pixel"), ((5, 1), True, "half_pixel")]


@pytest.mark.parametrize("scale,sizes,ctm,rounding",
                         [(*r, "gap8") for r in RESIZES] +
                         [(*r, "ort") for r in RESIZES if (r[0][0] * r[0][1]) & (r[0][0] * r[0][1] - 1) == 0])
def test_resize_codes_against_onnx_runtime(tmp_path, scale, sizes, ctm, rounding):
    """conv -> Resize (linear) lowers to upsample_bilinear: in the ort rounding (power-of-two
    factors) its codes are ORT's QDQ codes, every one; in the gap8 rounding within an LSB of them."""
    m, shape = _resize_model(scale, sizes, ctm)
    q = _qdq(m, tmp_path, rounding=rounding)
    ig = lower_qdq(q)
    node = ig.nodes[-1]
    assert node.op == "upsample_bilinear" and tuple(node.attrs["scale"]) == scale and ig.rounding == rounding
    for x in _frames(2, seed=3):
        got = run_oracle(ig, x)["y"]
        assert got.shape == shape
        want = _ort_codes(q, ig, x)
        if rounding == "ort":
            assert np.array_equal(got, want)
        else:
            assert np.abs(got - want).max() <= 1


def _elu_resize_qdq(tmp_path, scale, hw=(5, 7), channels=2, elu=True):
    """A QDQ file written by hand, as ORT's quantize_static writes an ELU before a Resize (no Q
    between them: ORT runs DQ -> Elu -> Resize -> Q in float32): image -> Q -> DQ -> 1x1 conv ->
    Q -> DQ -> Elu -> Resize -> Q -> DQ -> y (``elu`` False: no Elu)."""
    sh, sw = scale
    s = {"s": np.float32(1 / 255), "z": np.uint8(0), "cs": np.float32(0.031), "cz": np.int8(-7),
         "ys": np.float32(0.017), "yz": np.int8(20), "ws": np.float32(0.02), "wz": np.int8(0),
         "wq": np.array([[[[100]]], [[[-90]]]][:channels], np.int8), "sc": np.array([1, 1, sh, sw], np.float32)}
    nodes = [h.make_node("QuantizeLinear", ["image", "s", "z"], ["iq"]),
             h.make_node("DequantizeLinear", ["iq", "s", "z"], ["idq"]),
             h.make_node("DequantizeLinear", ["wq", "ws", "wz"], ["wdq"]),
             h.make_node("Conv", ["idq", "wdq"], ["c"], name="conv", kernel_shape=[1, 1]),
             h.make_node("QuantizeLinear", ["c", "cs", "cz"], ["cq"]),
             h.make_node("DequantizeLinear", ["cq", "cs", "cz"], ["cdq"]),
             *([h.make_node("Elu", ["cdq"], ["e"], name="elu", alpha=1.0)] if elu else []),
             h.make_node("Resize", ["e" if elu else "cdq", "", "sc"], ["r"], name="up", mode="linear"),
             h.make_node("QuantizeLinear", ["r", "ys", "yz"], ["rq"]),
             h.make_node("DequantizeLinear", ["rq", "ys", "yz"], ["y"])]
    g = h.make_graph(nodes, "q", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, *hw])],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, channels, hw[0] * sh, hw[1] * sw])],
                     [nh.from_array(np.asarray(v), k) for k, v in s.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    m.ir_version = 8
    path = tmp_path / "q.onnx"
    path.write_bytes(m.SerializeToString())
    return path, m


@pytest.mark.parametrize("scale,rounding", [((3, 3), "gap8"), ((4, 2), "gap8"), ((4, 2), "ort"), ((1, 4), "ort")])
def test_an_elu_before_the_resize_is_a_table_of_its_float32_values(tmp_path, scale, rounding):
    """DQ -> Elu -> Resize -> Q (ORT's float32 throughout): the Resize reads each code's ELU value
    from a table (int64 float32 values in the ort rounding: ORT's codes exactly; int32 of at most
    30 - ceil(log2(4 sh sw)) bits in the gap8 rounding: within an LSB)."""
    path, m = _elu_resize_qdq(tmp_path, scale)
    ig = lower_qdq(path, rounding=rounding)
    node = ig.nodes[-1]
    assert node.op == "upsample_bilinear" and "in_table" in node.params, [n.op for n in ig.nodes]
    k = 4 * scale[0] * scale[1]
    if rounding == "gap8":
        assert np.abs(node.params["in_table"]).max() <= 2 ** (30 - (k - 1).bit_length())
    for x in _frames(3, 5, 7, seed=2):
        got = run_oracle(ig, x)["y"]
        y = ig.tensors["y"]
        want = session(m).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
        codes = np.rint(want.astype(np.float64) / y.scale).astype(np.int64) + y.zero_point
        assert (np.array_equal(got, codes) if rounding == "ort" else np.abs(got - codes).max() <= 1)


# ---- refusals: one line naming the node, the op and what is supported, exit 2 -----------------------

def test_a_scale_that_is_not_a_power_of_two_is_refused_in_the_ort_rounding(tmp_path, cli_run):
    m, _ = _resize_model((3, 3))
    path = tmp_path / "m.onnx"
    path.write_bytes(m.SerializeToString())
    calib = tmp_path / "calib"
    calib.mkdir()
    cv2.imwrite(str(calib / "0.png"), _frames(1)[0])
    line = one_line(cli_run("quantize", path, "--calib", calib, "--no-adaround", "--rounding", "ort"), 2)
    assert "node 'up' (Resize): scale 3x3: in the ort rounding a bilinear Resize takes power-of-two scales; " \
           "quantize with --rounding gap8" in line, line
    assert not (tmp_path / "m.int8.onnx").exists()
    # the same model in the gap8 rounding, then budgeted in the ort rounding: refused there too
    res = cli_run("quantize", path, "--calib", calib, "--no-adaround")
    assert res.exit_code == 0, res.output
    line = one_line(cli_run("budget", tmp_path / "m.int8.onnx", "--rounding", "ort", "-o", tmp_path / "r"), 2)
    assert "node 'up' (Resize): scale 3x3: in the ort rounding" in line, line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("kind,words", [("half", "not by integer factors of H and W"),
                                        ("cubic", "mode 'cubic' is not supported"),
                                        ("corners", "coordinate_transformation_mode 'align_corners'")])
def test_unsupported_bilinear_resizes_are_refused_at_quantize(tmp_path, cli_run, kind, words):
    if kind == "half":
        m, _ = _resize_model((1.5, 1.5))
    else:
        m, _ = _resize_model((3, 3), mode="cubic" if kind == "cubic" else "linear",
                             ctm="align_corners" if kind == "corners" else "half_pixel")
    line = _quantize_refused(tmp_path, cli_run, m)
    assert "node 'up' (Resize)" in line and words in line, line


def _qdq_resize(tmp_path, scales, out_hw, mode="linear"):
    """A QDQ file written by hand: image -> Q -> DQ -> Resize -> Q -> DQ -> y."""
    s = {"s": np.float32(1 / 255), "z": np.uint8(0), "sc": np.array([1, 1, *scales], np.float32)}
    nodes = [h.make_node("QuantizeLinear", ["image", "s", "z"], ["iq"]),
             h.make_node("DequantizeLinear", ["iq", "s", "z"], ["idq"]),
             h.make_node("Resize", ["idq", "", "sc"], ["p"], name="up", mode=mode),
             h.make_node("QuantizeLinear", ["p", "s", "z"], ["pq"]),
             h.make_node("DequantizeLinear", ["pq", "s", "z"], ["y"])]
    g = h.make_graph(nodes, "q", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, 8, 10])],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 1, *out_hw])],
                     [nh.from_array(np.asarray(v), k) for k, v in s.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    path = tmp_path / "q.onnx"
    path.write_bytes(m.SerializeToString())
    return path


@pytest.mark.parametrize("scales,out_hw,mode,words", [((1.5, 1.5), (12, 15), "linear", "not by integer factors"),
                                                      ((3, 3), (24, 30), "cubic", "mode 'cubic' is not supported")])
def test_unsupported_bilinear_resizes_are_refused_at_budget(tmp_path, cli_run, scales, out_hw, mode, words):
    path = _qdq_resize(tmp_path, scales, out_hw, mode)
    line = one_line(cli_run("budget", path, "-o", tmp_path / "reports"), 2)
    assert "node 'up' (Resize)" in line and words in line, line
    assert not (tmp_path / "reports").exists()


def test_a_hand_written_resize_by_3_budgets_as_upsample_bilinear(tmp_path, cli_run):
    path = _qdq_resize(tmp_path, (3, 3), (24, 30))
    res = cli_run("budget", path, "-o", tmp_path / "reports", "--json")
    assert res.exit_code == 0, res.output
    layers = json.loads(res.stdout)["layers"]
    up = [r for r in layers if r["op"] == "upsample_bilinear"]
    # priced at the profile's elements per cycle of upsample_bilinear: 720 outputs
    eps = load_target("gap8").elems_per_cycle("upsample_bilinear")
    assert len(up) == 1 and abs(up[0]["cycles"]["compute"] - 720 / eps) <= 1, layers


# ---- the tiled program: output row bands with the input rows they read -----------------------------

@pytest.mark.parametrize("s", [1, 2, 3, 4, 5])
def test_a_band_of_input_rows_covers_the_taps_of_its_output_rows(s):
    """upsample_bilinear tiles by input rows r0 .. r1 (output rows s r0 .. s r1), its input box a
    3-row window of stride 1 and pad 1: rows r0 - 1 .. r1 inside the image hold every tap."""
    for hh in (1, 2, 5, 8):
        i1, i2, _, _ = K.bilinear_taps(hh, s)
        for r0 in range(hh):
            for r1 in range(r0 + 1, hh + 1):
                lo, n, _, _ = band(r0, r1, 1, 1, 3, hh)
                assert lo <= i1[s * r0:s * r1].min() and i2[s * r0:s * r1].max() < lo + n


@pytest.mark.slow
def test_tiles_of_few_rows_give_the_oracles_bits_and_move_the_planned_bytes(tmp_path):
    """The network at 32x40 emitted for a 24 KB L1 (12 KB usable): each Resize's output rows are cut into bands
    (sh output rows per input row, with the input rows they read), the host build (ASan/UBSan) gives the oracle's bits and
    moves the bytes the plan counts, layer by layer."""
    from ddnd_deploy.emit.check import compare_with_oracle
    from tests.test_program import DUMP_MAIN, SOURCES

    path = tmp_path / "net.onnx"
    path.write_bytes(bilinear_net(32, 40).SerializeToString())
    frames = random_frames(3, 32, 40)
    graph = lower_qdq(onnx.load_from_string(qdq_bytes(path, frames, NEAREST, use_cache=False)[0]))
    small = dataclasses.replace(load_target("gap8"), l1_size=24 * 1024)
    prog = build_program(graph, small)
    ups = [tl.tiles for tl in prog.layers if tl.tiles.op == "upsample_bilinear"]
    assert len(ups) == 2 and all(t.r_chunk < t.r_total and t.inputs[0].r_mode == "conv" for t in ups)
    out = tmp_path / "gap8"
    emit(graph, out, profile=small)
    entry = compare_with_oracle(out, graph, [frames[1], frames[2]], "asan")
    assert entry["bit_exact"], entry["mismatched_elements"]
    (out / "traffic_main.c").write_text(DUMP_MAIN)
    exe = build.build_host(out, tmp_path / "traffic", SOURCES)
    img = tmp_path / "img.raw"
    img.write_bytes(np.ascontiguousarray(frames[1], np.uint8).tobytes())
    res = build.run(exe, [img])
    assert res.returncode == 0, res.stderr
    measured = {int(a): (int(b), int(c), int(d)) for a, b, c, d in (ln.split() for ln in res.stdout.splitlines())}
    for tl in prog.layers:
        tr = tl.tiles.traffic()
        l3, l2_params = tl.param_frame_bytes("L3"), tl.param_frame_bytes("L2")
        assert measured[tl.tiles.index] == (l3, tr["l2_to_l1"] + l2_params + l3, tr["l1_to_l2"]), tl.tiles.name


@pytest.mark.slow
@pytest.mark.parametrize("scale,rounding,elu", [((3, 3), "gap8", True), ((4, 2), "gap8", True), ((4, 2), "ort", True),
                                               ((2, 4), "ort", True), ((2, 4), "ort", False), ((3, 2), "gap8", False)])
def test_the_emitted_resize_gives_the_oracles_bits(tmp_path, scale, rounding, elu):
    """upsample_bilinear of both roundings, from codes and from the ELU table, as the tiled
    program runs it (its own tile body: the _rows kernels, the table in L1), on the host under
    ASan/UBSan, for a 24 KB L1 (12 KB usable) that cuts the Resize's output rows into bands."""
    from ddnd_deploy.emit.check import compare_with_oracle

    path, _ = _elu_resize_qdq(tmp_path, scale, hw=(40, 48), channels=1, elu=elu)   # (the harness: one output plane)
    graph = lower_qdq(path, rounding=rounding)
    assert graph.nodes[-1].op == "upsample_bilinear" and ("in_table" in graph.nodes[-1].params) == elu
    small = dataclasses.replace(load_target("gap8"), l1_size=24 * 1024)
    tiles = next(tl.tiles for tl in build_program(graph, small).layers if tl.tiles.op == "upsample_bilinear")
    assert tiles.n_tiles > 1
    out = tmp_path / "gap8"
    emit(graph, out, profile=small)
    entry = compare_with_oracle(out, graph, list(_frames(2, 40, 48, seed=4)), "asan")
    assert entry["bit_exact"], entry["mismatched_elements"]


# ---- a tiny network through the chain (bench/bilinear.py) ---------------------------------------------

def _chain(tmp_path, cli_run, monkeypatch, gvsoc_frames=0) -> dict:
    summary = tiny_chain(tmp_path, cli_run, monkeypatch, bilinear_net(), random_frames(4, 16, 20), gvsoc_frames)
    assert [r["op"] for r in summary["_budget"]["layers"]].count("upsample_bilinear") == 2
    return summary


@pytest.mark.slow
@pytest.mark.rv32
def test_a_network_with_bilinear_resizes_by_3_and_by_1x2_through_the_chain(tmp_path, cli_run, monkeypatch):
    summary = _chain(tmp_path, cli_run, monkeypatch)
    assert summary["outputs"]["depth"]["shape"] == [1, 1, 24, 60]


@pytest.mark.slow
@pytest.mark.gvsoc
@pytest.mark.skipif(sdk_missing() is not None, reason=f"the GAP8 application needs GVSoC: {sdk_missing()}")
def test_a_network_with_bilinear_resizes_on_gvsoc(tmp_path, cli_run, monkeypatch):
    summary = _chain(tmp_path, cli_run, monkeypatch, gvsoc_frames=1)
    gv = summary["executors"]["c_gvsoc"]
    assert gv["cycles_per_frame"] > 0 and gv["macs_per_frame"] == summary["_budget"]["macs"]
    ups = [r for r in gv["layers"] if "up3" in r["name"] or "up12" in r["name"]]
    assert len(ups) == 2 and all(r["cycles"] > 0 and r["estimated_cycles"] for r in ups), gv["layers"]
    print(f"bilinear network 16x20 on GVSoC: {gv['cycles_per_frame']:,} cycles, budget estimate "
          f"{gv['estimated_cycles_per_frame']:,}; the Resizes (cycles, estimate): "
          f"{[(r['name'], r['cycles'], r['estimated_cycles']) for r in ups]}")
