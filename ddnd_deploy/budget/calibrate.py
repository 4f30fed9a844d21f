"""Recalibrate a target profile's throughputs from measured per-layer cycle counts.

For each kernel class (conv / pointwise / depthwise / matmul / matmul_act, or an elementwise op
name), over the measured layers the model predicts compute-bound: factor = sum(predicted compute
cycles) / sum(measured cycles - predicted overhead); the class's throughput is multiplied by it
(a class's cycles per output, [compute.output_cycles], are kept as they are). The
new TOML is the old one with those numbers replaced (comments and sources kept), each marked.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.fileio import read_input_text

MAC_CLASSES = ("conv", "pointwise", "depthwise", "matmul", "matmul_act")


def load_measured(path: str | Path) -> dict[str, int]:
    """{"layer name": cycles} from a JSON file: that object itself, or verify's JSON (the
    c_gvsoc executor's per-layer cycles, ``executors.c_gvsoc.layers``)."""
    text = read_input_text(path, "measured cycles", MAX_MEASURED_BYTES)
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:
        raise DDNDError(f"cannot read measured cycles {path}: {str(exc)[:120]}; "
                        "expected {\"layer\": cycles, ...}") from None
    if isinstance(data, dict) and isinstance(data.get("executors"), dict):
        gv = data["executors"].get("c_gvsoc")
        if not isinstance(gv, dict) or not isinstance(gv.get("layers"), list):
            raise DDNDError(f"{path}: a verify report without c_gvsoc layers (run verify with --gvsoc-frames N)")
        if not all(isinstance(r, dict) and isinstance(r.get("name"), str) for r in gv["layers"]):
            raise DDNDError(f"{path}: a verify report whose c_gvsoc layers are not {{name, cycles}} objects")
        data = {r["name"]: r.get("cycles") for r in gv["layers"]
                if not (_is_number(r.get("cycles")) and r["cycles"] == 0)}
    if not isinstance(data, dict) or not data:
        raise DDNDError(f"{path}: expected a JSON object of layer name -> positive cycle count")
    for k, v in data.items():
        if not _is_number(v) or not (0 < v <= MAX_CYCLES):
            raise DDNDError(f"{path}: layer {k!r} has {json.dumps(v)[:40]} cycles; expected a positive cycle count "
                            f"of at most {MAX_CYCLES:.0e}")
    return {str(k): max(1, int(v)) for k, v in data.items()}


MAX_MEASURED_BYTES = 64 << 20   # a verify report with per-layer cycles is a few kB
MAX_CYCLES = 1e15               # cycles of one layer (a week at 2 GHz)


def _no_constant(name: str):
    raise ValueError(f"{name} is not a cycle count")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def calibration_factors(budget: dict, measured: dict[str, int]) -> dict[str, float]:
    """Throughput multiplier per kernel class from the measured layers (compute-bound only)."""
    pred: dict[str, int] = {}
    meas: dict[str, int] = {}
    known = {l["name"]: l for l in budget["layers"]}
    unknown = sorted(set(measured) - set(known))
    if unknown:
        raise DDNDError(f"measured layer '{unknown[0]}' is not in the model: use the names of the budget's --json 'layers'")
    for name, cycles in measured.items():
        l = known[name]
        c = l["cycles"]
        if c["compute"] == 0 or (c["bound"] != "compute" and "l3" not in c):
            continue
        # the tiled program's layers (their cycles carry "l3"): every layer with compute, the
        # measured cycles less the overheads and the L3 reads the model adds to compute
        key = l["kind"] if l["kind"] in MAC_CLASSES else l["op"]
        pred[key] = pred.get(key, 0) + c["compute"]
        meas[key] = meas.get(key, 0) + max(cycles - c["overhead"] - c.get("l3", 0), 1)
    return {k: round(pred[k] / meas[k], 4) for k in sorted(pred)}


def recalibrated_toml(profile, factors: dict[str, float], measured_name: str) -> str:
    """The profile's TOML text with each calibrated throughput multiplied by its factor."""
    text = Path(profile.source).read_text(encoding="utf-8")
    out, section = [], ""
    for line in text.splitlines():
        m = re.match(r"\s*\[([^\]]+)\]", line)
        if m:
            section = m.group(1).strip()
        kv = re.match(r"(\s*)([A-Za-z0-9_]+)(\s*=\s*)([0-9_.eE+-]+)(.*)$", line)
        if kv and section in ("compute.mac_per_cycle", "compute.elements_per_cycle") and kv.group(2) in factors:
            old = float(kv.group(4).replace("_", ""))
            new = round(old * factors[kv.group(2)], 3)
            line = (f"{kv.group(1)}{kv.group(2)}{kv.group(3)}{new}"
                    f"  # measured: x{factors[kv.group(2)]} from {measured_name} (was {old})")
        out.append(line)
    return "\n".join(out) + "\n"
