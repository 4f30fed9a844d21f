"""``verify`` for a network whose outputs are not a disparity map (no ``disp_0``: a steering value and
a collision probability, class scores): every graph output of every executor, against float.

Executors: float ONNX, ONNX Runtime on the QDQ file (int8 kernels), the numpy oracle, and the
emitted C (host, rv32 under qemu, GVSoC) when given. Per output: SQNR and the largest error in
real units and in LSBs of the output's grid against float; the oracle against ORT's QDQ run
within one LSB; each C executor bit-exact against the oracle on every output. The checks (exit 4)
are the ones that do not depend on what the network computes: the C equals the oracle, and the
oracle agrees with ORT within one LSB on ``min_within_1lsb`` of the elements.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

from ddnd_deploy.emit.build import rv32_missing
from ddnd_deploy.emit.check import run_emitted
from ddnd_deploy.fileio import write_text
from ddnd_deploy.intops.oracle import dequantize, run_oracle
from ddnd_deploy.ortsession import ort_session
from ddnd_deploy.pricing import layer_cycles
from ddnd_deploy.verify.executors import _input_feed
from ddnd_deploy.verify.report import loop_markdown
from ddnd_deploy.verify.gvsoc import board_outputs, gvsoc_outputs, with_board_loop


def _run_ort(model: bytes, frames, names, int8_kernels: bool = False) -> dict[str, np.ndarray]:
    sess = ort_session(model, int8_kernels=int8_kernels)
    runs = [dict(zip(names, sess.run(names, _input_feed(sess, f)))) for f in frames]
    return {n: np.stack([np.asarray(r[n], np.float64) for r in runs]) for n in names}


def _stats(ref: np.ndarray, real: np.ndarray, scale: float, zp: int, q=None) -> dict:
    err = real.astype(np.float64) - ref
    noise, signal = float(np.sum(err ** 2)), float(np.sum(ref ** 2))
    out = {"sqnr_db": None if noise == 0 else (round(10 * math.log10(signal / noise), 3) if signal > 0 else None),
           "max_abs_error": float(np.abs(err).max(initial=0.0)),
           "max_lsb": float(np.abs(np.rint(ref / scale) + zp - (q if q is not None else np.rint(real / scale) + zp))
                            .max(initial=0.0))}
    return out


def verify_outputs(float_onnx, qdq_onnx, graph, frames: np.ndarray, names: list[str], out_dir, c_build=None,
                   rv32_frames: int | None = None, gvsoc_frames: int = 0, min_within_1lsb: float = 0.995,
                   say=lambda msg: None, board_run: tuple | None = None,
                   float_label: tuple[str, str] | None = None) -> dict:
    """Run every executor on every graph output, write verify.{md,json}; return the summary.
    ``board_run`` (board, camera frames): c_gvsoc also runs the board flow (gvsoc.board_outputs).
    ``float_label`` (the float model's path, its input normalisation): what the summary names when
    ``float_onnx`` is that model behind the QDQ file's normalisation (verify.run.verify_models)."""
    outs = list(graph.outputs)
    grid = {o: (graph.tensors[o].scale, graph.tensors[o].zero_point) for o in outs}
    say(f"float ONNX on {len(frames)} frames")
    ref = _run_ort(Path(float_onnx).read_bytes(), frames, outs)
    say("ONNX Runtime on the QDQ model (int8 kernels)")
    ort_q = _run_ort(Path(qdq_onnx).read_bytes(), frames, outs, int8_kernels=True)
    say("numpy integer oracle")
    envs = [run_oracle(graph, f) for f in frames]
    oracle_q = {o: np.stack([np.asarray(e[o], np.int64) for e in envs]) for o in outs}
    executors: dict[str, dict] = {}

    def row(name, q: dict, n: int, extra=None) -> dict:
        per = {}
        for o in outs:
            real = np.stack([dequantize(graph, o, qi) for qi in q[o][:n]]).astype(np.float64)
            per[o] = _stats(ref[o][:n].reshape(real.shape), real, *grid[o], q=q[o][:n])
        return {"frames": n, "outputs": per, **(extra or {})}

    ort_codes = {o: np.rint(ort_q[o] / grid[o][0]).astype(np.int64) + grid[o][1] for o in outs}
    executors["ort_qdq"] = row("ort_qdq", {o: ort_codes[o].reshape(oracle_q[o].shape) for o in outs}, len(frames))
    executors["oracle"] = row("oracle", oracle_q, len(frames))
    diffs = np.concatenate([(oracle_q[o] - ort_codes[o].reshape(oracle_q[o].shape)).ravel() for o in outs])
    within = float(np.mean(np.abs(diffs) <= 1))
    if c_build is not None:
        targets = [("c_host", "host", len(frames))]
        n_rv32 = len(frames) if rv32_frames is None else min(rv32_frames, len(frames))
        if rv32_missing() is None and n_rv32 > 0:
            targets.append(("c_rv32", "rv32", n_rv32))
        for name, target, n in targets:
            say(f"compiled C in {c_build}: {target} on {n} frame(s)")
            res = run_emitted(c_build, graph, list(frames[:n]), target, count_instructions=target == "rv32")
            q = {o: np.stack([np.asarray(r[o], np.int64).reshape(oracle_q[o].shape[1:]) for r in res["outputs"]])
                 for o in outs}
            bad = sum(int(np.count_nonzero(q[o] != oracle_q[o][:n])) for o in outs)
            extra = {"bit_exact": bad == 0, "mismatched_elements": bad}
            if "instructions_per_frame" in res:
                extra["instructions_per_frame"] = int(res["instructions_per_frame"])
            executors[name] = row(name, q, n, extra)
        if gvsoc_frames > 0:
            n = min(gvsoc_frames, len(frames))
            say(f"the GAP8 application on GVSoC on {n} frame(s)")
            estimated = layer_cycles(graph)     # the budget's estimate of each layer, beside GVSoC's cycles
            with tempfile.TemporaryDirectory(prefix="ddnd-gvsoc-") as tmp:
                entry = gvsoc_outputs(c_build, graph, list(frames[:n]), tmp, estimated)
                board_entry = None
                if board_run is not None:
                    say(f"the board flow on GVSoC's {board_run[0]} on {len(board_run[1])} camera frame(s)")
                    board_entry = board_outputs(c_build, graph, list(board_run[1]), Path(tmp) / "board", board_run[0])
            got = entry.pop("outputs")
            q = {o: np.stack([np.asarray(r[o], np.int64).reshape(oracle_q[o].shape[1:]) for r in got]) for o in outs}
            bad = sum(int(np.count_nonzero(q[o] != oracle_q[o][:n])) for o in outs)
            macs, cycles = int(graph.macs), int(entry["cycles_per_frame"])
            executors["c_gvsoc"] = row("c_gvsoc", q, n, {
                "bit_exact": bad == 0, "mismatched_elements": bad, **with_board_loop(entry, board_entry),
                "macs_per_frame": macs,
                "macs_per_cycle": round(macs / cycles, 4) if cycles else 0.0,
                "estimated_cycles_per_frame": int(sum(estimated.values())), "estimate_where": "budget (estimate)"})
    failures = [f"{name} differs from the oracle in {r['mismatched_elements']} output element(s)"
                for name, r in executors.items() if r.get("bit_exact") is False]
    failures += [f"{name}'s board flow on {r['board']['board']} differs from the oracle in "
                 f"{r['board']['mismatched_elements']} output element(s)"
                 for name, r in executors.items() if isinstance(r.get("board"), dict) and r["board"]["bit_exact"] is not True]
    if not within >= min_within_1lsb:
        failures.append(f"oracle vs ORT within 1 LSB {within:.4f} < {min_within_1lsb}")
    summary = {"mode": "outputs", "frames": len(frames), "frame_names": names,
               "float_model": float_label[0] if float_label else str(float_onnx),
               **({"input_normalisation": float_label[1]} if float_label else {}),
               "quantized_model": str(qdq_onnx), "rounding": graph.rounding,
               "outputs": {o: {"dtype": graph.tensors[o].dtype, "shape": list(graph.tensors[o].shape),
                               "scale": grid[o][0], "zero_point": grid[o][1]} for o in outs},
               "executors": executors, "oracle_vs_ort_within_1lsb": within,
               "thresholds": {"min_within_1lsb": min_within_1lsb}, "passed": not failures, "failures": failures}
    out_dir = Path(out_dir)
    write_text(out_dir / "verify.json", json.dumps(summary, indent=2) + "\n")
    write_text(out_dir / "verify.md", markdown(summary))
    return summary


def markdown(summary: dict) -> str:
    lines = [f"# verify: {Path(summary['quantized_model']).name} ({summary['rounding']} rounding)", "",
             f"{summary['frames']} frames; every graph output against float. Oracle vs ORT QDQ within 1 LSB: "
             f"{100 * summary['oracle_vs_ort_within_1lsb']:.3f}%.", "",
             "| executor | frames | output | SQNR dB | max abs error | max LSB | bit-exact |",
             "|---|---|---|---|---|---|---|"]
    for name, r in summary["executors"].items():
        for o, s in r["outputs"].items():
            sq = "exact" if s["sqnr_db"] is None else f"{s['sqnr_db']:.2f}"
            be = "-" if "bit_exact" not in r else ("yes" if r["bit_exact"] else "NO")
            lines.append(f"| {name} | {r['frames']} | {o} | {sq} | {s['max_abs_error']:.5g} | {s['max_lsb']:.0f} | {be} |")
    lines += loop_markdown(summary["executors"].get("c_gvsoc"))
    lines += ["", "Result: " + ("passed" if summary["passed"] else "FAILED: " + "; ".join(summary["failures"])), ""]
    return "\n".join(lines)
