"""``quantize_model``: float ONNX + calibration frames -> QDQ ONNX (the library side of ``quantize``)."""

from __future__ import annotations

import hashlib
import time
from collections import Counter
from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper

from ddnd_deploy.data.frames import load_frames
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.fileio import write_bytes
from ddnd_deploy.ir import load_graph, to_onnx
from ddnd_deploy.ir.ops import check_rounding_support
from ddnd_deploy.quant.calibrate import calibrate, input_affine_ranges, ort_session, quantized_tensors
from ddnd_deploy.quant.input_norm import norm_from_meta, normalised_model
from ddnd_deploy.quant.lower import ROUNDING_KEY
from ddnd_deploy.quant.mixed import auto_int16 as choose_int16
from ddnd_deploy.quant.qdq import choose_qparams, quantize_weight, read_qparams, window_tensors, write_qdq
from ddnd_deploy.quant.rounding_cache import cache_file as rounding_cache_file
from ddnd_deploy.quant.rounding_cache import (read_rounding, rounding_agrees, rounding_key, rounding_warning,
                                             upstream_qparams, write_rounding)
from ddnd_deploy.quant.settings import DEFAULT, NEAREST, QuantizeSettings
from ddnd_deploy.quant.weight_rounding import improve_rounding, stderr_log, weight_axis, weighted_nodes

# The defaults of ``QuantizeSettings`` (quant/settings.py), as measured:
# - method mixed: minmax on the outputs and Sigmoid inputs, percentile 99.99 elsewhere, int8 scales
#   snapped to 1/n. On held-out real frames it beat ONNX Runtime's quantize_static (MinMax) on
#   abs_rel and disparity SQNR for trained students.
# - int16_head: the input of the Sigmoid that makes the first output (disp_0) in int16: on
#   held-out real frames the distilled student's oracle abs_rel went 0.0103 -> 0.0094 and SQNR
#   37.95 -> 38.72 dB (the sigmoid's slope turns one int8 logit step into about three disparity
#   steps). Its 65536-entry table is kept as its <= 255 steps (kernels.lut_steps): 510 bytes.
# - exact_input: the encoder's input normalisation (x - 0.45) / 0.225 on the input's exact grid,
#   range and unsnapped scale (s_in * 1/0.225): lossless. Held-out frames: oracle abs_rel
#   0.00938 -> 0.00901 (calib/ 0.00835 -> 0.00828, the 24 oakd-indoor frames 0.00869 -> 0.00853).
# - act_window 1024: GELU/ELU inputs made by a Conv or MatMul at int16 on a grid that puts the
#   activation's non-constant span on about 1024 codes (quant/qdq.window_qparams); the lowering
#   fuses the window of the table into the producing layer, so no int16 tensor is stored.
# - adaround (300 steps a layer, seed 0: deterministic; about 1.5 minutes for the student at
#   128x160 on 2 cores). With the windows above, held-out oracle abs_rel 0.00763 -> 0.00642.
#   ``qdq_bytes`` itself takes ``NEAREST`` (nearest rounding) unless told: the library's
#   building block.


def _input_channels(model: onnx.ModelProto) -> int:
    """C of the float model's 1xCxHxW image input (1 when the file does not say)."""
    inits = {i.name for i in model.graph.initializer}
    x = next((i for i in model.graph.input if i.name not in inits), None)
    dims = x.type.tensor_type.shape.dim if x is not None else []
    return int(dims[1].dim_value) if len(dims) == 4 and dims[1].HasField("dim_value") else 1


def head_sigmoid_input(graph) -> str | None:
    """The input tensor of the Sigmoid that produces the graph's first output, if there is one."""
    node = graph.producer(graph.outputs[0]) if graph.outputs else None
    return node.inputs[0] if node is not None and node.op == "Sigmoid" else None


def default_output(float_onnx) -> Path:
    """``MODEL.onnx`` -> ``MODEL.int8.onnx`` beside it."""
    p = Path(float_onnx)
    return p.with_name(p.name[: -len(".onnx")] + ".int8.onnx" if p.name.endswith(".onnx") else p.name + ".int8.onnx")


