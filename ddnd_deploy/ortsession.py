"""One way to open an ONNX Runtime CPU session: quiet logs, fixed threads, one clear error line."""

from __future__ import annotations

from pathlib import Path

from ddnd_deploy.errors import DDNDError


def ort_session(model, threads: int = 1, optimize: bool = True, int8_kernels: bool = False):
    """An InferenceSession on ``model`` (bytes or a path).

    ``int8_kernels`` lets ORT run every int8 DQ -> op -> Q unit as its integer kernel: by default
    ORT on x86 keeps some of them (here: convs whose input has another reader) in float between
    DQ and Q; ``session.qdqisint8allowed`` makes it fuse them into QLinearConv.
    """
    import onnxruntime as ort  # here, not at the top: about a second to load, and only sessions need it

    opts = ort.SessionOptions()
    if int8_kernels:
        opts.add_session_config_entry("session.qdqisint8allowed", "1")
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    if not optimize:
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    data = model if isinstance(model, bytes) else Path(model).read_bytes()
    where = "the model" if isinstance(model, bytes) else str(model)
    try:
        return ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise DDNDError(f"ONNX Runtime cannot load {where}: {str(exc).splitlines()[0][:200]}") from None
