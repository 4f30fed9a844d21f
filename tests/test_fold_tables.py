"""fold_tables: per-element 8-bit chains become one table, exactly; signed_inputs: uint8 inputs of
the fast kernels become int8 with the same outputs."""

from __future__ import annotations

import numpy as np
import pytest

from ddnd_deploy.intops.fixedpoint import quantize_multiplier
from ddnd_deploy.intops.layouts import int8_fast_kernel
from ddnd_deploy.quant.fold_tables import fold_tables, signed_inputs
from ddnd_deploy.intops.intgraph import IntGraph, IntNode, TensorInfo
from ddnd_deploy.intops.oracle import run_oracle


def _t(name, dtype, zp, c=1):
    return TensorInfo(name, (1, c, 16, 16), dtype, 0.05, zp)


def _graph(tail_consumers: int = 1):
    """image -lut-> a -pointwise(1->1)-> b -lut-> c (-pointwise 1->2-> d), b maybe also an output."""
    rng = np.random.default_rng(3)
    m, s = quantize_multiplier(0.37)
    nodes = [
        IntNode("q", "lut", ["image"], ["a"], {"in_min": 0},
                {"lut": rng.integers(-128, 128, 256).astype(np.int8)}),
        IntNode("norm", "pointwise", ["a"], ["b"], {},
                {"weight": np.array([[[[57]]]], np.int8), "bias": np.array([-900], np.int32),
                 "multiplier": np.array([m], np.int32), "shift": np.array([s], np.int32)}),
        IntNode("act", "lut", ["b"], ["c"], {"in_min": -128},
                {"lut": np.tanh(np.arange(-128, 128) / 40.0).round(2).__mul__(100).astype(np.int8)}),
        IntNode("mix", "pointwise", ["c"], ["d"], {},
                {"weight": np.array([[[[3]]], [[[-5]]]], np.int8), "bias": np.array([7, 9], np.int32),
                 "multiplier": np.array([m, m], np.int32), "shift": np.array([s, s], np.int32)}),
    ]
    tensors = {"image": TensorInfo("image", (1, 1, 16, 16), "uint8", 1 / 255, 0),
               "a": _t("a", "int8", -3), "b": _t("b", "int8", 5), "c": _t("c", "int8", 0),
               "d": _t("d", "int8", 1, 2)}
    outputs = ["d"] if tail_consumers == 1 else ["d", "b"]
    return IntGraph(nodes, tensors, ["image"], outputs, meta={})


def test_chain_becomes_one_exact_table():
    g = _graph()
    f = fold_tables(g)
    assert [n.op for n in f.nodes] == ["lut", "pointwise"]      # q, norm, act -> one table
    assert "a" not in f.tensors and "b" not in f.tensors
    image = np.arange(256, dtype=np.uint8).reshape(1, 1, 16, 16)
    want, got = run_oracle(g, image), run_oracle(f, image)
    assert np.array_equal(want["d"], got["d"]) and np.array_equal(want["c"], got["c"])


def test_a_table_whose_output_is_also_a_graph_output_is_kept():
    g = _graph(tail_consumers=2)
    f = fold_tables(g)
    assert "b" in f.tensors and [n.op for n in f.nodes] == ["lut", "lut", "pointwise"]
    image = np.arange(256, dtype=np.uint8).reshape(1, 1, 16, 16)
    want, got = run_oracle(g, image), run_oracle(f, image)
    assert all(np.array_equal(want[o], got[o]) for o in g.outputs)


def _conv_graph(producer: str):
    """image (uint8) -> [table u8 -> u8 when producer == 'lut'] -> 3x3 conv 1->4 -> y, and the
    uint8 tensor also read by a max pool when producer == 'shared'."""
    rng = np.random.default_rng(5)
    m, s = quantize_multiplier(0.011)
    conv_in = "u" if producer in ("lut", "shared") else "image"
    nodes = []
    tensors = {"image": TensorInfo("image", (1, 1, 16, 16), "uint8", 1 / 255, 0),
               "y": _t("y", "int8", -2, 4)}
    if conv_in == "u":
        nodes.append(IntNode("q", "lut", ["image"], ["u"], {"in_min": 0},
                             {"lut": rng.integers(0, 256, 256).astype(np.uint8)}))
        tensors["u"] = TensorInfo("u", (1, 1, 16, 16), "uint8", 0.02, 7)
    nodes.append(IntNode("conv", "conv2d", [conv_in], ["y"],
                         {"kernel_shape": (3, 3), "stride": (1, 1), "pads": (1, 1, 1, 1), "dilation": (1, 1),
                          "groups": 1},
                         {"weight": rng.integers(-127, 128, (4, 1, 3, 3)).astype(np.int8),
                          "bias": rng.integers(-500, 500, 4).astype(np.int32),
                          "multiplier": np.full(4, m, np.int32), "shift": np.full(4, s, np.int32)},
                         4 * 9 * 256))
    outputs = ["y"]
    if producer == "shared":
        nodes.append(IntNode("pool", "maxpool", ["u"], ["p"],
                             {"kernel_shape": (2, 2), "stride": (2, 2), "pads": (0, 0, 0, 0)}))
        tensors["p"] = TensorInfo("p", (1, 1, 8, 8), "uint8", 0.02, 7)
        outputs.append("p")
    return IntGraph(nodes, tensors, ["image"], outputs, meta={})


@pytest.mark.parametrize("producer", ["lut", "image", "shared"])
def test_uint8_inputs_of_convolutions_become_int8_with_the_same_outputs(producer):
    g = _conv_graph(producer)
    conv = next(n for n in g.nodes if n.op == "conv2d")
    assert not int8_fast_kernel(conv, g)                   # uint8 input: the generic kernel
    f = signed_inputs(g)
    conv_f = next(n for n in f.nodes if n.op == "conv2d")
    x = f.tensors[conv_f.inputs[0]]
    assert x.dtype == "int8" and int8_fast_kernel(conv_f, f)
    if producer == "lut":           # the table shifted in place: no node added
        assert [n.op for n in f.nodes] == ["lut", "conv2d"] and x.zero_point == 7 - 128
    else:                           # a q - 128 table in front of the convolution only
        assert len(f.nodes) == len(g.nodes) + 1 and x.name.endswith("_s8")
        assert f.tensors[g.nodes[-1].inputs[0]].dtype == "uint8"       # the other reader keeps uint8
    rng = np.random.default_rng(0)
    for _ in range(3):
        image = rng.integers(0, 256, (1, 1, 16, 16), dtype=np.uint8)
        want, got = run_oracle(g, image), run_oracle(f, image)
        assert all(np.array_equal(want[o], got[o]) for o in g.outputs)
