"""Budget: tiles, cycles and placement on hand-built graphs; the CLI's JSON, reports and exit 3."""

import json
import math

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from ddnd_deploy.budget.budget import compute_budget
from ddnd_deploy.budget.from_onnx import layers_from_onnx
from ddnd_deploy.budget.layers import ConvGeometry, Layer, LayerGraph, Tensor
from ddnd_deploy.budget.latency import compute_cycles, layer_cycles
from ddnd_deploy.budget.tiling import tile_layer
from ddnd_deploy.errors import DoesNotFit
from ddnd_deploy.targets import load_target
from ddnd_deploy.targets.profile import TARGETS_DIR


def conv_graph(cin, cout, h, w, k=3):
    tensors = {"x": Tensor("x", (1, cin, h, w)), "y": Tensor("y", (1, cout, h, w))}
    geo = ConvGeometry(cin, cout, k, k, (1, 1), (1, 1), 1, h, w, h, w)
    wn = cout * cin * k * k
    layer = Layer("conv", "conv2d", "conv" if k > 1 else "pointwise", ("x",), ("y",), wn * h * w,
                  {"weight": wn, "bias": 4 * cout, "multiplier": 4 * cout, "shift": 4 * cout}, 4 * (wn + cout), conv=geo)
    return LayerGraph([layer], tensors, ["x"], ["y"])


def test_single_tile_conv_pinned():
    g, prof = conv_graph(8, 16, 32, 32), load_target("gap8")
    layer = g.layers[0]
    comp = compute_cycles(layer, g, prof)
    assert comp == math.ceil(16 * 8 * 9 * 32 * 32 / prof.macs_per_cycle("conv"))
    t = tile_layer(layer, g, prof, comp)
    assert t.dims == {"c": 16, "h": 32, "w": 32} and t.n_tiles == 1
    assert (t.in_bytes, t.out_bytes, t.weight_bytes, t.im2col_bytes) == (8 * 34 * 34, 16 * 32 * 32, 1344, 8 * 2 * 72)
    assert t.l1_bytes == 9248 + 16384 + 1344 + 1152 and t.l2_l1_bytes == 1344 + 9248 + 16384
    cyc = layer_cycles(layer, g, t, 0, 0, prof)
    assert (cyc.dma, cyc.overhead, cyc.total, cyc.bound) == (3372, 1900, comp + 1900, "compute")


def test_tiled_conv_fits_l1_and_double_buffers():
    g, prof = conv_graph(32, 32, 64, 80), load_target("gap8")
    t = tile_layer(g.layers[0], g, prof, compute_cycles(g.layers[0], g, prof))
    assert t.n_tiles > 1 and t.l1_bytes <= prof.l1_usable
    n_c = -(-32 // t.dims["c"])
    assert t.l1_bytes == 2 * (t.in_bytes + t.out_bytes) + (2 if n_c > 1 else 1) * t.weight_bytes + t.im2col_bytes
    assert t.l2_l1_bytes >= 32 * 64 * 80 * 2 + 9600     # input and output at least once, weights once


def test_layer_too_big_for_l1_raises(tmp_path):
    text = (TARGETS_DIR / "gap8.toml").read_text().replace("size = 65_536", "size = 14_000")
    (tmp_path / "tiny.toml").write_text(text)
    g = conv_graph(80, 80, 8, 10)
    with pytest.raises(DoesNotFit, match=r"L1: layer 'conv'.*bytes over"):
        compute_budget(g, load_target(tmp_path / "tiny.toml"))


def tiny_onnx(path, h=32, w=32, c=16):
    rng = np.random.default_rng(0)
    w1 = numpy_helper.from_array(rng.normal(size=(c, 1, 3, 3)).astype(np.float32), "w1")
    b1 = numpy_helper.from_array(np.zeros(c, np.float32), "b1")
    w2 = numpy_helper.from_array(rng.normal(size=(c, c, 1, 1)).astype(np.float32), "w2")
    half = numpy_helper.from_array(np.array(0.5, np.float32), "half")
    nodes = [helper.make_node("Conv", ["image", "w1", "b1"], ["a"], pads=[1, 1, 1, 1], name="conv1"),
             helper.make_node("Sigmoid", ["a"], ["s"], name="sig"),
             helper.make_node("Mul", ["s", "half"], ["m"], name="scale"),
             helper.make_node("Conv", ["m", "w2"], ["out"], name="conv2"),
             helper.make_node("Add", ["out", "a"], ["y"], name="res")]
    graph = helper.make_graph(nodes, "tiny", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, h, w])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, c, h, w])], [w1, b1, w2, half])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return path


