"""A tiny network with bilinear Resizes by integer factors other than 2, as float ONNX and its QDQ model.

    python3 -m bench.bilinear -o build/bilinear                          # 16x20 (the tests' size)
    python3 -m bench.gvsoc_layers --model build/bilinear/net.int8.onnx --layers

The network (seeded random weights, one grey input channel): a 3x3 conv of stride 2 to 8 channels,
ReLU, a bilinear Resize x3 (half_pixel, by scales), a 3x3 conv to 4 channels, ReLU, a bilinear
Resize by (1, 2) (by sizes), a 3x3 conv to one depth channel: H x W in, 3H/2 x 3W out. It is
quantized (AdaRound off) on random frames of its size; tests/test_upsample_bilinear.py takes it
through the whole chain.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import helper as h
from onnx import numpy_helper as nh

from bench.conv_transpose import random_frames, write_tiny_net


def bilinear_net(hh: int = 16, ww: int = 20) -> onnx.ModelProto:
    """The float model at hh x ww (both even)."""
    rng = np.random.default_rng(12)
    ho, wo = hh // 2 * 3, ww // 2 * 3
    inits = {"w1": rng.standard_normal((8, 1, 3, 3)) * 0.5, "b1": rng.standard_normal(8) * 0.1,
             "w2": rng.standard_normal((4, 8, 3, 3)) * 0.2, "b2": rng.standard_normal(4) * 0.1,
             "w3": rng.standard_normal((1, 4, 3, 3)) * 0.3, "b3": rng.standard_normal(1) * 0.1,
             "sc": np.array([1, 1, 3, 3], np.float32), "sz": np.array([1, 4, ho, 2 * wo], np.int64)}
    nodes = [h.make_node("Conv", ["image", "w1", "b1"], ["e"], name="enc", kernel_shape=[3, 3], strides=[2, 2],
                         pads=[1, 1, 1, 1]),
             h.make_node("Relu", ["e"], ["er"]),
             h.make_node("Resize", ["er", "", "sc"], ["u"], name="up3", mode="linear"),
             h.make_node("Conv", ["u", "w2", "b2"], ["d"], name="mid", kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
             h.make_node("Relu", ["d"], ["dr"]),
             h.make_node("Resize", ["dr", "", "", "sz"], ["v"], name="up12", mode="linear",
                         coordinate_transformation_mode="pytorch_half_pixel"),
             h.make_node("Conv", ["v", "w3", "b3"], ["depth"], name="head", kernel_shape=[3, 3], pads=[1, 1, 1, 1])]
    g = h.make_graph(nodes, "bilinear_net", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, hh, ww])],
                     [h.make_tensor_value_info("depth", onnx.TensorProto.FLOAT, [1, 1, ho, 2 * wo])],
                     [nh.from_array(np.asarray(v, np.float32 if np.asarray(v).dtype.kind == "f" else None), k)
                      for k, v in inits.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    m.ir_version = 8
    return m


def main(argv=None) -> int:
    return write_tiny_net(bilinear_net, __doc__.splitlines()[0], argv)


if __name__ == "__main__":
    raise SystemExit(main())