def qdq_bytes(float_onnx, frames: np.ndarray, settings: QuantizeSettings = NEAREST, *, cache_dir=None,
              use_cache: bool = True, progress: bool = False, extra_meta: dict | None = None,
              plan_cost=None) -> tuple[bytes, dict]:
    """Calibrate on ``frames`` (N x H x W uint8, already model-sized) with ``settings`` and
    return (QDQ bytes, info). ``settings.limit`` is the loader's (``quantize_model``), not used here.

    The settings land in the file's ``ddnd.quant.*`` metadata, the rounding as ``ddnd.rounding``
    (the one ``lower_qdq`` uses for the model unless told otherwise). ``auto_int16`` keeps at
    int16 the tensors that buy the most disparity error per byte within its budget
    (``quant.mixed``; its report is ``info["auto_int16"]``), priced by ``plan_cost``
    (``pricing.plan_cost(target)``, which quant does not import). ``exact_input`` gives the
    per-channel affine map of the input (its normalisation) the whole input range and an
    unsnapped scale (``calibrate.input_affine_ranges``). ``act_window``: GELU/ELU inputs at int16
    on ``act_window`` codes of the activation's span (``qdq.window_qparams``), fused as table
    windows by the lowering; 0 keeps them int8. ``adaround``: the weights' rounding learned
    (quant/weight_rounding.py, cached under its inputs: quant/rounding_cache.py); the scheme and
    the file's layout stay the same.
    """
    s = settings
    norm = s.input_norm
    source = Path(float_onnx).read_bytes() if not isinstance(float_onnx, (bytes, onnx.ModelProto)) else b""
    if norm is not None:        # the normalisation's nodes in front of the model (quant/input_norm.py)
        proto = float_onnx if isinstance(float_onnx, onnx.ModelProto) else \
            onnx.load_from_string(float_onnx if isinstance(float_onnx, bytes) else source)
        channels = _input_channels(proto)
        norm = norm.for_channels(channels)
        float_onnx = normalised_model(proto, norm)
    graph = load_graph(float_onnx)
    check_rounding_support(graph, s.rounding)
    head = head_sigmoid_input(graph) if s.int16_head else None
    int16 = s.int16 + ((head,) if head and head not in s.int16 else ())
    log = stderr_log if progress else None
    # the input's normalisation keeps the input's exact grid (lossless; calibrate.input_affine_ranges)
    affine = input_affine_ranges(graph) if s.exact_input else {}
    affine = {t: rng for t, rng in affine.items() if t not in int16}
    ranges, info = calibrate(graph, frames, s.method, s.percentile, s.symmetric, cache_dir, use_cache, progress)
    ranges = {**ranges, **affine}
    exact = tuple(sorted(affine))
    mixed = None
    if s.auto_int16 is not None:
        if plan_cost is None:
            raise DDNDError("--auto-int16 needs the target's plan cost (pricing.plan_cost)")
        chosen, mixed = choose_int16(graph, ranges, frames, s.auto_int16, plan_cost, int16, s.symmetric, s.snap,
                                     s.auto_frames, progress=progress, measure=s.auto_measure, pricing=s.auto_pricing,
                                     exact=exact, act_window=s.act_window)
        int16 = int16 + tuple(chosen)
    qparams = choose_qparams(graph, ranges, s.symmetric, tuple(int16), s.snap, exact=exact, act_window=s.act_window)
    windowed = window_tensors(graph, qparams, int16)
    weights, rinfo, rounding_cached = None, {}, False
    if s.adaround:
        # cached under its inputs (quant/rounding_cache.py)
        if use_cache:
            key = rounding_key(to_onnx(graph).SerializeToString(deterministic=True), frames,
                               upstream_qparams(graph, qparams), s.adaround_iters, s.seed)
            path = rounding_cache_file(cache_dir, key)
            nodes = weighted_nodes(graph)
            hit = read_rounding(path, key, {n.name: graph.params[n.inputs[1]].shape for n in nodes},
                                {n.name: (graph.params[n.inputs[1]], weight_axis(n)) for n in nodes})
            if hit is not None:
                why = rounding_agrees(graph, lambda w: write_qdq(graph, qparams, None, w), hit[0], frames)
                if why is None:
                    (weights, rinfo), rounding_cached = hit, True
                else:
                    rounding_warning(path, why)
        if weights is None:
            weights, rinfo = improve_rounding(graph, frames, lambda w: write_qdq(graph, qparams, None, w),
                                              s.adaround_iters, s.seed, log)
            if use_cache:
                write_rounding(path, key, weights, rinfo)
    meta = {
        "ddnd.quant.scheme": "sq8",
        "ddnd.quant.method": s.method,
        "ddnd.quant.percentile": f"{s.percentile:g}" if s.uses_percentile else "",
        "ddnd.quant.symmetric": str(bool(s.symmetric)).lower(),
        "ddnd.quant.snap": str(bool(s.snap)).lower(),
        "ddnd.quant.exact_input": ",".join(sorted(affine)),
        "ddnd.quant.int16": ",".join(int16),
        "ddnd.quant.act_window": f"{int(s.act_window)}:{len(windowed)}" if s.act_window else "0",
        "ddnd.quant.calib_frames": str(len(frames)),
        **({"ddnd.quant.auto_int16": str(int(s.auto_int16))} if s.auto_int16 is not None else {}),
        "ddnd.quant.source_sha256": hashlib.sha256(source).hexdigest() if source else "",
        ROUNDING_KEY: s.rounding,
        **({"ddnd.quant.weight_rounding": f"adaround;iters={s.adaround_iters};seed={s.seed}"} if s.adaround else {}),
        **(norm.meta() if norm is not None else {}),
        **(extra_meta or {}),
    }
    model = write_qdq(graph, qparams, meta, weights)
    data = model.SerializeToString(deterministic=True)
    try:
        onnx.checker.check_model(model)
    except onnx.checker.ValidationError as exc:
        raise DDNDError(f"the QDQ model fails the ONNX checker ({str(exc).splitlines()[0]})") from None
    ort_session(data)  # ONNX Runtime must load what we write
    dtypes = Counter(p.dtype for p in qparams.values())
    info.update({
        "float_ops": graph.op_counts(),
        "qdq_ops": dict(sorted(Counter(n.op_type for n in model.graph.node).items())),
        "tensors_quantized": len(qparams),
        "activation_dtypes": dict(sorted(dtypes.items())),
        "int16": list(int16),
        "act_window": int(s.act_window),
        "act_window_tensors": windowed,
        "parameters": graph.param_count(),
        "passes": graph.meta.get("ddnd.passes", ""),
        "weight_rounding": rinfo,
        "weight_rounding_cached": rounding_cached,
    })
    if mixed is not None:
        info["auto_int16"] = mixed
    return data, info


