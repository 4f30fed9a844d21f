"""What an integer op spec is: its numpy kernel as the oracle calls it, its C entry points and their
argument fields, its budget class and throughput key, its tile geometry, the lowering handlers that
make it, and a generator of test cases, and the check of the ONNX nodes the lowering turns into it
(``onnx_rules``, applied by ir/lowerable.py when a model is loaded).

The tile geometry is what emit/tiled.py asks of a node: ``operands`` (its inputs and output as box
views ``Box``, the output's channel and row totals, whether its channels chunk and its rows band;
``flat_operands`` / ``FlatTiles`` for runs of elements), ``tile_node`` (the node on one tile: its
shapes, pads and per-channel parameters cut to the tile; a ``TileView`` says which), whether its
output is its input's buffer (``output_aliases``) and, for an op whose tile call is not one
``c_call`` per tile geometry, its own C of a tile (``tiled_body``: upsample2x). The defaults are
one tile holding the whole layer, the generic calls, no alias. ``per_element`` tells
quant/fold_tables.py which nodes it may tabulate. One ``OpSpec`` subclass per op lives in
``intops/ops/``; ``registry`` collects them.

A spec is one numeric form of its op: ``rounding`` says which (``gap8``, the base class's, or
``ort``). An op whose ort form has other kernels or parameters (add, upsample2x, layernorm,
softmax, l2norm) has a subclass that overrides what differs (``AddOrt``, ...); for every other op
the registry derives the ort spec, the same body with ``rounding = "ort"``, which it hands to the
numpy kernels' requantization. ``registry.spec_of(op, rounding=graph.rounding)`` picks the form
once, at lookup: no body asks which rounding it runs in.

A C entry point (``CKernel``) is written as its C prototype, the one in ddnd_kernels.h or
ddnd_kernels_fast.h (a test checks that they agree); its fields are the parameters in order,
each with its C type and where its value comes from:

- ``out``: the output buffer (in the tiled program ``t->out``);
- ``scratch``: the core's scratch buffer (``t->scratch + core * scratch_bytes``);
- ``inputs``: the array of every input's pointer (``t->in[0..]``);
- ``arg``: a value the spec's ``c_values`` gives for the node: an ``int``, an ``In(i)`` (input i's
  buffer), a ``Const`` (a constant array, placed by the emitter) or ``NULL``;
- ``core`` and ``n_cores`` close the list of every kernel that splits its work over the cores.

``c_call(node, graph, ctx)`` returns the entry point and the values of its ``arg`` fields; the
emitter (emit/calls.py, emit/abi.py) only walks the fields, so no argument order is spelled out
anywhere but in the prototype. ``ctx`` is the emitter's constants interface: the spec asks it for
a per-core scratch (``need_scratch``), channel alignment (``align_channels``) and reads
``plain_rows``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.intgraph import IntGraph, IntNode, TensorInfo, dtype_range

TILE_SOURCES = {"y": "out", "scratch": "scratch", "xs": "inputs"}
ITEMSIZE = {"int8": 1, "uint8": 1, "int16": 2, "int32": 4}


@dataclass(frozen=True)
class Field:
    """One parameter of a C entry point: name, C type, where its value comes from."""

    name: str
    ctype: str
    src: str = "arg"        # arg | out | scratch | inputs | core | n_cores

    @property
    def is_pointer(self) -> bool:
        return "*" in self.ctype


def _parse_prototype(proto: str) -> tuple[str, tuple[Field, ...]]:
    m = re.fullmatch(r"\s*(?:void\s+)?(\w+)\s*\((.*)\)\s*;?\s*", proto, flags=re.S)
    if m is None:
        raise DDNDError(f"not a C prototype: {proto!r}")
    fields = []
    for p in m.group(2).split(","):
        p = " ".join(p.split())
        pm = re.fullmatch(r"(.*?)(\w+)(\[\d+\])?", p)
        ctype, pname = pm.group(1).strip(), pm.group(2)
        if pm.group(3):
            ctype += " *"
        ctype = re.sub(r"\s*\*\s*", " *", ctype).replace("* const", "*const").strip()
        src = pname if pname in ("core", "n_cores") else TILE_SOURCES.get(pname, "arg")
        fields.append(Field(pname, ctype, src))
    return m.group(1), tuple(fields)


@dataclass(frozen=True)
class CKernel:
    """A C entry point: name and fields (its prototype)."""

    name: str
    fields: tuple[Field, ...]

    @classmethod
    def of(cls, proto: str) -> "CKernel":
        return cls(*_parse_prototype(proto))

    @property
    def split(self) -> bool:
        """Whether it takes (core, n_cores) and computes one core's share."""
        return bool(self.fields) and self.fields[-1].src == "n_cores"

    @property
    def args(self) -> tuple[Field, ...]:
        return tuple(f for f in self.fields if f.src == "arg")


