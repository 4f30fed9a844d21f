"""Depth estimators for the simulator: float PyTorch, the int8 oracle, the compiled C.

Each has ``name`` (the executor row of the report), ``backend`` (what computes it) and
``disparity_batch(frames N x H x W uint8) -> N x H x W float64`` sigmoid disparities; the
int8 ones dequantize the integer output exactly as the oracle's ``dequantize`` does.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import torch

from ddnd_deploy.control.obstacle_map import disp_to_depth
from ddnd_deploy.emit import build
from ddnd_deploy.emit.check import NETWORK_SOURCES
from ddnd_deploy.emit.writer import emit
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.intgraph import DTYPES
from ddnd_deploy.intops.oracle import dequantize, run_oracle


class FloatEstimator:
    """The float PyTorch model: uint8 frame -> sigmoid disparity H x W.

    The forward pass runs on one thread: on a shared 2-core machine PyTorch's two threads
    wait on each other for ~100x longer than one thread computes (measured: 0.46 s against
    0.012 s a frame); one thread also makes the result independent of the machine's cores.
    """

    name = "float"
    backend = "pytorch"

    def __init__(self, model):
        self.model = model.eval()

    def disparity(self, frame_u8: np.ndarray) -> np.ndarray:
        return self.disparity_batch(frame_u8[None])[0]

    def disparity_batch(self, frames_u8: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.asarray(frames_u8).astype(np.float32) / 255.0)[:, None]
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.no_grad():
                return self.model(x)[0][:, 0].numpy().astype(np.float64)
        finally:
            torch.set_num_threads(threads)


class OracleEstimator:
    """The integer graph run by the numpy oracle (bit-identical to the emitted C)."""

    name = "int8"
    backend = "oracle"

    def __init__(self, graph, reason: str = ""):
        self.graph = graph
        self.reason = reason  # why the compiled C is not used, when it is not

    def disparity(self, frame_u8: np.ndarray) -> np.ndarray:
        return self.disparity_batch(frame_u8[None])[0]

    def quantized(self, frame_u8: np.ndarray) -> np.ndarray:
        return run_oracle(self.graph, frame_u8)[self.graph.outputs[0]].reshape(frame_u8.shape)

    def disparity_batch(self, frames_u8: np.ndarray) -> np.ndarray:
        return np.stack([_dequantized(self.graph, self.quantized(f)) for f in frames_u8])


class CHostEstimator(OracleEstimator):
    """The emitted network compiled by the host C compiler into a shared library (ctypes).

    Bit-identical to the oracle (the emitted C's contract, checked by ``verify`` and the
    tests), about ten times faster. ``ddnd_network_run`` keeps one static arena: one frame
    at a time, one estimator per process.
    """

    backend = "c_host"

    def __init__(self, graph, build_dir: Path):
        super().__init__(graph)
        emit(graph, build_dir / "gap8")
        self._lib = ctypes.CDLL(str(_build_so(build_dir / "gap8", build_dir / "libddnd_network.so")))
        self._lib.ddnd_network_run.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        self._lib.ddnd_network_run.restype = None
        out = graph.tensors[graph.outputs[0]]
        self._out_dtype = DTYPES[out.dtype]
        self._out_shape = tuple(out.shape[-2:])

    def quantized(self, frame_u8: np.ndarray) -> np.ndarray:
        image = np.ascontiguousarray(frame_u8, dtype=np.uint8)
        q = np.zeros(self._out_shape, dtype=self._out_dtype)
        self._lib.ddnd_network_run(image.ctypes.data, q.ctypes.data)
        return q


def _build_so(src: Path, out: Path) -> Path:
    """The network as a shared library: -O3 -march=native first (integer code only, so the
    result is the same bit for bit; about twice as fast here), the plain host build if that fails."""
    sources = [str(src / f) for f in NETWORK_SOURCES]
    cmd = [build.HOST_CC, *build.HOST_FLAGS, "-O3", "-march=native", "-shared", "-fPIC", f"-I{src}", *sources,
           "-o", str(out)]
    if subprocess.run(cmd, capture_output=True).returncode == 0:
        return out
    return build.build_host(src, out, NETWORK_SOURCES, shared=True)


def int8_estimator(graph, build_dir=None, use_c: bool = True):
    """The compiled host C when a C compiler is there, else the numpy oracle (its ``reason`` says why)."""
    if not use_c:
        return OracleEstimator(graph, "the compiled C was not asked for")
    if shutil.which(build.HOST_CC) is None:
        return OracleEstimator(graph, f"no host C compiler ({build.HOST_CC} not found)")
    tmp = None
    if build_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="ddnd_sim_c_")  # removed with the estimator
        build_dir = tmp.name
    try:
        est = CHostEstimator(graph, Path(build_dir))
    except (DDNDError, OSError) as exc:
        return OracleEstimator(graph, f"the host C build failed: {exc}")
    est._tmp = tmp
    return est


def _dequantized(graph, q: np.ndarray) -> np.ndarray:
    return np.clip(dequantize(graph, graph.outputs[0], q).astype(np.float64), 0.0, 1.0)


class TruthEstimator:
    """The renderer's exact depth: the flight perfect depth would give (a reference row)."""

    name = "truth"
    backend = "renderer"
    uses_truth = True

    def depth(self, true_depth: np.ndarray) -> np.ndarray:
        return np.asarray(true_depth, dtype=np.float64)


def metric_scale(estimator, frames: np.ndarray, depths: np.ndarray) -> float:
    """One global factor from network depth to metres: the median ratio over a few frames.

    Self-supervised monocular depth is known only up to scale; a drone would take it from
    its height sensor. The simulator fixes it once, from the float model, for every executor.
    """
    ratios = []
    for f, d in zip(frames, depths):
        pred = disp_to_depth(estimator.disparity(f))
        ratios.append(np.median(d) / np.median(pred))
    return float(np.median(ratios))