def qdq_like(float_onnx, qdq: onnx.ModelProto) -> bytes:
    """``float_onnx`` quantized with the scales and zero points of ``qdq``, a QDQ file this writer
    made of the same network (at another input size, say): every activation gets the QParams
    of its namesake, weights and biases are quantized as ``write_qdq`` always does them, but a
    weight that ``qdq`` rounds otherwise (AdaRound's learned up/down rounding: within one step
    of nearest, on the same grid) keeps ``qdq``'s integers: rounding does not depend on the
    input size.

    Given the float model ``qdq`` was made from, this reproduces ``qdq`` byte for byte.
    """
    meta = {p.key: p.value for p in qdq.metadata_props}
    if meta.get("ddnd.quant.scheme") != "sq8":
        raise DDNDError("the QDQ model was not written by ddnd-deploy's quantizer (no ddnd.quant.scheme sq8 "
                        "metadata): quantize the float model at the size you want instead")
    known = read_qparams(qdq)
    norm = norm_from_meta(meta)
    if not isinstance(float_onnx, (bytes, onnx.ModelProto)):
        float_onnx = Path(float_onnx).read_bytes()
    source = float_onnx
    if norm is not None:        # the same normalisation in front (quant/input_norm.py)
        proto = float_onnx if isinstance(float_onnx, onnx.ModelProto) else onnx.load_from_string(float_onnx)
        float_onnx = normalised_model(proto, norm)
    graph = load_graph(float_onnx)
    names = quantized_tensors(graph)
    missing = [n for n in names if n not in known]
    if missing:
        raise DDNDError(f"the QDQ model has no scale for activation {missing[0]!r} of the float model "
                        f"({len(missing)} missing): they are not the same network")
    quant_meta = {k: v for k, v in meta.items() if k.startswith("ddnd.quant.") or k == ROUNDING_KEY}
    if isinstance(source, bytes):
        quant_meta["ddnd.quant.source_sha256"] = hashlib.sha256(source).hexdigest()
    model = write_qdq(graph, {n: known[n] for n in names}, quant_meta, rounded_weights(graph, qdq))
    return model.SerializeToString(deterministic=True)