@dataclass(frozen=True)
class In:
    """The buffer of the node's input i."""

    index: int


@dataclass
class Const:
    """A constant array argument: its key among the layer's parameters, values and element type."""

    key: str
    array: np.ndarray
    dtype: str = "int32"
    note: str = ""


NULL = None


@dataclass
class CCall:
    """One kernel call of a node: the entry point and the values of its ``arg`` fields."""

    kernel: CKernel
    values: dict


@dataclass
class Case:
    """A generated test case: a one-node graph and its input arrays (by tensor name)."""

    name: str
    graph: IntGraph
    inputs: dict = field(default_factory=dict)

    @property
    def node(self) -> IntNode:
        return self.graph.nodes[0]


@dataclass(frozen=True)
class Box:
    """One operand of a tiled layer as a 3-D box view ``(c, h, wb)`` of its tensor (channels, rows,
    bytes per row) and how a tile's box follows (the fields of plan/tiles.Operand, which
    documents the modes)."""

    tensor: str
    c: int
    h: int
    wb: int
    c_mode: str = "all"     # all | chunk
    r_mode: str = "same"    # all | same | conv | up2
    stride: int = 1
    pad_t: int = 0
    keff: int = 1


@dataclass
class Geometry:
    """A node's tiling: its inputs and output as boxes, the output's channel and row totals, and
    whether its channels may be chunked and its rows banded."""

    inputs: list
    output: Box
    c_total: int
    r_total: int
    chunkable: bool
    bandable: bool
    scratch: int = 0        # bytes of per-core scratch the tiling itself needs (beyond the kernel's)


@dataclass
class TileView:
    """One tile of a layer as ``OpSpec.tile_node`` sees it: output channels [c0, c1) and rows
    [r0, r1), the layer's input operands (boxes, with their modes), each input's box for the tile
    (channel first, channels, row first, rows, pad_t) and the layer's channel and row totals."""

    c0: int
    c1: int
    r0: int
    r1: int
    inputs: list
    boxes: list
    c_total: int
    r_total: int
    variant: int = 0        # which of the op's tilings (``OpSpec.tilings``) the layer has

    @property
    def nc(self) -> int:
        return self.c1 - self.c0

    @property
    def nr(self) -> int:
        return self.r1 - self.r0


