"""``ddnd-deploy quantize``: the verb end to end, its summary, and bad inputs leaving no file."""

import json

import cv2
import numpy as np
import onnx
import pytest
from onnx import helper as h
from onnx import numpy_helper as nh

from tests.test_qdq import frames, tiny_depth_model


@pytest.fixture
def setup(tmp_path, monkeypatch):
    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(tmp_path / "cache"))
    model = tmp_path / "tiny.onnx"
    model.write_bytes(tiny_depth_model().SerializeToString())
    calib = tmp_path / "calib"
    calib.mkdir()
    for i, f in enumerate(frames(3, 32, 40)):
        cv2.imwrite(str(calib / f"f{i}.png"), f)
    return tmp_path, model, calib


@pytest.mark.slow
def test_quantize_writes_a_qdq_model_and_summary(setup, cli_run):
    tmp, model, calib = setup
    res = cli_run("quantize", model, "--calib", calib, "--method", "minmax", "--int16", "disp_0", "--int8-head", "--json")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    out = tmp / "tiny.int8.onnx"
    assert summary["output"] == str(out) and out.is_file()
    # disp_0 and the GELU's input (c0, made by a conv: its table's window, --act-window) are int16
    assert summary["frames"] == 3 and summary["activation_dtypes"] == {"int16": 2, "int8": 9, "uint8": 1}
    assert summary["act_window"] == 1024 and summary["act_window_tensors"] == ["c0"]
    assert summary["qdq_ops"]["QuantizeLinear"] == summary["tensors_quantized"] == 12
    q = onnx.load(out)
    meta = {p.key: p.value for p in q.metadata_props}
    assert meta["ddnd.quant.scheme"] == "sq8" and meta["ddnd.quant.int16"] == "disp_0"
    again = cli_run("quantize", model, "--calib", calib, "--method", "minmax", "--int16", "disp_0", "--int8-head",
                    "-o", tmp / "b.onnx")
    assert again.exit_code == 0 and "calibration cache" in again.stdout and "QuantizeLinear 12" in again.stdout
    # the default also keeps the input of disp_0's Sigmoid in int16
    default = cli_run("quantize", model, "--calib", calib, "--method", "minmax", "-o", tmp / "c.onnx", "--json")
    assert default.exit_code == 0, default.output
    summary = json.loads(default.stdout)
    assert summary["activation_dtypes"] == {"int16": 2, "int8": 9, "uint8": 1}
    head = {p.key: p.value for p in onnx.load(tmp / "c.onnx").metadata_props}["ddnd.quant.int16"]
    sigmoid = next(n for n in onnx.load(model).graph.node if n.op_type == "Sigmoid" and n.output[0] == "disp_0")
    assert head == sigmoid.input[0]
    assert (tmp / "b.onnx").read_bytes() == out.read_bytes()  # deterministic
    default = cli_run("quantize", model, "--calib", calib, "-o", tmp / "c.onnx")
    assert default.exit_code == 0 and "calibration: mixed 99.99, scales snapped to 1/n" in default.stdout
    meta = {p.key: p.value for p in onnx.load(tmp / "c.onnx").metadata_props}
    assert meta["ddnd.quant.method"] == "mixed" and meta["ddnd.quant.snap"] == "true"


def _assert_clean_failure(res, tmp, pattern):
    assert res.exit_code != 0
    lines = [l for l in res.stderr.splitlines() if l.startswith("error:")]
    assert len(lines) == 1 and pattern in lines[0], res.stderr
    assert not list(tmp.glob("*.int8.onnx")) and not list(tmp.glob(".*.tmp"))


