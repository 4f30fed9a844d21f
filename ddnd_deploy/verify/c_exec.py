"""The compiled C as verification executors: ``c_host`` (gcc) and ``c_rv32`` (rv32imc under qemu)."""

from __future__ import annotations

import re
from pathlib import Path

import tempfile

import numpy as np

from ddnd_deploy.emit.build import rv32_missing
from ddnd_deploy.emit.check import run_emitted
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.oracle import dequantize, run_oracle
from ddnd_deploy.verify.executors import OUTPUT, ExecutorResult
from ddnd_deploy.verify.gvsoc import board_outputs, gvsoc_outputs, with_board_loop


def check_c_rounding(c_build, rounding: str) -> None:
    """Refuse an emitted C folder whose ddnd_rounding.h names another rounding than the graph's
    (its C could only differ from the oracle)."""
    header = Path(c_build) / "ddnd_rounding.h"
    m = re.search(r'#define DDND_ROUNDING_NAME "(\w+)"', header.read_text()) if header.is_file() else None
    if m is None:
        raise DDNDError(f"{c_build}: no ddnd_rounding.h naming its rounding; re-emit the C with ddnd-deploy emit")
    if m.group(1) != rounding:
        raise DDNDError(f"{c_build} was emitted with the {m.group(1)} rounding but the model is verified with "
                        f"{rounding}; emit and verify with the same --rounding")


def run_c_executors(c_build, graph, frames: np.ndarray, oracle_q: np.ndarray, rv32_frames: int | None = None,
                    gvsoc_frames: int = 0, estimated_cycles: dict | None = None,
                    board_run: tuple | None = None) -> list:
    """Build and run the emitted C; each result carries ``bit_exact`` against the oracle.

    rv32 runs under instruction-counting emulation (about 0.5 s a frame here: 7.6 s for the 8
    held-out frames against 4.0 s for one), so it sees the first ``rv32_frames`` frames (None:
    all of them, the default); the host build sees them all. ``board_run`` (board, camera
    frames): c_gvsoc also runs the board flow (see run_gvsoc_executor).
    """
    targets = [("c_host", "host", len(frames))]
    missing = rv32_missing()
    n_rv32 = len(frames) if rv32_frames is None else min(rv32_frames, len(frames))
    if missing is None and n_rv32 > 0:
        targets.append(("c_rv32", "rv32", n_rv32))
    results = []
    for name, target, n in targets:
        res = run_emitted(c_build, graph, list(frames[:n]), target, count_instructions=target == "rv32")
        q = np.stack([o[OUTPUT].reshape(frames.shape[1:3]) for o in res["outputs"]]).astype(np.int64)
        mismatched = int(np.count_nonzero(q != oracle_q[:n]))
        extra = {"bit_exact": mismatched == 0, "mismatched_elements": mismatched, "frames": n}
        for key in ("instructions_per_frame", "text_bytes", "data_bytes", "bss_bytes", "dma_bytes"):
            if key in res:
                extra[key] = res[key] if key == "dma_bytes" else int(res[key])
        disp = np.stack([dequantize(graph, OUTPUT, qi) for qi in q])
        results.append(ExecutorResult(name, disp, q, extra))
    if gvsoc_frames > 0:
        results.append(run_gvsoc_executor(c_build, graph, frames[:gvsoc_frames], oracle_q, estimated_cycles,
                                          board_run))
    return results


def run_gvsoc_executor(c_build, graph, frames: np.ndarray, oracle_q: np.ndarray,
                       estimated_cycles: dict | None = None, board_run: tuple | None = None) -> ExecutorResult:
    """c_gvsoc: the GAP8 application on GVSoC (8 cluster cores), frames from host files; every
    graph output compared with the oracle's (``mismatched_by_output``), the loop's figures beside
    the network's. With ``board_run`` (board, camera frames) the board flow runs too (camera,
    crop/resize, readfs weights, UART): its result under ``board`` and its loop figures in the row
    (gvsoc.with_board_loop)."""
    board_entry = None
    with tempfile.TemporaryDirectory(prefix="ddnd-gvsoc-") as tmp:
        entry = gvsoc_outputs(c_build, graph, list(frames), tmp, estimated_cycles)
        if board_run is not None:
            board_entry = board_outputs(c_build, graph, list(board_run[1]), Path(tmp) / "board", board_run[0])
    outs = entry.pop("outputs")
    q = np.stack([o[OUTPUT].reshape(frames.shape[1:3]) for o in outs]).astype(np.int64)
    by_output = {name: 0 for name in graph.outputs}
    for f, o in zip(frames, outs):
        env = run_oracle(graph, f)
        for name in graph.outputs:
            by_output[name] += int(np.count_nonzero(o[name] != env[name]))
    mismatched = sum(by_output.values())
    entry = with_board_loop({"bit_exact": mismatched == 0, "mismatched_elements": mismatched,
                             "mismatched_by_output": by_output, **entry}, board_entry)
    disp = np.stack([dequantize(graph, OUTPUT, qi) for qi in q])
    return ExecutorResult("c_gvsoc", disp, q, entry)
