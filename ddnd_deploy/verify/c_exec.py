"""The compiled C as verification executors: ``c_host`` (gcc) and ``c_rv32`` (rv32imc under qemu)."""

from __future__ import annotations

import re
import tempfile
import threading
from pathlib import Path

import numpy as np

from ddnd_deploy.emit.build import rv32_missing
from ddnd_deploy.emit.check import run_emitted
from ddnd_deploy.emit.sdk import kill_running_makes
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


def run_c_executors(c_build, graph, frames: np.ndarray, oracle_q: np.ndarray,
                    rv32_frames: int | None = None) -> list:
    """Build and run the emitted C on the host and rv32; each result carries ``bit_exact``
    against the oracle (c_gvsoc is GvsocRun's).

    rv32 runs under instruction-counting emulation (about 0.5 s a frame here: 7.6 s for the 8
    held-out frames against 4.0 s for one), so it sees the first ``rv32_frames`` frames (None:
    all of them, the default); the host build sees them all.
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
    return results


class GvsocRun:
    """c_gvsoc: the GAP8 application on GVSoC (8 cluster cores), frames from host files, started
    in a thread of its own so that it runs while the host computes; ``result`` waits for it and
    compares every graph output with the oracle's (``mismatched_by_output``), the loop's figures
    beside the network's. With ``board_run`` (board, camera frames) the board flow runs too
    (camera, crop/resize, readfs weights, UART): its result under ``board`` and its loop figures
    in the row (gvsoc.with_board_loop)."""

    def __init__(self, c_build, graph, frames: np.ndarray, estimated_cycles: dict | None = None,
                 board_run: tuple | None = None):
        self.graph, self.frames = graph, frames
        self._out: dict = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._simulate, name="ddnd-gvsoc", daemon=True,
                                        args=(c_build, estimated_cycles, board_run))
        self._thread.start()

    def _simulate(self, c_build, estimated_cycles, board_run) -> None:
        try:
            with tempfile.TemporaryDirectory(prefix="ddnd-gvsoc-") as tmp:
                entry = gvsoc_outputs(c_build, self.graph, list(self.frames), tmp, estimated_cycles)
                board_entry = None
                if board_run is not None and not self._stop.is_set():
                    board_entry = board_outputs(c_build, self.graph, list(board_run[1]), Path(tmp) / "board",
                                                board_run[0])
            self._out["entries"] = (entry, board_entry)
        except BaseException as exc:       # raised again in the caller's thread by result()
            self._out["error"] = exc

    def abandon(self) -> None:
        """Stop the run (its make and GVSoC) when the caller will not collect it."""
        self._stop.set()
        while self._thread.is_alive():      # a make started after a kill is killed on the next turn
            kill_running_makes()
            self._thread.join(0.5)

    def result(self) -> ExecutorResult:
        self._thread.join()
        if "error" in self._out:
            raise self._out["error"]
        entry, board_entry = self._out["entries"]
        graph, frames = self.graph, self.frames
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

