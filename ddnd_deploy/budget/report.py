"""Budget reports: the stdout table, Markdown and JSON (deterministic bytes)."""

from __future__ import annotations

import json
from pathlib import Path

from ddnd_deploy.fileio import write_text


def kb(n: int | float) -> str:
    return f"{n / 1000:.1f}K"


def short(name: str, width: int = 44) -> str:
    return name if len(name) <= width else "…" + name[-(width - 1):]


def layer_rows(budget: dict) -> list[list[str]]:
    rows = []
    for l in budget["layers"]:
        pl = l["placement"]
        rows.append([short(l["name"]), l["op"], "x".join(str(d) for d in l["output_shape"][1:]), f"{l['macs']:,}",
                     f"{l['weight_bytes']:,}", f"{l['activation_bytes']:,}", f"w:{pl['weights']} a:{pl['activations']}",
                     l["tile"]["label"], f"{l['cycles']['total']:,}", l["cycles"]["bound"]])
    return rows


HEADER = ["layer", "op", "output", "MACs", "weight B", "act B", "placement", "tile", "cycles", "bound"]


def channels_x(b: dict) -> str:
    """'3x' before an input of 3 channels ('' for one channel)."""
    c = b.get("input_channels", 1)
    return f"{c}x" if c != 1 else ""


def summary_lines(b: dict) -> list[str]:
    p, m, lat, l2, l3 = b["param_bytes"], b["memory"], b["latency"], b["l2"], b["l3"]
    lines = [
        f"target {b['target']}  input {channels_x(b)}{b['input'][0]}x{b['input'][1]}  layers {len(b['layers'])}  "
        f"({b['layer_source']})  fits: {'yes' if b['fits'] else 'NO'}",
        f"parameters  float32 {p['float32']:,} B -> int8 form {p['int8']:,} B (x{p['ratio']:.2f}); "
        f"paper {kb(p['paper']['float32'])} -> {kb(p['paper']['int8'])} B (x{p['paper']['ratio']:.2f})",
        f"activations peak {m['lower_bound_bytes']:,} B at '{m['peak_layer']}' (step {m['peak_step']}); "
        f"{m['planner']} arena {m['arena_bytes']:,} B; naive sum {m['naive_bytes']:,} B",
        (f"L2 {b['l2_used_bytes']:,} / {l2['size']:,} B used by the linked application: "
         f"{l2['elf']['l2_static_bytes']:,} B static + {l2['elf']['l2_runtime_heap_bytes']:,} B runtime heap "
         f"(free {l2['free']:,}); the static part holds arena {l2['arena']:,} + weights {l2['weights']:,} + "
         f"L3 staging {l2['staging']:,}" + (f" + L3 activations' bounce {l2['bounce']:,}" if l2.get("bounce") else "")
         + " + code, runtime and stacks" if "elf" in l2 else
         f"L2 {b['l2_used_bytes']:,} / {l2['size']:,} B used (estimate): reserved {sum(l2['reserved'].values()):,} "
         f"+ weights {l2['weights']:,} + arena {l2['arena']:,} + L3 staging {l2['staging']:,}"
         + (f" + L3 activations' bounce {l2['bounce']:,}" if l2.get("bounce") else "") + f" (free {l2['free']:,})"),
        f"L3 {b['l3_bytes']:,} B: {len(l3['weights_layers'])} layers' weights ({l3['weights']:,} B), "
        f"{len(l3['activation_tensors'])} activation tensors"
        + (f" spilled and {len(l3['resident_tensors'])} held there" if l3.get("resident_tensors") else "")
        + f" ({l3['activations']:,} B); "
        f"{l3['traffic_bytes_per_inference']:,} B of L3 traffic per frame",
        f"latency {lat['cycles']:,} cycles = {lat['ms']:.2f} ms = {lat['fps']:.2f} FPS at "
        f"{lat['cluster_hz'] / 1e6:.0f} MHz; compute roofline {lat['roofline_fps']:.2f} FPS "
        f"({b['macs']:,} MACs at peak)",
        f"code {b['code_size']['text']:,} B .text ({b['code_size']['source']})",
    ]
    if "traffic" in b:
        t = b["traffic"]
        lines.append(f"DMA per frame: L3->L2 {t['l3_to_l2']:,} B, L2->L1 {t['l2_to_l1']:,} B, L1->L2 "
                     f"{t['l1_to_l2']:,} B in {b['l1']['tiles']:,} L1 tiles of at most {b['l1']['max_tile_bytes']:,} B")
    if "elf" in b["l2"]:
        e = b["l2"]["elf"]
        lines.append(f"GAP8 application as linked ({e['elf']}): L2 {e['l2_static_bytes']:,} B static + "
                     f"{e['l2_runtime_heap_bytes']:,} B runtime heap, {e['l2_free_bytes']:,} B free; L1 "
                     f"{e['l1_static_bytes']:,} B static + {e['l1_block_bytes']:,} B block + "
                     f"{e['l1_stacks_bytes']:,} B stacks/runtime, {e['l1_free_bytes']:,} B free")
    return lines


def render_table(b: dict) -> str:
    """Plain-text report: summary, then one row per layer."""
    rows = [HEADER] + layer_rows(b)
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
    right = {3, 4, 5, 8}
    out = summary_lines(b) + [""]
    for r in rows:
        out.append("  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip())
    return "\n".join(out) + "\n"


def render_markdown(b: dict) -> str:
    """Markdown report with the same content as the table, plus the target's L2 reservations."""
    lines = [f"# Budget: {b['model'] or 'model'} on {b['target']} at {b['input'][0]}x{b['input'][1]}", ""]
    lines += [f"- {s}" for s in summary_lines(b)]
    lines += ["", "L2 reserved: " + ", ".join(f"{k} {v:,} B" for k, v in b["l2"]["reserved"].items()), ""]
    lines += ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    for r in layer_rows(b):
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in r) + " |")
    return "\n".join(lines) + "\n"


def to_json(b: dict) -> str:
    return json.dumps(b, indent=2, sort_keys=False) + "\n"


def write_reports(b: dict, out_dir: str | Path) -> list[Path]:
    """reports/budget-TARGET-HxW.{md,json} (atomic writes)."""
    out_dir = Path(out_dir)
    stem = f"budget-{b['target']}-{b['input'][0]}x{b['input'][1]}"
    md, js = out_dir / f"{stem}.md", out_dir / f"{stem}.json"
    write_text(md, render_markdown(b))
    write_text(js, to_json(b))
    return [md, js]
