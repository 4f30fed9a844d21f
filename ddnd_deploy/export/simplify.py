"""Graph clean-up after torch.onnx.export: fold constant subgraphs, drop Identity and dead nodes.

The exporter leaves shape arithmetic behind (Shape/Gather/ConstantOfShape/Slice
chains feeding Pad and Reshape, Identity copies of weights). With static shapes all
of it is constant; folding it leaves only the network's real operators.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import numpy_helper

from ddnd_deploy.onnx_static import evaluate_node, infer_shapes, shape_slice, static_shapes


def _constant_value(node) -> np.ndarray:
    return numpy_helper.to_array(node.attribute[0].t) if node.attribute[0].name == "value" else None


def simplify(model: onnx.ModelProto) -> onnx.ModelProto:
    """Return ``model`` with constant nodes folded into initializers and identities removed."""
    g = model.graph
    shapes = static_shapes(infer_shapes(model).graph)
    consts: dict[str, np.ndarray] = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    graph_outputs = {o.name for o in g.output}
    rename: dict[str, str] = {}
    kept = []
    for node in g.node:
        inputs = [rename.get(i, i) for i in node.input]
        del node.input[:]
        node.input.extend(inputs)
        if node.op_type == "Constant" and _constant_value(node) is not None:
            consts[node.output[0]] = _constant_value(node)
            continue
        if node.op_type == "Identity" and node.output[0] not in graph_outputs:
            rename[node.output[0]] = node.input[0]
            continue
        if node.op_type == "Shape" and node.input[0] in shapes and len(node.attribute) == 0:
            consts[node.output[0]] = shape_slice(shapes[node.input[0]])
            continue
        if all(i == "" or i in consts for i in node.input) and node.op_type not in ("RandomNormal", "RandomUniform"):
            for name, value in zip(node.output, evaluate_node(node, consts, model.opset_import)):
                consts[name] = value
            continue
        kept.append(node)
    # Dead-code elimination from the graph outputs backwards.
    needed = set(graph_outputs)
    live = []
    for node in reversed(kept):
        if any(o in needed for o in node.output):
            live.append(node)
            needed.update(i for i in node.input if i)
    live.reverse()
    del g.node[:]
    g.node.extend(live)
    del g.initializer[:]
    g.initializer.extend(numpy_helper.from_array(consts[k], k) for k in sorted(consts) if k in needed)
    del g.value_info[:]
    return model
