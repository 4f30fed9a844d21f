"""Calibration: run the float graph in ONNX Runtime on frames and observe every quantized tensor.

Every activation that the QDQ writer quantizes (graph inputs and outputs included) is exposed
as an extra output of the float model; one observer per tensor sees it frame by frame. Ranges
are cached as JSON under a key hashing the float model, the frames and the method, so
re-quantizing with the same inputs skips the float runs.

A cache only saves time and is never believed blindly: an entry must name the model's and the
frames' sha256 and the method's settings, carry a content checksum, and its ranges must agree
with a fresh observation of a few of the frames (``check_ranges``: a full range covers what
those frames show, a clipped range covers most of it, no range is degenerate or far wider than
what they show). Any entry that fails, cannot be read, or is not a file, is reported in one
``warning:`` line naming the file, ignored and rewritten; a cache that cannot be written is a
warning too.

The default method ``mixed`` keeps the full range (minmax) of the range-critical tensors, the
graph outputs and the logits that feed a Sigmoid, whose clipping lands on the disparity directly,
and clips every other tensor at the percentile, where a rare outlier would otherwise stretch the
grid of all the common values.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ddnd_deploy.data.frames import frame_to_input
from ddnd_deploy.errors import DDNDError, one_line
from ddnd_deploy.fileio import read_input_text, write_text
from ddnd_deploy.ir import Graph, registry, to_onnx
from ddnd_deploy.ortsession import ort_session
from ddnd_deploy.quant.observers import make_observer

CACHE_VERSION = "calib-v3"  # v3: the model's and frames' sha256 and a check against fresh frames
MAX_ABS = 1e9  # a float activation range beyond this is a damaged cache, not a depth network
MAX_CACHE_BYTES = 64 << 20  # a calibration cache entry is some kB per tensor
CHECK_FRAMES = 3     # frames (first, middle, last) a cached entry is checked against
SPAN_RATIO = 16.0    # a cached range may be at most this much wider than those frames show
# ops whose output shares its input's scale and zero point in the QDQ file (see qdq.py)
SCALE_SHARING = set(registry.SCALE_SHARING)


# layers whose output a clamp (Relu, Clip) may take over: no QuantizeLinear between the two
CLAMP_PRODUCERS = {"Conv", "ConvTranspose", "MatMul"}


def fused_clamp_inputs(graph: Graph) -> set[str]:
    """Outputs of a Conv or MatMul read only by a Relu or Clip (the registry's fusable clamps),
    and no graph output: the layer applies the clamp to its requantized output (it is monotone,
    so Q(clip(x)) = clip(Q(x))), so the tensor between them is never quantized."""
    out = set()
    for node in graph.nodes:
        if node.op not in registry.FUSABLE or node.inputs[0] in graph.outputs:
            continue
        prod, users = graph.producer(node.inputs[0]), graph.consumers(node.inputs[0])
        if prod is not None and prod.op in CLAMP_PRODUCERS and len(users) == 1:
            out.add(node.inputs[0])
    return out


def quantized_tensors(graph: Graph) -> list[str]:
    """The float activations that get a QuantizeLinear/DequantizeLinear pair, in graph order
    (all but the ones a fused clamp takes over, ``fused_clamp_inputs``)."""
    fused = fused_clamp_inputs(graph)
    return [t for t in graph.activations() if graph.tensors[t].dtype == "float32" and t not in fused]


def range_critical_tensors(graph: Graph) -> set[str]:
    """Graph outputs and the tensors that feed a Sigmoid, traced back through scale-sharing ops."""
    critical = set(graph.outputs)
    for node in graph.nodes:
        if node.op != "Sigmoid":
            continue
        t = node.inputs[0]
        critical.add(t)
        while (prod := graph.producer(t)) is not None and prod.op in SCALE_SHARING:
            t = prod.inputs[0]
            critical.add(t)
    return critical


def input_affine_ranges(graph: Graph, input_range: tuple[float, float] = (0.0, 1.0)) -> dict[str, tuple[float, float]]:
    """{tensor: (lo, hi)} for the per-channel affine maps of the graph input (the encoder's folded
    ``(x - 0.45) / 0.225``: a 1x1 Conv with one weight per channel), over the whole input range.

    Such a tensor takes the input's 256 levels: with this range and an unsnapped scale
    (s_in * |w|, one channel) every level lands on its own int8 step, so its quantization loses
    nothing on any frame (snapping it to 1/n cost 0.0004 abs_rel on the held-out frames).
    """
    out = {}
    for node in graph.nodes:
        if node.op != "Conv" or not node.inputs or node.inputs[0] not in graph.inputs:
            continue
        w = graph.params.get(node.inputs[1]) if len(node.inputs) > 1 else None
        a = node.attrs
        if w is None or w.ndim != 4 or w.shape[1:] != (1, 1, 1) or int(a.get("group", 1)) != w.shape[0] \
                or tuple(a.get("kernel_shape", w.shape[2:])) != (1, 1) or any(a.get("pads", (0,) * 4)):
            continue
        b = graph.params[node.inputs[2]] if len(node.inputs) > 2 and node.inputs[2] else np.zeros(w.shape[0])
        ends = np.stack([w.reshape(-1) * v + b.reshape(-1) for v in input_range]).astype(np.float64)
        out[node.outputs[0]] = (float(ends.min()), float(ends.max()))
    return out


def default_cache_dir() -> Path:
    """``$DDND_DEPLOY_CACHE`` or ``~/.cache/ddnd-deploy``, with a ``calib`` subfolder."""
    root = os.environ.get("DDND_DEPLOY_CACHE") or Path.home() / ".cache" / "ddnd-deploy"
    return Path(root) / "calib"


def cache_key(model_bytes: bytes, frames: np.ndarray, options: dict) -> str:
    h = hashlib.sha256()
    h.update(CACHE_VERSION.encode())
    h.update(model_bytes)
    h.update(repr((frames.shape, str(frames.dtype))).encode())
    h.update(np.ascontiguousarray(frames).tobytes())
    h.update(json.dumps(options, sort_keys=True).encode())
    return h.hexdigest()


def calibrate(
    graph: Graph,
    frames: np.ndarray,
    method: str = "mixed",
    percentile: float = 99.99,
    symmetric: bool = False,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    progress: bool = True,
    threads: int = 1,
) -> tuple[dict[str, tuple[float, float]], dict]:
    """Ranges ``{tensor: (min, max)}`` of every quantized tensor over ``frames`` (N x H x W uint8).

    Returns the ranges and an info dict (``cached``: bool, ``key``, ``tensors``, ``frames``).
    """
    if frames.ndim not in (3, 4) or not len(frames):
        raise DDNDError("calibration needs at least one frame")
    names = quantized_tensors(graph)
    model_bytes = to_onnx(graph, extra_outputs=names).SerializeToString(deterministic=True)
    options = {"method": method, "percentile": percentile if method in ("percentile", "mixed") else None,
               "symmetric": bool(symmetric) if method == "mse" else None}
    key = cache_key(model_bytes, frames, options)
    cache_file = Path(cache_dir or default_cache_dir()) / f"{key[:32]}.json"
    info = {"cached": False, "key": key, "tensors": len(names), "frames": int(len(frames))}
    critical = range_critical_tensors(graph)
    sess = None
    if use_cache and (cache_file.exists() or cache_file.is_symlink()):
        cached, problem = read_cache(cache_file, key, names, entry_hashes(model_bytes, frames, options))
        if cached is not None:
            sess = ort_session(model_bytes, threads)
            problem = check_ranges(cached, observe_subset(sess, graph.inputs[0], names, frames),
                                   full_range_tensors(method, names, critical), coverage_floor(method, percentile))
            if problem is None:
                info["cached"] = True
                return cached, info
        cache_warning(f"calibration cache {cache_file} is not usable ({problem}); recomputing it")
    sess = sess or ort_session(model_bytes, threads)
    feed_name = graph.inputs[0]
    observers = {n: make_observer(method, percentile, symmetric, n in critical) for n in names}

    for frame in tqdm(frames, desc=f"calibrate ({method})", unit="frame", disable=not progress, leave=False):
        outs = sess.run(names, {feed_name: frame_to_input(frame)})
        for name, value in zip(names, outs):
            if not np.all(np.isfinite(value)):
                raise DDNDError(f"tensor {name!r} is NaN/Inf on a calibration frame; check the float model")
            observers[name].update(value)
    ranges = {n: observers[n].range() for n in names}
    if use_cache:
        payload = {"key": key, "version": CACHE_VERSION, "options": options,
                   **entry_hashes(model_bytes, frames, options),
                   "ranges": {k: [v[0], v[1]] for k, v in ranges.items()}}
        payload["sha256"] = _content_sha256(payload)
        write_cache(cache_file, json.dumps(payload, indent=1, sort_keys=True) + "\n", "calibration cache")
    return ranges, info


def cache_warning(message: str) -> None:
    """One ``warning:`` line on stderr (a cache problem never stops the run)."""
    print(f"warning: {one_line(message)}", file=sys.stderr)


def write_cache(path: Path, text: str, what: str) -> None:
    """Write a cache entry atomically; a failure (a full disk, a folder in its place, a read-only
    cache) is a warning, as the cache only saves time."""
    try:
        write_text(path, text)
    except (OSError, DDNDError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        cache_warning(f"{what} {path} not written ({reason}); the next run recomputes it")


def entry_hashes(model_bytes: bytes, frames: np.ndarray, options: dict) -> dict:
    """What a cache entry is keyed to, stored in it and checked on reading: the model's bytes, the
    frames (shape, dtype, pixels) and the settings."""
    fh = hashlib.sha256(repr((frames.shape, str(frames.dtype))).encode())
    fh.update(np.ascontiguousarray(frames).tobytes())
    return {"model_sha256": hashlib.sha256(model_bytes).hexdigest(), "frames_sha256": fh.hexdigest(),
            "frames": int(len(frames)), "settings": json.dumps(options, sort_keys=True)}


def check_indices(n: int, k: int = CHECK_FRAMES) -> list[int]:
    """k frame indices spread over n (first, middle, last for k = 3)."""
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, min(k, n))})


def observe_subset(sess, feed_name: str, names: list[str], frames: np.ndarray) -> dict[str, np.ndarray]:
    """Every tensor of ``names`` on the check frames, flattened (float64)."""
    seen = {n: [] for n in names}
    for i in check_indices(len(frames)):
        for name, value in zip(names, sess.run(names, {feed_name: frame_to_input(frames[i])})):
            seen[name].append(np.asarray(value, np.float64).reshape(-1))
    return {n: np.concatenate(v) for n, v in seen.items()}


def full_range_tensors(method: str, names, critical) -> set[str]:
    """The tensors whose observer keeps the full range (minmax): their cached range must cover
    every value of every frame."""
    if method == "minmax":
        return set(names)
    return {n for n in names if n in critical} if method == "mixed" else set()


def coverage_floor(method: str, percentile: float) -> float:
    """The least share of the check frames' values a clipped range must cover: a quarter of what
    the percentile keeps of all frames; mse a quarter; entropy none (its threshold can exclude a nearly
    constant tensor's values altogether)."""
    if method in ("percentile", "mixed"):
        return max(0.0, (2 * percentile - 100) / 100) / 4
    return 0.25 if method == "mse" else 0.0


def check_ranges(ranges: dict, seen: dict[str, np.ndarray], full: set[str], floor: float) -> str | None:
    """Why cached ``ranges`` disagree with the values ``seen`` on the check frames, else None."""
    for name, v in seen.items():
        lo, hi = ranges[name]
        if not v.size:
            continue
        a, b = float(v.min()), float(v.max())
        tol = 1e-5 * max(b - a, abs(a), abs(b)) + 1e-12
        if name in full and (lo > a + tol or hi < b - tol):
            return (f"the full range of {name!r}, [{lo:g}, {hi:g}], does not cover [{a:g}, {b:g}] that "
                    "the frames show")
        if b - a > tol:
            if floor > 0 and not hi > lo:
                return f"the range of {name!r} is [{lo:g}, {hi:g}] but the frames show [{a:g}, {b:g}]"
            if hi - lo > SPAN_RATIO * (b - a):
                return (f"the range of {name!r}, [{lo:g}, {hi:g}], is over {SPAN_RATIO:g} times wider than "
                        f"[{a:g}, {b:g}] that the frames show")
            covered = float(np.mean((v >= lo - tol) & (v <= hi + tol)))
            if covered < floor:
                return (f"the range of {name!r}, [{lo:g}, {hi:g}], covers {100 * covered:.1f}% of the frames' "
                        f"values, not the {100 * floor:.0f}% its method keeps")
        elif not (lo - tol <= a <= hi + tol) and floor > 0:
            return f"the range of {name!r}, [{lo:g}, {hi:g}], misses the constant {a:g} the frames show"
    return None


def _content_sha256(payload: dict) -> str:
    """sha256 of the cache entry without its ``sha256`` field, as canonical JSON."""
    body = {k: v for k, v in payload.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def load_cache_json(path: Path):
    """(parsed JSON, None) of a cache file, or (None, why): not a regular file, too large, not
    UTF-8, not JSON, nested too deeply, or unreadable."""
    try:
        data = json.loads(read_input_text(path, "cache entry", MAX_CACHE_BYTES), parse_constant=_no_constant)
    except DDNDError as exc:
        return None, str(exc).replace(f"cache entry {path} ", "")
    except RecursionError:
        return None, "its JSON is nested too deeply"
    except ValueError as exc:  # not JSON, or a NaN/Infinity constant
        return None, f"not JSON: {str(exc).splitlines()[0][:80] if str(exc) else type(exc).__name__}"
    except (OSError, MemoryError) as exc:
        return None, f"unreadable: {type(exc).__name__}"
    return data, None


def _no_constant(name: str):
    raise ValueError(f"{name} in a cache entry")


def read_cache(path: Path, key: str, names: list[str], hashes: dict | None = None):
    """(ranges, None) from a valid cache entry for ``key`` and ``names`` (and, given, the
    ``entry_hashes`` it must carry), else (None, why)."""
    data, why = load_cache_json(path)
    if why is not None:
        return None, why
    if not isinstance(data, dict) or not isinstance(data.get("ranges"), dict):
        return None, "no ranges"
    if data.get("version") != CACHE_VERSION or data.get("key") != key:
        return None, "made by another version or for another model, frames or method"
    if hashes is not None and any(data.get(k) != v for k, v in hashes.items()):
        return None, "made for another model, frames or settings (its sha256 of them differ)"
    try:
        checksum_ok = data.get("sha256") == _content_sha256(data)
    except (TypeError, ValueError, RecursionError):
        checksum_ok = False
    if not checksum_ok:
        return None, "checksum mismatch: the file was edited or truncated"
    ranges = data["ranges"]
    if set(ranges) != set(names):
        return None, "its tensors are not the model's"
    out = {}
    for name in names:
        v = ranges[name]
        if not (isinstance(v, list) and len(v) == 2 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            return None, f"range of {name!r} is not two numbers"
        lo, hi = float(v[0]), float(v[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return None, f"range of {name!r} is not finite"
        if lo > hi:
            return None, f"range of {name!r} is inverted ({lo:g} > {hi:g})"
        if max(abs(lo), abs(hi)) > MAX_ABS:
            return None, f"range of {name!r} exceeds {MAX_ABS:g}"
        out[name] = (lo, hi)
    return out, None