def test_layers_from_onnx_fuses_unary_chains(tmp_path):
    g = layers_from_onnx(tiny_onnx(tmp_path / "t.onnx"))
    assert [l.op for l in g.layers] == ["conv2d", "lut", "conv2d", "add"]
    assert g.layers[1].inputs == ("a",) and g.layers[1].outputs == ("m",)
    assert g.macs == 16 * 9 * 32 * 32 + 16 * 16 * 32 * 32
    assert g.layers[0].param_bytes == {"bias": 64, "multiplier": 64, "shift": 64, "weight": 144}
    assert g.layers[0].float32_bytes == 4 * (144 + 16)


def test_cli_json_reports_and_determinism(tmp_path, cli_run):
    model = tiny_onnx(tmp_path / "t.onnx")
    r = cli_run("budget", model, "--target", "gap8", "--json", "-o", tmp_path / "rep")
    assert r.exit_code == 0, r.output
    b = json.loads(r.stdout)
    for key in ("target", "input", "fits", "param_bytes", "peak_activation_bytes", "l2_used_bytes", "l3_bytes",
                "latency", "layers"):
        assert key in b
    assert b["input"] == [32, 32] and b["fits"] is True and b["l3_bytes"] == 0
    assert set(b["param_bytes"]) >= {"float32", "int8"} and set(b["latency"]) >= {"cycles", "ms", "fps", "roofline_fps"}
    assert b["latency"]["cycles"] == sum(l["cycles"]["total"] for l in b["layers"])
    assert b["latency"]["fps"] < b["latency"]["roofline_fps"]
    first = (tmp_path / "rep" / "budget-gap8-32x32.json").read_bytes()
    assert cli_run("budget", model, "-o", tmp_path / "rep").exit_code == 0
    assert (tmp_path / "rep" / "budget-gap8-32x32.json").read_bytes() == first
    assert "| layer | op |" in (tmp_path / "rep" / "budget-gap8-32x32.md").read_text()


def test_spills_to_l3_then_exits_3_when_l3_is_full(tmp_path, cli_run):
    model = tiny_onnx(tmp_path / "t.onnx", 64, 64, 32)
    base = (TARGETS_DIR / "gap8.toml").read_text()
    small_l2 = base.replace("size = 524_288", "size = 300_000")
    (tmp_path / "l2.toml").write_text(small_l2)
    r = cli_run("budget", model, "--target", tmp_path / "l2.toml", "--json", "-o", tmp_path / "rep")
    assert r.exit_code == 0, r.output
    b = json.loads(r.stdout)
    assert b["l3"]["activation_tensors"] and b["l2_used_bytes"] <= 300_000
    assert any(l["placement"]["activations"] == "L3" and l["l3_bytes"] > 0 for l in b["layers"])
    (tmp_path / "full.toml").write_text(small_l2.replace("size = 8_388_608", "size = 100_000"))
    r = cli_run("budget", model, "--target", tmp_path / "full.toml", "-o", tmp_path / "rep")
    assert r.exit_code == 3
    assert "error: L3:" in r.stderr and "bytes over" in r.stderr and "layer" in r.stderr


def test_recalibration_scales_the_measured_class(tmp_path, cli_run):
    model = tiny_onnx(tmp_path / "t.onnx")
    b = json.loads(cli_run("budget", model, "--json", "-o", tmp_path / "rep").stdout)
    conv = next(l for l in b["layers"] if l["kind"] == "conv" and l["cycles"]["bound"] == "compute")
    measured = tmp_path / "measured.json"
    c = conv["cycles"]       # the tiled program's layer: compute, overheads and its L3 reads
    measured.write_text(json.dumps({conv["name"]: 2 * c["compute"] + c["overhead"] + c.get("l3", 0)}))
    r = cli_run("budget", model, "--measured", measured, "--json", "-o", tmp_path / "rep")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["calibration"]["factors"] == {"conv": 0.5}
    recal = load_target(tmp_path / "rep" / "gap8-recalibrated.toml")
    base = load_target("gap8")
    assert recal.mac_per_cycle["conv"] == pytest.approx(round(base.mac_per_cycle["conv"] * 0.5, 3))
    assert recal.mac_per_cycle["matmul"] == base.mac_per_cycle["matmul"]


def test_l2_too_small_even_streaming_exits_3(tmp_path, cli_run):
    model = tiny_onnx(tmp_path / "t.onnx", 64, 64, 32)
    text = (TARGETS_DIR / "gap8.toml").read_text().replace("size = 524_288", "size = 190_000")
    (tmp_path / "l2.toml").write_text(text)
    r = cli_run("budget", model, "--target", tmp_path / "l2.toml", "-o", tmp_path / "rep")
    assert r.exit_code == 3
    assert "error: L2:" in r.stderr and "at layer '" in r.stderr and "bytes over" in r.stderr
