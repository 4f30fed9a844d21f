"""The compiled C as verification executors: ``c_host`` (gcc) and ``c_rv32`` (rv32imc under qemu)."""

from __future__ import annotations

import numpy as np

from ddnd_deploy.verify.executors import OUTPUT, ExecutorResult


def run_c_executors(c_build, graph, frames: np.ndarray, oracle_q: np.ndarray, rv32_frames: int = 2,
                    gvsoc_frames: int = 0, estimated_cycles: dict | None = None) -> list:
    """Build and run the emitted C; each result carries ``bit_exact`` against the oracle.

    rv32 runs under instruction-counting emulation, so it sees only the first ``rv32_frames``
    frames (its metrics are over those); the host build sees them all.
    """
    from ddnd_deploy.emit.build import rv32_missing
    from ddnd_deploy.emit.check import run_emitted
    from ddnd_deploy.quant.oracle import dequantize

    targets = [("c_host", "host", len(frames))]
    missing = rv32_missing()
    if missing is None and rv32_frames > 0:
        targets.append(("c_rv32", "rv32", min(rv32_frames, len(frames))))
    results = []
    for name, target, n in targets:
        res = run_emitted(c_build, graph, list(frames[:n]), target, count_instructions=target == "rv32")
        q = np.stack([o[OUTPUT].reshape(frames.shape[1:]) for o in res["outputs"]]).astype(np.int64)
        mismatched = int(np.count_nonzero(q != oracle_q[:n]))
        extra = {"bit_exact": mismatched == 0, "mismatched_elements": mismatched, "frames": n}
        for key in ("instructions_per_frame", "text_bytes", "data_bytes", "bss_bytes", "dma_bytes"):
            if key in res:
                extra[key] = res[key] if key == "dma_bytes" else int(res[key])
        disp = np.stack([dequantize(graph, OUTPUT, qi) for qi in q])
        results.append(ExecutorResult(name, disp, q, extra))
    if gvsoc_frames > 0:
        results.append(run_gvsoc_executor(c_build, graph, frames[:gvsoc_frames], oracle_q, estimated_cycles))
    return results


def run_gvsoc_executor(c_build, graph, frames: np.ndarray, oracle_q: np.ndarray,
                       estimated_cycles: dict | None = None) -> ExecutorResult:
    """c_gvsoc: the GAP8 application on GVSoC (8 cluster cores), frames from host files."""
    import tempfile

    from ddnd_deploy.quant.oracle import dequantize
    from ddnd_deploy.verify.gvsoc import compare_gvsoc_with_oracle

    with tempfile.TemporaryDirectory(prefix="ddnd-gvsoc-") as tmp:
        entry = compare_gvsoc_with_oracle(c_build, graph, list(frames), tmp, estimated_cycles)
    outs = entry.pop("outputs")
    q = np.stack([o[OUTPUT].reshape(frames.shape[1:]) for o in outs]).astype(np.int64)
    entry["mismatched_elements"] = int(np.count_nonzero(q != oracle_q[:len(frames)]))
    entry["bit_exact"] = entry["mismatched_elements"] == 0 and entry["bit_exact"]
    disp = np.stack([dequantize(graph, OUTPUT, qi) for qi in q])
    return ExecutorResult("c_gvsoc", disp, q, entry)
