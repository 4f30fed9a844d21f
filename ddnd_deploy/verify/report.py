"""Markdown report of a verification run."""

from __future__ import annotations

import os
from pathlib import Path

METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "sqnr_db", "max_lsb")


def _fmt(v) -> str:
    if v is None:
        return "exact"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4f}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)


def markdown(s: dict, out_dir: Path) -> str:
    out = s["output"]
    lines = [
        "# Verification: float versus int8",
        "",
        f"- float model: `{s['float_model']}`"
        + (f", its input normalised as the QDQ file's first nodes do: {s['input_normalisation']}"
           if s.get("input_normalisation") else ""),
        f"- quantized model: `{s['quantized_model']}` (output `{out['name']}` {out['dtype']}, "
        f"scale {out['scale']:.6g}, zero point {out['zero_point']})",
        f"- rounding of the integer graph: {s.get('rounding', 'gap8')} "
        + ("(32-bit requantization made for the GAP8)" if s.get("rounding", "gap8") == "gap8"
           else "(ONNX Runtime's float32 rounding, bit-exact with its integer kernels)"),
        f"- frames: {s['frames']} held-out frames ({', '.join(s['frame_names'])})",
        f"- result: **{'PASS' if s['passed'] else 'FAIL'}**" + ("" if s["passed"] else f" ({'; '.join(s['failures'])})"),
        "",
        "## Depth against the float model (depth = 1 / disparity, 0.1 to 100 m)",
        "",
        "Each row is measured on its `frames` first held-out frames; an executor run on fewer "
        "frames (c_rv32, slow under qemu) is followed by the oracle on the same frames.",
        "",
        "| executor | frames | " + " | ".join(METRICS) + " | yaw max diff (rad/s) | same turn direction |",
        "|---|" + "---|" * (len(METRICS) + 3),
    ]
    cpu = s.get("cpu_dependent", {}).get("executors", {})
    rows = list(s["executors"].items()) + [(f"{n} (CPU-dependent)", r) for n, r in cpu.items()]
    for name, row in rows:
        st = row["steering"]
        cells = [_fmt(row.get(m)) for m in METRICS]
        lines.append(f"| {name} | {row.get('frames', s['frames'])} | " + " | ".join(cells) +
                     f" | {st['max_yaw_abs_diff']:.4g} | {100 * st['same_direction_fraction']:.0f}% |")
    extra = [(n, r) for n, r in s["executors"].items() if "bit_exact" in r]
    if extra:
        lines += ["", "| executor | bit-exact vs oracle | details |", "|---|---|---|"]
        for n, r in extra:
            details = ", ".join(f"{k} {v:,}" if isinstance(v, int) else f"{k} {v}" for k, v in r.items()
                                if k in ("instructions_per_frame", "text_bytes", "data_bytes", "bss_bytes"))
            lines.append(f"| {n} | {_fmt(r['bit_exact'])} | {details} |")
    lines += loop_markdown(s["executors"].get("c_gvsoc"))
    lines += [
        "",
        "## Oracle versus ONNX Runtime QDQ (disp_0, output LSBs)",
        "",
        f"{100 * s['oracle_vs_ort_within_1lsb']:.3f}% of elements within 1 LSB "
        f"({100 * s['oracle_vs_ort_exact']:.3f}% equal), against ONNX Runtime running every int8 "
        "DQ -> op -> Q unit as its integer kernel (`session.qdqisint8allowed`)."
        + (" With ORT's default options, which leave some convolutions in float32 between DQ and Q "
           "with CPU-specific kernels (so this figure depends on the CPU): "
           f"{100 * s['cpu_dependent']['oracle_vs_ort_default_within_1lsb']:.3f}% within 1 LSB "
           "(row `ort_qdq_default`)." if "cpu_dependent" in s else ""),
        "",
        "| oracle - ORT | elements |",
        "|---:|---:|",
    ]
    lines += [f"| {k} | {v:,} |" for k, v in sorted(s["oracle_vs_ort_lsb_histogram"].items(), key=lambda kv: int(kv[0]))]
    lines += variants_markdown(s.get("variants") or {})
    so = s["steering_oracle"]
    lines += [
        "",
        "## Steering (obstacle map 10x10 windows on the centre rows, behaviour arbitration)",
        "",
        f"Largest obstacle-map difference {100 * so['max_omap_rel_diff']:.2f}% (relative), largest yaw-rate "
        f"difference {so['max_yaw_abs_diff']:.4g} rad/s, same turn direction on "
        f"{100 * so['same_direction_fraction']:.0f}% of frames"
        + (f" ({_clear(so)} of the {so['clear_turn_frames']} frames whose float yaw rate exceeds "
           f"{so['clear_yaw']:g} rad/s)." if "clear_turn_frames" in so else "."),
        "",
        "| frame | yaw float | yaw int8 | diff |",
        "|---|---:|---:|---:|",
    ]
    for n, r in zip(s["frame_names"], so["frames"]):
        lines.append(f"| {n} | {r['yaw_float']:+.4f} | {r['yaw_test']:+.4f} | {r['yaw_abs_diff']:.4f} |")
    lines += ["", "## Per-layer SQNR of the oracle (worst first)", "", "| tensor | op | dtype | SQNR (dB) |", "|---|---|---|---:|"]
    lines += [f"| `{r['tensor']}` | {r['op']} | {r['dtype']} | {_fmt(r['sqnr_db'])} |" for r in s["per_layer_sqnr_db"]]
    if s["figures"]:
        lines += ["", "## Figures", ""]
        for f in s["figures"]:
            rel = os.path.relpath(f, out_dir)
            lines.append(f"![{Path(f).stem}]({rel})")
    return "\n".join(lines) + "\n"


