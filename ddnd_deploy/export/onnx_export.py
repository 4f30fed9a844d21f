"""PyTorch DepthNet -> float ONNX with static shapes, checked and parity-tested."""

from __future__ import annotations

import io
import json
import warnings

import numpy as np
import onnx
import torch
from torch import nn

from ddnd_deploy.config import ModelConfig
from ddnd_deploy.errors import CheckFailed, DDNDError
from ddnd_deploy.export.fold import fold_batchnorm
from ddnd_deploy.export.simplify import simplify
from ddnd_deploy.fileio import write_bytes
from ddnd_deploy.nn.encoder import MEAN, STD
from ddnd_deploy.ortsession import ort_session

OUTPUTS = ("disp_0", "disp_1", "disp_2")


class _ExportWrapper(nn.Module):
    def __init__(self, model, n_outputs):
        super().__init__()
        self.model = model
        self.n_outputs = n_outputs

    def forward(self, image):
        return tuple(self.model(image)[: self.n_outputs])


def onnx_bytes(model: nn.Module, cfg: ModelConfig, opset: int = 17, outputs=OUTPUTS) -> bytes:
    """Serialise ``model`` at ``cfg``'s input size; BN folded, positional encodings constant."""
    outputs = tuple(outputs)
    if outputs not in (OUTPUTS, OUTPUTS[:1]):
        raise DDNDError(f"outputs must be all of {OUTPUTS} or disp_0 alone, got {outputs}")
    if not 13 <= opset <= 22:
        raise DDNDError(f"opset {opset} is not supported: use 13 to 22 (17 is the default)")
    cfg.check_input_size(cfg.height, cfg.width)
    folded = fold_batchnorm(model)
    folded.freeze_positional(cfg.height, cfg.width)
    wrapper = _ExportWrapper(folded, len(outputs)).eval()
    dummy = torch.zeros(1, cfg.in_chans, cfg.height, cfg.width)
    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            wrapper,
            (dummy,),
            buf,
            input_names=["image"],
            output_names=list(outputs),
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
        )
    proto = simplify(onnx.load_from_string(buf.getvalue()))
    proto.producer_name = "ddnd-deploy"
    proto.doc_string = f"DDND depth network ({cfg.preset}), float32, input image in [0, 1]"
    meta = {
        "ddnd.preset": cfg.preset,
        "ddnd.input_size": f"{cfg.height}x{cfg.width}",
        "ddnd.in_chans": str(cfg.in_chans),
        "ddnd.input_range": "[0, 1] (pixel / 255)",
        "ddnd.normalisation": f"(x - {MEAN}) / {STD}, inside the graph",
        "ddnd.outputs": ",".join(outputs),
        "ddnd.config": _config_json(cfg),
    }
    del proto.metadata_props[:]
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(proto, full_check=True)
    return proto.SerializeToString(deterministic=True)


def _config_json(cfg: ModelConfig) -> str:
    return json.dumps(cfg.to_dict(), sort_keys=True, separators=(",", ":"))


def parity(model: nn.Module, model_bytes: bytes, inputs: list[np.ndarray]) -> float:
    """Max abs difference between PyTorch and ONNX Runtime over all outputs and inputs."""
    sess = ort_session(model_bytes)
    names = [o.name for o in sess.get_outputs()]
    worst = 0.0
    model = model.eval()
    with torch.no_grad():
        for x in inputs:
            ref = model(torch.from_numpy(x))
            got = sess.run(names, {"image": x})
            for r, g in zip(ref, got):
                worst = max(worst, float(np.max(np.abs(r.numpy() - g))))
    return worst


def export_onnx(
    model: nn.Module,
    cfg: ModelConfig,
    out_path,
    opset: int = 17,
    outputs=OUTPUTS,
    parity_frames: list[np.ndarray] | None = None,
    tolerance: float = 1e-5,
    seed: int = 0,
) -> dict:
    """Export, check parity against PyTorch on random (and given real) frames, then write atomically.

    ``parity_frames`` are float32 1 x C x H x W arrays in [0, 1]. Returns a summary dict;
    raises CheckFailed (nothing written) when parity exceeds ``tolerance``.
    """
    data = onnx_bytes(model, cfg, opset, outputs)
    rng = np.random.default_rng(seed)
    randoms = [rng.random((1, cfg.in_chans, cfg.height, cfg.width), dtype=np.float32) for _ in range(2)]
    report = {"random_max_abs": parity(model, data, randoms)}
    if parity_frames:
        report["real_max_abs"] = parity(model, data, parity_frames)
    worst = max(report.values())
    if not np.isfinite(worst) or worst > tolerance:
        raise CheckFailed(
            f"ONNX Runtime differs from PyTorch by {worst:.3g} (> {tolerance:g}) max abs; nothing written"
        )
    write_bytes(out_path, data)
    proto = onnx.load_from_string(data)
    ops: dict[str, int] = {}
    for n in proto.graph.node:
        ops[n.op_type] = ops.get(n.op_type, 0) + 1
    return {
        "path": str(out_path),
        "preset": cfg.preset,
        "input": [1, cfg.in_chans, cfg.height, cfg.width],
        "outputs": list(outputs),
        "opset": opset,
        "bytes": len(data),
        "parity": report,
        "ops": dict(sorted(ops.items())),
    }
