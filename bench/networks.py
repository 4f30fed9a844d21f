"""Six drone and edge networks other than DDND, written in PyTorch with seeded random weights, that
tests/test_networks.py and bench/networks_table.py take through quantize, budget, emit and verify.

    python3 -m bench.networks                    # the architectures: name, input, opset, what they are
    python3 -m bench.networks --export NAME DIR  # one of them as DIR/NAME.onnx (seeded, BN folded by quantize)

- ``pulp_dronet_v2``: pulp-platform/pulp-dronet's v2 ``dronet`` (GAP flow model): a 5x5 stride-2
  conv with bias, a 2x2 max pool, three residual blocks (3x3 stride-2 conv, BN, ReLU6, 3x3 conv,
  BN, ReLU6, plus a ReLU6 of a 1x1 stride-2 bypass with bias), ReLU6, a linear layer (bias) to two
  values; steering and a sigmoid collision probability. 200x200, exported at ONNX opset 9, lowered
  with ONNX Runtime's rounding (``quantize --rounding ort``): with the gap8 rounding its steering
  output is 2 LSB from ONNX Runtime's on one of the four test frames (the standalone ReLU6 after the
  last residual add and the 6272-input linear layer add up the 1-LSB requantization differences).
- ``pulp_dronet_v3``: pulp-platform/pulp-dronet's v3 ``dronet``: as v2 but every conv bias-free
  with BN, ReLU6 after the first conv and after every bypass BN, no ReLU before the linear layer
  (no bias). 200x200, opset 17.
- ``mobilenet_v1_025``: MobileNetV1 at width 0.25 (8 .. 256 channels), 128x128, global average
  pool, 1000 classes.
- ``mobilenet_v2_035``: MobileNetV2 at width 0.35 (torchvision's channel rounding: 16, 8, 8, 16,
  24, 32, 56, 112, then 1280), inverted residuals of expansion 6 with ReLU6 and linear bottlenecks,
  residual adds, global average pool, 2 classes (a person-detection head). 96x96.
- ``resnet8``: the MLPerf Tiny ResNet-8 (16, 32, 64 channels, 1x1 shortcuts), 32x32, 10 classes.
- ``fastdepth``: a FastDepth-style encoder-decoder: a MobileNetV1 0.25 encoder (stride 32) and
  five NNConv5 decoder stages (5x5 depthwise, BN, ReLU, pointwise, BN, ReLU, a x2 upsample), the
  encoder's stride-2, -4 and -8 maps added to the decoder's (FastDepth's additive skips), a 1x1
  conv to one depth channel with ReLU. 128x128 in, 128x128 out. The upsample is nearest, as
  FastDepth's NNConv5.

Every network takes one grey channel (the AI-deck camera's). BatchNorm statistics are drawn away
from the identity (so folding them matters).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F


# ---- PULP-Dronet v2 and v3 ------------------------------------------------------------------------
class DronetV2Block(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, 2, 1)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1)
        self.bypass = nn.Conv2d(cin, cout, 1, 2, 0)
        self.bn1, self.bn2 = nn.BatchNorm2d(cout), nn.BatchNorm2d(cout)
        self.relu1, self.relu2, self.relu3 = nn.ReLU6(), nn.ReLU6(), nn.ReLU6()

    def forward(self, x):
        out = self.relu2(self.bn2(self.conv2(self.relu1(self.bn1(self.conv1(x))))))
        return out + self.relu3(self.bypass(x))


class PulpDronetV2(nn.Module):
    def __init__(self):
        super().__init__()
        self.layer1 = nn.Conv2d(1, 32, 5, 2, 2)
        self.pool = nn.MaxPool2d(2, 2)
        self.block1, self.block2, self.block3 = DronetV2Block(32, 32), DronetV2Block(32, 64), DronetV2Block(64, 128)
        self.dropout = nn.Dropout(0.5)
        self.relu = nn.ReLU6()
        self.fc = nn.Linear(128 * 7 * 7, 2)
        self.sig = nn.Sigmoid()

    def forward(self, x):
        x = self.block3(self.block2(self.block1(self.pool(self.layer1(x)))))
        x = self.fc(self.relu(self.dropout(x)).flatten(1))
        return x[:, 0], self.sig(x[:, 1])


class ResBlock(nn.Module):
    def __init__(self, cin, cout, stride=2):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.bypass = nn.Conv2d(cin, cout, 1, stride, 0, bias=False)
        self.bn_bypass = nn.BatchNorm2d(cout)
        self.relu1, self.relu2, self.relu3 = nn.ReLU6(), nn.ReLU6(), nn.ReLU6()

    def forward(self, x):
        out = self.relu2(self.bn2(self.conv2(self.relu1(self.bn1(self.conv1(x))))))
        return out + self.relu3(self.bn_bypass(self.bypass(x)))


class PulpDronetV3(nn.Module):
    def __init__(self, depth_mult=1.0):
        super().__init__()
        c = int(32 * depth_mult)
        self.first_conv = nn.Conv2d(1, c, 5, 2, 2, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.relu1 = nn.ReLU6()
        self.pool = nn.MaxPool2d(2, 2)
        self.block1, self.block2, self.block3 = ResBlock(c, c), ResBlock(c, 2 * c), ResBlock(2 * c, 4 * c)
        self.dropout = nn.Dropout(0.5)
        self.fc = nn.Linear(4 * c * 7 * 7, 2, bias=False)
        self.sig = nn.Sigmoid()

    def forward(self, x):
        out = self.pool(self.relu1(self.bn1(self.first_conv(x))))
        out = self.block3(self.block2(self.block1(out)))
        out = self.fc(self.dropout(out).flatten(1))
        return out[:, 0], self.sig(out[:, 1])


# ---- MobileNets ---------------------------------------------------------------------------------
def _dw_sep(cin, cout, stride, k=3):
    return nn.Sequential(nn.Conv2d(cin, cin, k, stride, k // 2, groups=cin, bias=False), nn.BatchNorm2d(cin), nn.ReLU(),
                         nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU())


V1_PLAN = [(32, 64, 1), (64, 128, 2), (128, 128, 1), (128, 256, 2), (256, 256, 1), (256, 512, 2),
           *[(512, 512, 1)] * 5, (512, 1024, 2), (1024, 1024, 1)]


class MobileNetV1(nn.Module):
    """MobileNetV1 at width multiplier ``alpha`` (0.25: 8 .. 256 channels), global average pool and
    a linear classifier."""

    def __init__(self, alpha=0.25, classes=1000):
        super().__init__()
        c = lambda n: int(n * alpha)   # noqa: E731
        layers = [nn.Conv2d(1, c(32), 3, 2, 1, bias=False), nn.BatchNorm2d(c(32)), nn.ReLU()]
        layers += [_dw_sep(c(a), c(b), s) for a, b, s in V1_PLAN]
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(c(1024), classes)

    def forward(self, x):
        return self.fc(self.pool(self.features(x)).flatten(1))


def _divisible(v, d=8):
    """torchvision's channel rounding of MobileNetV2."""
    new = max(d, int(v + d / 2) // d * d)
    return new + d if new < 0.9 * v else new


class InvertedResidual(nn.Module):
    def __init__(self, cin, cout, stride, expand):
        super().__init__()
        hid = cin * expand
        layers = [] if expand == 1 else [nn.Conv2d(cin, hid, 1, bias=False), nn.BatchNorm2d(hid), nn.ReLU6()]
        layers += [nn.Conv2d(hid, hid, 3, stride, 1, groups=hid, bias=False), nn.BatchNorm2d(hid), nn.ReLU6(),
                   nn.Conv2d(hid, cout, 1, bias=False), nn.BatchNorm2d(cout)]
        self.body = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x):
        return x + self.body(x) if self.residual else self.body(x)