class OpSpec:
    """The base of every op spec (one subclass per op, in ``intops/ops/``)."""

    op: str = ""
    rounding: str = "gap8"           # the numeric form of this spec (the module docstring)
    kind: str = "elementwise"        # the budget's kernel class (plan/layers.py)
    lowered_by: tuple[str, ...] = ()  # the lowering's handlers (quant Builder methods) emitting it
    in_place: bool = False           # its kernel may write over its one input (element i read before written)
    view: bool = False               # its output is always its input's buffer: no kernel runs (reshape)
    kernels: tuple[CKernel, ...] = ()  # every C entry point of the op
    # what the lowering supports of the ONNX ops that become this op: ONNX op -> (check of a node
    # view returning what is wrong or None, what is supported); ir/lowerable.py applies them
    onnx_rules: dict = {}
    # the checks of this form's kernels that the other rounding does not make: ONNX op -> check of
    # a node view returning what is wrong or None (ir/lowerable.py applies them where the rounding
    # is known: ``quantize --rounding``, ``lower_qdq``)
    rounding_rules: dict = {}

    @property
    def throughput(self) -> tuple[str, str]:
        """The target profile's key of this op's throughput: (table, key); table
        ``mac_per_cycle`` (MACs per cycle of a kernel class) or ``elements_per_cycle`` (output
        elements per cycle of an op, the profile's ``default`` where it has no entry)."""
        return ("elements_per_cycle", self.op)

    def throughput_of(self, kind: str) -> tuple[str, str]:
        """``throughput`` for a node whose budget class (``layer_kind``) is ``kind``: a MAC op's
        key is the node's class (a 1x1 conv2d is priced as pointwise)."""
        table, key = self.throughput
        return (table, kind) if table == "mac_per_cycle" else (table, key)

    def layer_kind(self, node: IntNode) -> str:
        return self.kind

    def operands(self, node: IntNode, graph: IntGraph) -> Geometry:
        """The node's tiling (emit/tiled.py): by default one tile holding the whole layer."""
        t = graph.tensors
        ins = [Box(nm, 1, 1, t[nm].nbytes, "all", "all") for nm in node.inputs]
        return Geometry(ins, Box(node.outputs[0], 1, 1, t[node.outputs[0]].nbytes, "all", "same"), 1, 1, False, False)

    def tilings(self, node: IntNode, graph: IntGraph) -> list[Geometry]:
        """The node's tilings in the planner's order of preference: ``operands`` first, then
        tilings along other (free) axes whose smallest tile is smaller, for a layer whose
        ``operands`` tile does not fit L1 (plan/tiled.py tries them in turn; ``tile_node`` and
        ``tiled_body`` are told which by ``TileView.variant``)."""
        return [self.operands(node, graph)]

    def tile_node(self, node: IntNode, graph: IntGraph, tile: TileView) -> tuple[dict, dict, list, TensorInfo]:
        """(attrs, params, input tensor infos, output tensor info) of the node on one tile: its
        shapes, pads and sliced per-channel parameters (the C call of the tile is ``c_call`` of
        a node so made). By default the node's own (the whole layer)."""
        t = graph.tensors
        return dict(node.attrs), dict(node.params), [t[n] for n in node.inputs], t[node.outputs[0]]

    def tiled_body(self, node: IntNode, graph: IntGraph, param_at: dict, variant: int = 0) -> str | None:
        """The C statement of a tile's compute function where the op writes it itself (on
        ``const ddnd_tile_t *t``, ``core``, ``n_cores``; ``param_at``: parameter key -> the C of its
        address in L1, a ``const uint8_t *`` into ``t->par`` or ``t->whole``; ``variant``: the layer's
        tiling, ``tilings``), or None: emit/tiled.py calls ``c_call`` of ``tile_node`` for every
        tile geometry (the default)."""
        return None

    def per_element(self, node: IntNode) -> bool:
        """Whether each output element is a function of the same-position element of input 0
        alone (given one input and an output of its shape), so that quant/fold_tables.py may
        tabulate the node over the input's values."""
        return False

    def output_aliases(self, node: IntNode, aliases: dict) -> bool:
        """Whether the node writes nothing: its output shares its input's buffer (``aliases``:
        tensor -> the root of its buffer, from the memory plan)."""
        return False

    def run(self, node: IntNode, graph: IntGraph, env: dict) -> np.ndarray:
        """The node's output from its numpy kernel (the oracle's call)."""
        raise NotImplementedError

    def c_call(self, node: IntNode, graph: IntGraph, ctx) -> CCall:
        """The C entry point and argument values of the node."""
        raise DDNDError(f"emit: node {node.name!r} has op {self.op!r}, which has no C kernel")

    def cases(self, rng: np.random.Generator) -> list[Case]:
        """Test cases for the C kernels against the numpy kernel (shapes, types, zero points),
        graphs in this spec's rounding."""
        return []

    def kernel(self, name: str) -> CKernel:
        for k in self.kernels:
            if k.name == name:
                return k
        raise DDNDError(f"op {self.op!r} has no C entry point {name!r}")

    def call(self, name: str, **values) -> CCall:
        k = self.kernel(name)
        missing = {f.name for f in k.args} - set(values)
        extra = set(values) - {f.name for f in k.args}
        if missing or extra:
            raise DDNDError(f"{name}: values missing {sorted(missing)}, unknown {sorted(extra)}")
        return CCall(k, values)


