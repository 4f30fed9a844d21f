"""A tiny encoder-decoder with ConvTranspose upsampling, as float ONNX and its QDQ model.

    python3 -m bench.conv_transpose -o build/deconv                      # 16x20 (the tests' size)
    python3 -m bench.conv_transpose --height 64 --width 80 -o build/deconv
    python3 -m bench.gvsoc_layers --model build/deconv/net.int8.onnx --layers

The network (seeded random weights, one grey input channel): a 3x3 conv of stride 2 to 8 channels,
ReLU, a ConvTranspose k4 s2 p1 to 4 channels, ReLU, a depthwise ConvTranspose k3 s2 p1
output_padding 1, a 3x3 conv to one depth channel: H x W in, 2H x 2W out. It is quantized (AdaRound
off) on random frames of its size; tests/test_conv_transpose.py takes it through the whole chain.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import onnx
from onnx import helper as h
from onnx import numpy_helper as nh


def encoder_decoder(hh: int = 16, ww: int = 20) -> onnx.ModelProto:
    """The float model at hh x ww (both even)."""
    rng = np.random.default_rng(11)
    inits = {"w1": rng.standard_normal((8, 1, 3, 3)) * 0.5, "b1": rng.standard_normal(8) * 0.1,
             "w2": rng.standard_normal((8, 4, 4, 4)) * 0.2, "b2": rng.standard_normal(4) * 0.1,
             "w3": rng.standard_normal((4, 1, 3, 3)) * 0.4, "b3": rng.standard_normal(4) * 0.1,
             "w4": rng.standard_normal((1, 4, 3, 3)) * 0.3, "b4": rng.standard_normal(1) * 0.1}
    nodes = [h.make_node("Conv", ["image", "w1", "b1"], ["e"], name="enc", kernel_shape=[3, 3], strides=[2, 2],
                         pads=[1, 1, 1, 1]),
             h.make_node("Relu", ["e"], ["er"]),
             h.make_node("ConvTranspose", ["er", "w2", "b2"], ["d"], name="up1", kernel_shape=[4, 4], strides=[2, 2],
                         pads=[1, 1, 1, 1]),
             h.make_node("Relu", ["d"], ["dr"]),
             h.make_node("ConvTranspose", ["dr", "w3", "b3"], ["u"], name="up2", kernel_shape=[3, 3], strides=[2, 2],
                         pads=[1, 1, 1, 1], output_padding=[1, 1], group=4),
             h.make_node("Conv", ["u", "w4", "b4"], ["depth"], name="head", kernel_shape=[3, 3], pads=[1, 1, 1, 1])]
    g = h.make_graph(nodes, "deconv_net", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, hh, ww])],
                     [h.make_tensor_value_info("depth", onnx.TensorProto.FLOAT, [1, 1, 2 * hh, 2 * ww])],
                     [nh.from_array(np.asarray(v, np.float32), k) for k, v in inits.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    m.ir_version = 8
    return m


def random_frames(n: int, hh: int, ww: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, hh, ww)).astype(np.uint8)


def write_tiny_net(build, description: str, argv=None) -> int:
    """The command line of a tiny bench network: ``build(height, width)`` (an onnx.ModelProto) as
    OUT/net.onnx and its QDQ file (nearest rounding, 4 random frames) as OUT/net.int8.onnx."""
    from ddnd_deploy.fileio import write_bytes
    from ddnd_deploy.quant.api import qdq_bytes
    from ddnd_deploy.quant.settings import NEAREST

    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--height", type=int, default=16)
    ap.add_argument("--width", type=int, default=20)
    ap.add_argument("-o", "--out", type=Path, required=True, help="folder for net.onnx and net.int8.onnx")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "net.onnx"
    write_bytes(path, build(args.height, args.width).SerializeToString())
    data, _ = qdq_bytes(path, random_frames(4, args.height, args.width), NEAREST, use_cache=False)
    write_bytes(args.out / "net.int8.onnx", data)
    print(f"wrote {path} and {args.out / 'net.int8.onnx'} ({args.height}x{args.width})")
    return 0


def main(argv=None) -> int:
    return write_tiny_net(encoder_decoder, __doc__.splitlines()[0], argv)


if __name__ == "__main__":
    raise SystemExit(main())