V2_PLAN = [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)]


class MobileNetV2(nn.Module):
    def __init__(self, alpha=0.35, classes=2, last=1280):
        super().__init__()
        cin = _divisible(32 * alpha)
        layers = [nn.Conv2d(1, cin, 3, 2, 1, bias=False), nn.BatchNorm2d(cin), nn.ReLU6()]
        for t, c, n, s in V2_PLAN:
            cout = _divisible(c * alpha)
            for i in range(n):
                layers.append(InvertedResidual(cin, cout, s if i == 0 else 1, t))
                cin = cout
        layers += [nn.Conv2d(cin, last, 1, bias=False), nn.BatchNorm2d(last), nn.ReLU6()]
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(last, classes)

    def forward(self, x):
        return self.fc(self.pool(self.features(x)).flatten(1))


# ---- ResNet-8 -----------------------------------------------------------------------------------
class ResNet8(nn.Module):
    """The MLPerf Tiny ResNet-8: a 3x3 conv of 16, three residual stages (16, 32, 64 channels; the
    second and third stride 2 with a 1x1 shortcut), global average pool, a linear layer."""

    def __init__(self, classes=10):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(1, 16, 3, 1, 1, bias=False), nn.BatchNorm2d(16), nn.ReLU())
        self.stages = nn.ModuleList()
        for cin, cout, s in ((16, 16, 1), (16, 32, 2), (32, 64, 2)):
            body = nn.Sequential(nn.Conv2d(cin, cout, 3, s, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(),
                                 nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout))
            short = nn.Identity() if s == 1 and cin == cout else nn.Conv2d(cin, cout, 1, s, 0)
            self.stages.append(nn.ModuleList([body, short]))
        self.relu = nn.ReLU()
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(64, classes)

    def forward(self, x):
        x = self.stem(x)
        for body, short in self.stages:
            x = self.relu(body(x) + short(x))
        return self.fc(self.pool(x).flatten(1))


