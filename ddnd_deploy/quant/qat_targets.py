"""The activation scales that quantization-aware fine-tuning fakes, and where they act.

``activation_targets(model, cfg, calib_frames)`` exports the PyTorch DepthNet, quantizes it with
the default calibration (``qdq_bytes``) and finds, by value on a calibration frame, the module
call whose output each quantized tensor is: what ``train.qat.prepare_qat`` hooks. It lives on
the ONNX side of the layout (train and nn know no ONNX); ``ddnd-deploy train --qat`` hands it
to the trainer.
"""

from __future__ import annotations

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from ddnd_deploy.data.frames import frame_to_input
from ddnd_deploy.export.onnx_export import onnx_bytes
from ddnd_deploy.ir import load_graph, to_onnx
from ddnd_deploy.ortsession import ort_session
from ddnd_deploy.quant.api import qdq_bytes


def qdq_activation_params(qdq_model) -> dict[str, tuple[float, int, int, int]]:
    """{tensor: (scale, zero point, qmin, qmax)} of every QuantizeLinear in a QDQ model."""
    inits = {i.name: numpy_helper.to_array(i) for i in qdq_model.graph.initializer}
    out = {}
    for n in qdq_model.graph.node:
        if n.op_type != "QuantizeLinear":
            continue
        zp = inits[n.input[2]]
        info = np.iinfo(zp.dtype)
        name = n.output[0][: -len("_q")] if n.output[0].endswith("_q") else n.output[0]
        out[name] = (float(inits[n.input[1]]), int(zp), int(info.min), int(info.max))
    return out


def _match_modules(model, float_onnx: bytes, frame: np.ndarray, tensors: list[str]):
    """{(module name, call index): tensor} for module outputs equal (up to layout) to ONNX tensors."""
    graph = load_graph(float_onnx)
    names = [t for t in tensors if t in graph.tensors and t not in graph.inputs]
    x = frame_to_input(frame)
    values = dict(zip(names, ort_session(to_onnx(graph, extra_outputs=names).SerializeToString())
                      .run(names, {graph.inputs[0]: x})))
    calls: dict[str, list] = {}
    hooks = []
    for mname, mod in model.named_modules():
        if mname == "":
            continue

        def hook(m, args, out, mname=mname):
            if isinstance(out, torch.Tensor):
                calls.setdefault(mname, []).append(out.detach().double().flatten().sort().values.numpy())
        hooks.append(mod.register_forward_hook(hook))
    with torch.no_grad():
        model(torch.from_numpy(x))
    for h in hooks:
        h.remove()
    by_size: dict[int, list] = {}
    for mname, outs in calls.items():
        for i, v in enumerate(outs):
            by_size.setdefault(v.size, []).append((mname, i, v))
    match = {}
    for t in names:
        ref = np.sort(np.asarray(values[t], np.float64).ravel())
        tol = 1e-4 * (np.abs(ref).max() + 1e-6)
        for mname, i, v in by_size.get(ref.size, []):
            if (mname, i) not in match and np.abs(v - ref).max() <= tol:
                match[(mname, i)] = t
                break
    return match


def activation_targets(model, cfg, calib_frames: np.ndarray) -> tuple[dict, dict]:
    """(params, match) for ``train.qat.prepare_qat`` (see the module docstring)."""
    was_training = model.training
    model.eval()
    float_onnx = onnx_bytes(model, cfg)
    data, _ = qdq_bytes(onnx.load_from_string(float_onnx), calib_frames, use_cache=False)
    params = qdq_activation_params(onnx.load_from_string(data))
    match = _match_modules(model, float_onnx, calib_frames[0], [t for t in params if t != "image"])
    model.train(was_training)
    return params, match
