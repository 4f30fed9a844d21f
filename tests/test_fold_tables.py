"""fold_tables: per-element 8-bit chains become one table, exactly."""

from __future__ import annotations

import numpy as np

from ddnd_deploy.intops.fixedpoint import quantize_multiplier
from ddnd_deploy.quant.fold_tables import fold_tables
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