def rounded_weights(graph, qdq: onnx.ModelProto) -> dict[str, np.ndarray]:
    """{node name: int8 weights} of ``qdq`` for the weighted nodes of ``graph`` whose stored weights
    differ from nearest rounding by at most one step (the learned rounding of AdaRound). A weight
    further off is left to nearest rounding, so a model that is not ``graph``'s still differs."""
    stored = {i.name: i for i in qdq.graph.initializer}
    out = {}
    for node in weighted_nodes(graph):
        init = stored.get(f"{node.name}/weight_q")
        if init is None:
            continue
        q = numpy_helper.to_array(init)
        nearest, _ = quantize_weight(graph.params[node.inputs[1]], weight_axis(node))
        if q.dtype == np.int8 and q.shape == nearest.shape and not np.array_equal(q, nearest) \
                and int(np.abs(q.astype(np.int16) - nearest.astype(np.int16)).max(initial=0)) <= 1:
            out[node.name] = q
    return out


def quantize_model(float_onnx, calib_src, out=None, settings: QuantizeSettings = DEFAULT, *, cache_dir=None,
                   use_cache: bool = True, progress: bool = True, plan_cost=None) -> dict:
    """Quantize ``float_onnx`` with ``settings`` (``quantize``'s defaults unless told) on frames
    from ``calib_src`` (at most ``settings.limit``) and write the QDQ ONNX atomically to ``out``.

    Returns a summary: output path, the settings that shape the file, frames, op counts of the
    float IR and of the QDQ file, tensors quantized, whether the calibration cache answered, and
    the wall time in seconds.
    """
    start = time.perf_counter()
    out = Path(out) if out else default_output(float_onnx)
    if Path(out).resolve() == Path(float_onnx).resolve():
        raise DDNDError(f"{out}: the output would overwrite the float model; choose another -o")
    graph = load_graph(float_onnx)
    check_rounding_support(graph, settings.rounding)
    _, channels, height, width = graph.tensors[graph.inputs[0]].shape
    frames, names = load_frames(calib_src, height, width, limit=settings.limit, channels=channels)
    data, info = qdq_bytes(float_onnx, frames, settings, cache_dir=cache_dir, use_cache=use_cache, progress=progress,
                           plan_cost=plan_cost)
    write_bytes(out, data)
    return {
        "output": str(out),
        "model": str(float_onnx),
        "method": settings.method,
        "percentile": settings.percentile if settings.uses_percentile else None,
        "symmetric": settings.symmetric,
        "snap": settings.snap,
        "exact_input": settings.exact_input,
        "rounding": settings.rounding,
        "input_normalisation": (None if settings.input_norm is None else
                                settings.input_norm.for_channels(channels).describe()),
        "frames": len(names),
        "input": [1, channels, height, width],
        "bytes": len(data),
        "seconds": round(time.perf_counter() - start, 3),
        **info,
    }