# ---- FastDepth-style encoder-decoder ------------------------------------------------------------
class FastDepth(nn.Module):
    """A MobileNetV1 encoder at width ``alpha`` and FastDepth's NNConv5 decoder with additive skips."""

    def __init__(self, alpha=0.25):
        super().__init__()
        c = lambda n: int(n * alpha)   # noqa: E731
        self.stem = nn.Sequential(nn.Conv2d(1, c(32), 3, 2, 1, bias=False), nn.BatchNorm2d(c(32)), nn.ReLU())
        self.enc = nn.ModuleList([_dw_sep(c(a), c(b), s) for a, b, s in V1_PLAN])
        dec = [c(1024), c(512), c(256), c(128), c(64), c(32)]
        self.dec = nn.ModuleList([_dw_sep(a, b, 1, k=5) for a, b in zip(dec, dec[1:])])
        self.head = nn.Sequential(nn.Conv2d(dec[-1], 1, 1), nn.ReLU())

    def forward(self, x):
        x = self.stem(x)
        skips = []
        for i, layer in enumerate(self.enc):
            x = layer(x)
            if i in (0, 2, 4):          # stride 2 (c(64)), 4 (c(128)), 8 (c(256)): FastDepth's skips
                skips.append(x)
        for i, layer in enumerate(self.dec):
            x = F.interpolate(layer(x), scale_factor=2, mode="nearest")
            if i in (1, 2, 3):          # c(256) at stride 8, c(128) at stride 4, c(64) at stride 2
                x = x + skips[3 - i]
        return self.head(x)


@dataclass(frozen=True)
class Arch:
    name: str
    title: str
    make: type
    kwargs: tuple
    shape: tuple[int, int, int, int]
    outputs: tuple[str, ...]
    opset: int
    ops: frozenset            # integer ops its budget must hold (what the network exercises)
    seed: int
    rounding: str = "gap8"    # quantize --rounding

    def model(self) -> nn.Module:
        torch.manual_seed(self.seed)
        return self.make(**dict(self.kwargs))


ARCHS: tuple[Arch, ...] = (
    Arch("pulp_dronet_v2", "PULP-Dronet v2", PulpDronetV2, (), (1, 1, 200, 200), ("steering", "collision"), 9,
         frozenset({"conv2d", "maxpool", "add", "matmul", "gather", "reshape", "lut"}), 3, "ort"),
    Arch("pulp_dronet_v3", "PULP-Dronet v3", PulpDronetV3, (), (1, 1, 200, 200), ("steering", "collision"), 17,
         frozenset({"conv2d", "maxpool", "add", "matmul", "gather", "reshape", "lut"}), 0),
    Arch("mobilenet_v1_025", "MobileNetV1 0.25", MobileNetV1, (("alpha", 0.25), ("classes", 1000)), (1, 1, 128, 128),
         ("logits",), 17, frozenset({"conv2d", "dwconv2d", "pointwise", "avgpool", "reshape"}), 1),
    Arch("mobilenet_v2_035", "MobileNetV2 0.35", MobileNetV2, (("alpha", 0.35), ("classes", 2)), (1, 1, 96, 96),
         ("logits",), 17, frozenset({"conv2d", "dwconv2d", "pointwise", "add", "avgpool", "reshape"}), 4),
    Arch("resnet8", "ResNet-8", ResNet8, (("classes", 10),), (1, 1, 32, 32), ("logits",), 17,
         frozenset({"conv2d", "add", "avgpool", "pointwise"}), 2),
    Arch("fastdepth", "FastDepth-style enc-dec", FastDepth, (("alpha", 0.25),), (1, 1, 128, 128), ("depth",), 17,
         frozenset({"conv2d", "dwconv2d", "pointwise", "add", "upsample_nearest"}), 5),
)
BY_NAME = {a.name: a for a in ARCHS}


def export(arch: Arch, path: str | Path) -> Path:
    """``arch`` with its seeded weights (BN statistics away from the identity) as a float ONNX file
    at its input size and opset."""
    model = arch.model()
    torch.manual_seed(arch.seed)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
            m.weight.data.uniform_(0.5, 1.5)
    model.eval()
    path = Path(path)
    with torch.no_grad():
        torch.onnx.export(model, torch.rand(*arch.shape), str(path), opset_version=arch.opset, dynamo=False,
                          input_names=["image"], output_names=list(arch.outputs))
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m bench.networks", description=__doc__.splitlines()[0])
    ap.add_argument("--export", nargs=2, metavar=("NAME", "DIR"), help="write DIR/NAME.onnx")
    args = ap.parse_args(argv)
    if args.export:
        name, folder = args.export
        if name not in BY_NAME:
            ap.error(f"unknown network {name!r}; one of {', '.join(BY_NAME)}")
        print(export(BY_NAME[name], Path(folder) / f"{name}.onnx"))
        return 0
    for a in ARCHS:
        print(f"{a.name:18s} {a.title:26s} {a.shape[2]}x{a.shape[3]} opset {a.opset:2d} outputs {', '.join(a.outputs)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
