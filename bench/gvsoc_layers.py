"""GVSoC cycles per frame and per layer class of the emitted GAP8 application.

    python bench/gvsoc_layers.py                      # seeded random DDND student, 64x80
    python bench/gvsoc_layers.py --model models/ddnd.int8.onnx [--layers]

Emits the application for the model (or a seeded random student at --height x --width), runs
one frame on GVSoC (cycle-approximate; ../shared/gvsoc must be set up), checks it bit for bit
against the oracle and prints, per kernel class, the cycles, the share of the frame, MACs and
MAC/cycle beside PULP-NN's published 15.5 MAC/cycle for 8-core int8 convolutions, then the
frame's cycles and FPS at the profile's cluster frequency against the DDND paper's 1.24 FPS
(GreenWaves' flow, 128x160). All figures are GVSoC's, from this run.
"""

from __future__ import annotations

import argparse
import collections
import tempfile
from pathlib import Path

import numpy as np

from ddnd_deploy.budget.layers import layers_from_intgraph
from ddnd_deploy.emit.writer import emit
from ddnd_deploy.quant.lower import lower_qdq
from ddnd_deploy.targets.profile import load_target
from ddnd_deploy.verify.gvsoc import compare_gvsoc_with_oracle

PULPNN_MAC_PER_CYCLE = 15.5   # PULP-NN int8 3x3 convolution on 8 RI5CY cores (published)
PAPER_FPS = 1.24              # DDND on the GAP8 at 128x160 (paper)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=80)
    ap.add_argument("--model", type=Path, default=None, help="a QDQ model instead of a random student")
    ap.add_argument("--target", default="gap8")
    ap.add_argument("--layers", action="store_true", help="also print every layer")
    args = ap.parse_args()
    profile = load_target(args.target)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.model is None:
            from gvsoc_calibrate import random_student
            model = random_student(tmp, args.height, args.width)
        else:
            model = args.model
        graph = lower_qdq(model)
        _, _, h, w = graph.tensors[graph.inputs[0]].shape
        emit(graph, tmp / "gap8", profile=profile)
        frame = np.random.default_rng(0).integers(0, 256, (h, w), dtype=np.uint8)
        entry = compare_gvsoc_with_oracle(tmp / "gap8", graph, [frame], tmp / "gvsoc")
    info = {row.name: row for row in layers_from_intgraph(graph).layers}
    total = entry["cycles_per_frame"]
    by_class = collections.defaultdict(lambda: [0, 0, 0])
    for r in entry["layers"]:
        row = info[r["name"]]
        c = by_class[row.op]
        c[0] += r["cycles"]
        c[1] += row.macs
        c[2] += 1
        if args.layers:
            print(f"  {r['name'][-60:]:60s} {row.op:12s} {r['cycles']:12,d} "
                  f"{row.macs / max(r['cycles'], 1):6.2f} MAC/c")
    name = args.model.name if args.model else f"random ddnd student {h}x{w}"
    print(f"{name}: bit-exact with the oracle on GVSoC: {entry['bit_exact']}")
    print(f"{'class':12s} {'layers':>6s} {'cycles':>13s} {'share':>6s} {'MACs':>12s} {'MAC/cycle':>9s} {'/PULP-NN':>8s}")
    for op, (cyc, macs, n) in sorted(by_class.items(), key=lambda kv: -kv[1][0]):
        mpc = macs / cyc if cyc else 0.0
        ref = f"{mpc / PULPNN_MAC_PER_CYCLE:8.3f}" if macs else ""
        print(f"{op:12s} {n:6d} {cyc:13,d} {cyc / total:6.1%} {macs:12,d} {mpc:9.3f} {ref}")
    hz = entry["cluster_hz"]
    fps = hz / total
    print(f"frame: {total:,} GVSoC cycles = {fps:.3f} FPS at {hz / 1e6:.0f} MHz "
          f"({fps / PAPER_FPS:.2f}x the paper's {PAPER_FPS} FPS; the paper's is at 128x160)")


if __name__ == "__main__":
    main()
