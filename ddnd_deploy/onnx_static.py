"""What an ONNX graph fixes statically, read one way: tensor shapes from shape inference and
the values of constant nodes.

The float exporter's clean-up (``export.simplify``), the float IR (``ir.reader``,
``ir.refresh_shapes``, the ``fold_constants`` pass) and the QDQ lowering (``quant.lower``)
all read shapes and fold constants through these functions.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import helper, numpy_helper, shape_inference
from onnx.reference import ReferenceEvaluator

from ddnd_deploy.errors import DDNDError


def infer_shapes(model: onnx.ModelProto, failure: str | None = None, strict: bool = False,
                 data_prop: bool = False) -> onnx.ModelProto:
    """``model`` with ONNX shape inference run; with ``failure``, an inference error becomes the
    one line ``"{failure} (first line of the error)"``."""
    if failure is None:
        return shape_inference.infer_shapes(model, strict_mode=strict, data_prop=data_prop)
    try:
        return shape_inference.infer_shapes(model, strict_mode=strict, data_prop=data_prop)
    except Exception as exc:  # noqa: BLE001 - onnx raises several types
        raise DDNDError(f"{failure} ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None


def value_infos(graph: onnx.GraphProto) -> list[onnx.ValueInfoProto]:
    """Every typed tensor of ``graph``: its inner value_info, then inputs, then outputs."""
    return [*graph.value_info, *graph.input, *graph.output]


def dims(vi: onnx.ValueInfoProto) -> tuple[int, ...]:
    """A tensor's dimensions, -1 for one that is not a number (symbolic or unknown)."""
    return tuple(d.dim_value if d.HasField("dim_value") else -1 for d in vi.type.tensor_type.shape.dim)


def is_static(vi: onnx.ValueInfoProto) -> bool:
    """Whether the tensor has a shape (a scalar's is empty) and every dimension is a number."""
    tt = vi.type.tensor_type
    return tt.HasField("shape") and all(d.HasField("dim_value") for d in tt.shape.dim)


def dtype_name(vi: onnx.ValueInfoProto) -> str:
    """The numpy name of a tensor's element type (``float32``, ``int8``, ...)."""
    return np.dtype(helper.tensor_dtype_to_np_dtype(vi.type.tensor_type.elem_type)).name


def static_shapes(graph: onnx.GraphProto) -> dict[str, tuple[int, ...]]:
    """{tensor: shape} of every tensor of ``graph`` whose shape is fully static."""
    return {vi.name: tuple(int(d) for d in dims(vi)) for vi in value_infos(graph) if is_static(vi)}


def shape_slice(shape, start: int = 0, end: int | None = None) -> np.ndarray:
    """The value of ``Shape(start, end)`` of a tensor of static ``shape`` (int64)."""
    return np.array(shape, dtype=np.int64)[start:end]


def evaluate_node(node: onnx.NodeProto, consts: dict[str, np.ndarray], opset_import) -> list[np.ndarray]:
    """The outputs of ``node`` whose every input is in ``consts``, by ONNX's reference evaluator."""
    ins = list(dict.fromkeys(i for i in node.input if i))
    graph = helper.make_graph(
        [node], "fold", [], [helper.make_tensor_value_info(o, onnx.TensorProto.UNDEFINED, None) for o in node.output],
        [numpy_helper.from_array(np.asarray(consts[i]), i) for i in ins])
    model = helper.make_model(graph, opset_imports=list(opset_import))
    return [np.asarray(v) for v in ReferenceEvaluator(model).run(None, {})]