def test_bad_inputs_fail_with_one_line_and_no_file(setup, cli_run):
    tmp, model, calib = setup
    empty = tmp / "empty"
    empty.mkdir()
    _assert_clean_failure(cli_run("quantize", model, "--calib", empty), tmp, "no frames")
    corrupt = tmp / "corrupt.onnx"
    corrupt.write_bytes(b"\x12\x34not onnx" * 5)
    _assert_clean_failure(cli_run("quantize", corrupt, "--calib", calib), tmp, "not a readable ONNX file")
    m = tiny_depth_model()
    m.graph.node.append(h.make_node("Cos", ["disp_0"], ["t"], name="extra_cos"))
    m.graph.output[0].name = "t"
    unsupported = tmp / "cos.onnx"
    unsupported.write_bytes(m.SerializeToString())
    _assert_clean_failure(cli_run("quantize", unsupported, "--calib", calib), tmp, "'extra_cos': op Cos is left over outside a supported pattern")
    m = tiny_depth_model()
    w = next(i for i in m.graph.initializer if i.name == "w1")
    arr = nh.to_array(w).copy()
    arr[0, 0, 0, 0] = np.nan
    w.CopyFrom(nh.from_array(arr, "w1"))
    nan = tmp / "nan.onnx"
    nan.write_bytes(m.SerializeToString())
    _assert_clean_failure(cli_run("quantize", nan, "--calib", calib), tmp, "weight 'w1' has 1 NaN/Inf")
    rgb = tmp / "rgb.onnx"
    rgb.write_bytes(tiny_depth_model(in_chans=3).SerializeToString())
    _assert_clean_failure(cli_run("quantize", rgb, "--calib", calib), tmp, "f0.png: frame has 1 channel(s) but the model needs 3")
    bad_frame = tmp / "badframes"
    bad_frame.mkdir()
    (bad_frame / "x.png").write_bytes(b"garbage")
    _assert_clean_failure(cli_run("quantize", model, "--calib", bad_frame), tmp, "x.png: unreadable image")


@pytest.mark.slow
def test_default_student_on_real_frames(tmp_path, oakd_dir, cli_run, monkeypatch):
    """The lead's exported ddnd preset quantizes on two real frames and ORT runs the result."""
    from ddnd_deploy.export import onnx_export as export
    from ddnd_deploy.nn.depthnet import build_model
    from ddnd_deploy.nn.presets import get_preset

    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(tmp_path / "cache"))
    cfg = get_preset("ddnd", height=128, width=160)
    model = tmp_path / "ddnd.onnx"
    model.write_bytes(export.onnx_bytes(build_model(cfg), cfg))
    listing = tmp_path / "calib.txt"
    listing.write_text("\n".join(str(p) for p in sorted(oakd_dir.glob("*_left.png"))[:2]))
    # the default flow, AdaRound included (a few steps a layer: the numbers are not the subject here)
    res = cli_run("quantize", model, "--calib", listing, "--adaround-iters", "5", "--json")
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["weight_rounding"] and s["act_window_tensors"] and not s["weight_rounding_cached"]
    assert s["frames"] == 2 and s["method"] == "mixed" and s["snap"] and s["float_ops"]["Gelu"] >= 1
    assert s["float_ops"]["L2Norm"] == 2 and "Erf" not in s["qdq_ops"]


def test_a_nearest_resize_is_refused_by_quantize_as_the_lowering_would(setup, cli_run):
    """What quantize accepts is what the integer lowering runs: a nearest-mode Resize of half-pixel
    coordinates (the lowering runs nearest of asymmetric coordinates only) fails at load with one
    line naming the node, the op and the coordinates."""
    tmp, _, calib = setup
    rng = np.random.default_rng(0)
    inits = [nh.from_array(rng.standard_normal((4, 1, 3, 3)).astype(np.float32), "w0"),
             nh.from_array(rng.standard_normal((1, 4, 3, 3)).astype(np.float32), "w1"),
             nh.from_array(np.array([1, 1, 2, 2], np.float32), "scales")]
    nodes = [h.make_node("Conv", ["image", "w0"], ["c0"], pads=[1, 1, 1, 1], name="conv0"),
             h.make_node("Resize", ["c0", "", "scales"], ["up"], mode="nearest", name="up_nearest"),
             h.make_node("Conv", ["up", "w1"], ["c1"], pads=[1, 1, 1, 1], name="conv1"),
             h.make_node("Sigmoid", ["c1"], ["disp_0"], name="head")]
    g = h.make_graph(nodes, "nearest", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, 16, 20])],
                     [h.make_tensor_value_info("disp_0", onnx.TensorProto.FLOAT, None)], inits)
    path = tmp / "nearest.onnx"
    onnx.save(h.make_model(g, opset_imports=[h.make_opsetid("", 17)]), path)
    res = cli_run("quantize", path, "--calib", calib)
    _assert_clean_failure(res, tmp, "node 'up_nearest' (Resize): nearest with coordinate_transformation_mode "
                                    "'half_pixel'")
    assert "bilinear (mode linear" in res.stderr and "asymmetric" in res.stderr and res.exit_code == 2
    assert not (tmp / "nearest.int8.onnx").exists()