# ---- helpers the specs share -------------------------------------------------------------------

def qrange(graph: IntGraph, node: IntNode) -> tuple[int, int]:
    """The saturation range of the node's output codes: its dtype's, narrowed by a fused clamp
    (``clamp``: (lowest, highest) code, a Relu or Clip that the layer applies to its output)."""
    lo, hi = dtype_range(graph.tensors[node.outputs[0]].dtype)
    clamp = node.attrs.get("clamp")
    if clamp is not None:
        lo, hi = max(lo, int(clamp[0])), min(hi, int(clamp[1]))
    return lo, hi


def first(arr) -> int:
    """The first value of a parameter array, as a Python int."""
    return int(np.asarray(arr).reshape(-1)[0])


def per(arr, n: int) -> np.ndarray:
    """A per-channel int32 parameter of length n (a single value is repeated)."""
    a = np.asarray(arr).reshape(-1)
    return np.broadcast_to(a, (n,)).astype(np.int32) if a.size in (1, n) else a.astype(np.int32)


def prod(shape) -> int:
    n = 1
    for d in shape:
        n *= int(d)
    return n


DTYPE_CODE = {"int8": 0, "uint8": 1, "int16": 2, "int32": 3}   # DDND_INT8 ... of ddnd_kernels.h
C_DTYPE = {"int8": "DDND_INT8", "uint8": "DDND_UINT8", "int16": "DDND_INT16", "int32": "DDND_INT32"}


def c_int(v: int) -> str:
    """An integer literal valid in C99 for any int64 (INT32_MIN / INT64_MIN spelled safely)."""
    v = int(v)
    if v == -(1 << 63):
        return "INT64_MIN"
    if v < -(1 << 31) or v >= (1 << 31):
        return f"INT64_C({v})"
    if v == -(1 << 31):
        return "INT32_MIN"
    return str(v)


def rand(rng, shape, dtype) -> np.ndarray:
    lo, hi = dtype_range(dtype)
    return rng.integers(lo, hi + 1, size=shape).astype(dtype)


def one_node_graph(op: str, inputs: list[TensorInfo], output: TensorInfo, attrs=None, params=None,
                   rounding: str = "gap8") -> IntGraph:
    """A graph of one node reading ``inputs`` and writing ``output``."""
    node = IntNode(op, op, [t.name for t in inputs], [output.name], dict(attrs or {}), dict(params or {}))
    tensors = {t.name: t for t in [*inputs, output]}
    return IntGraph([node], tensors, [inputs[0].name], [output.name], rounding=rounding)


def flat_operands(node: IntNode, graph: IntGraph) -> Geometry:
    """Every input and the output as one row of n elements, tiled in runs of elements."""
    t = graph.tensors
    y = t[node.outputs[0]]
    n = y.numel
    return Geometry([Box(nm, 1, n, ITEMSIZE[t[nm].dtype]) for nm in node.inputs],
                    Box(node.outputs[0], 1, n, ITEMSIZE[y.dtype]), 1, n, False, True)


def flat_tile(node: IntNode, graph: IntGraph, tile: TileView) -> tuple[dict, dict, list, TensorInfo]:
    """The tile of ``flat_operands``: every tensor a run of ``tile.nr`` elements (when banded)."""
    t = graph.tensors
    attrs, params, xs, y = dict(node.attrs), dict(node.params), [t[n] for n in node.inputs], t[node.outputs[0]]
    if tile.r_total > 1:
        xs, y = [replace(x, shape=(tile.nr,)) for x in xs], replace(y, shape=(tile.nr,))
    return attrs, params, xs, y


class FlatTiles:
    """Mixin of the ops tiled as flat runs of elements (``flat_operands``)."""

    def operands(self, node, graph):
        return flat_operands(node, graph)

    def tile_node(self, node, graph, tile):
        return flat_tile(node, graph, tile)


def tensor(name, shape, dtype, zp, scale=0.05) -> TensorInfo:
    return TensorInfo(name, tuple(int(d) for d in shape), dtype, float(scale), int(zp))
