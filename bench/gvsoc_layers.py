"""GVSoC cycles per layer class (op) of one frame of the emitted GAP8 application.

    python bench/gvsoc_layers.py [--height 32 --width 48] [--checkpoint models/ddnd.pt] [--json]

Takes the checkpoint (default: the shipped student) or, with --random, the seeded random
student the tests build, at HxW; exports, quantizes on the calibration frames, emits for the
gap8 profile, runs one frame on GVSoC and prints the cycles of every op class (sum over its
layers, with the layer count), the frame total and whether the outputs equal the oracle's.
GVSoC is cycle-approximate: compare variants measured the same way, not silicon.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def qdq_model(tmp: Path, checkpoint: Path | None, h: int, w: int) -> Path:
    import torch

    from ddnd_deploy.data.frames import load_frames
    from ddnd_deploy.export.onnx_export import export_onnx
    from ddnd_deploy.nn.checkpoint import load_model
    from ddnd_deploy.quant.api import qdq_bytes

    torch.manual_seed(0)
    model, cfg = load_model(checkpoint, preset=None if checkpoint else "ddnd", height=h, width=w)
    export_onnx(model, cfg, tmp / "m.onnx")
    frames, _ = load_frames(REPO / "calib", h, w, limit=4)
    data, _ = qdq_bytes(tmp / "m.onnx", frames, use_cache=False)
    (tmp / "m.int8.onnx").write_bytes(data)
    return tmp / "m.int8.onnx"


def main() -> None:
    from ddnd_deploy.data.frames import load_frames
    from ddnd_deploy.emit.writer import emit
    from ddnd_deploy.quant.lower import lower_qdq
    from ddnd_deploy.verify.gvsoc import compare_gvsoc_with_oracle

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=32)
    ap.add_argument("--width", type=int, default=48)
    ap.add_argument("--checkpoint", type=Path, default=REPO / "models" / "ddnd.pt")
    ap.add_argument("--random", action="store_true", help="the seeded random student instead")
    ap.add_argument("--layers", action="store_true", help="also every layer's cycles")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        graph = lower_qdq(qdq_model(tmp, None if args.random else args.checkpoint, args.height, args.width))
        emit(graph, tmp / "gap8")
        frames, _ = load_frames(REPO / "calib", args.height, args.width, limit=5)
        entry = compare_gvsoc_with_oracle(tmp / "gap8", graph, [np.squeeze(frames[4])], tmp / "gvsoc")
    ops = {n.name: n.op for n in graph.nodes}
    classes: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for r in entry["layers"]:
        c = classes[ops[r["name"]]]
        c[0] += r["cycles"]
        c[1] += 1
    rows = sorted(classes.items(), key=lambda kv: -kv[1][0])
    result = {"model": "random ddnd" if args.random else str(args.checkpoint), "height": args.height,
              "width": args.width, "bit_exact": entry["bit_exact"],
              "cycles_per_frame": entry["cycles_per_frame"],
              "classes": {k: {"cycles": v[0], "layers": v[1]} for k, v in rows}}
    if args.layers:
        by_name = {n.name: n for n in graph.nodes}
        result["layer_cycles"] = [
            {"name": r["name"], "op": ops[r["name"]], "cycles": r["cycles"],
             "elements": graph.tensors[by_name[r["name"]].outputs[0]].numel} for r in entry["layers"]]
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"{result['model']} {args.height}x{args.width}: bit_exact {entry['bit_exact']}, "
          f"GVSoC {entry['cycles_per_frame']:,} cycles/frame")
    for k, (cyc, n) in rows:
        print(f"  {k:12s} {cyc:>13,} cycles  {n:3d} layers")
    for r in result.get("layer_cycles", []):
        print(f"  {r['op']:12s} {r['cycles']:>11,} cycles {r['elements']:>8,} outputs  {r['name']}")


if __name__ == "__main__":
    main()