def loop_markdown(row: dict | None) -> list[str]:
    """c_gvsoc's loop (capture, preprocess, network, control, send on the FC's timer) beside the
    network-only figure."""
    if not row or "loop_fps" not in row:
        return []
    ph = row["loop_phases_us"]
    lines = ["", f"## The loop on GVSoC ({row['loop_flow']}; cycle-approximate)", "",
             "| figure | loop | network only |", "|---|---:|---:|",
             f"| frames per second | {row['loop_fps']:.2f} | {row['fps']:.2f} |",
             f"| cluster cycles a frame | {row['loop_cycles_per_frame']:,} | {row['cycles_per_frame']:,} |",
             f"| loop / network fps | {row['loop_over_network_fps']:.3f} | |", "",
             "Phases (microseconds, mean): " + ", ".join(f"{k[:-3]} {v:g}" for k, v in ph.items()) + "."]
    b = row.get("board")
    if isinstance(b, dict):
        lines += ["", f"Board flow on {b['board']}: {b['frames']} camera frame(s), every output bit-exact vs the oracle: "
                  f"{_fmt(b['bit_exact'])}; {b['setpoints_on_uart']} setpoint frame(s) on the UART."]
    return lines


def _clear(st: dict) -> str:
    """Same turn direction on the clear turns, as a percentage (or '-' without any)."""
    v = st.get("same_direction_clear_fraction")
    return "-" if v is None else f"{100 * v:.0f}%"


def variants_markdown(variants: dict) -> list[str]:
    """The variants table: each QDQ file through the oracle, with its bytes and estimated cycles."""
    if not variants:
        return []
    base = variants.get("ours", {})
    lines = ["", "## Variants side by side (each QDQ file through the numpy oracle; bytes and cycles from its GAP8 plan)",
             "", "Cycles are `budget`'s estimate; 'same turn' counts the frames whose float yaw rate is clearly "
             "non-zero. Percentages are against `ours`.", "",
             "| variant | source | abs_rel | a1 | SQNR dB | same turn (clear) | param bytes | activation bytes | "
             "arena bytes | est. cycles | int16 tensors |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in variants.items():
        if "error" in r:
            lines.append(f"| {name} | {r['source']} | does not lower: {r['error']} |" + " |" * 8)
            continue

        def rel(key):
            b, v = base.get(key), r.get(key)
            if v is None:
                return "-"
            return f"{v:,}" + (f" ({100 * (v - b) / b:+.1f}%)" if b and name != "ours" else "")
        clear = _clear(r) + f" of {r['clear_turn_frames']}"
        lines.append(f"| {name} | {r['source']} | {r['abs_rel']:.4f} | {r['a1']:.4f} | {_fmt(r['sqnr_db'])} | {clear} | "
                     f"{rel('param_bytes')} | {rel('activation_bytes')} | {rel('arena_bytes')} | {rel('cycles')} | "
                     f"{len(r['int16_tensors'])} |")
    return lines
