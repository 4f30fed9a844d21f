"""The integer graph: what lowering produces and what the oracle, budget and emit read.

Every activation tensor is an integer tensor with one scale and zero point (real value =
``scale * (q - zero_point)``). Every node's op has one spec in the registry
(``intops/registry.py``; the classes are in ``intops/ops/``: conv.py, matmul.py, elementwise.py,
rowwise.py, movement.py) that says which numpy kernel of ``intops/kernels.py`` computes it, which
C entry points (``ddnd_`` + the kernel's name, with _s8_y8 / _b8 / _gap8 / fast forms) and with
which arguments, its budget class, the lowering handlers that make it and its test cases; its
constant integer arrays (weights, biases, multipliers, shifts, LUTs) are in ``params``, its
plain-integer settings in ``attrs``. The registry is the list of ops; tests/test_spec_kernels.py
checks that the table below documents each of them.

Ops (``IntNode.op``), their inputs, params and attrs (zero points and qmin/qmax come from
the TensorInfo of the input/output tensors; see kernels.py for the arithmetic):

=============  =====================================================================
conv2d         [x]; params weight int8 (Cout,Cin/g,kh,kw), bias int32 (Cout), multiplier,
               shift int32 (Cout); attrs stride, dilation, pads (t,l,b,r), groups, kernel_shape;
               conv2d, dwconv2d, pointwise and matmul: attrs clamp (lo, hi) of a fused Relu/Clip,
               the saturation range of the output codes narrowed to it
dwconv2d       as conv2d with groups == Cin == Cout (weight (C,1,kh,kw))
pointwise      1x1 conv2d, stride 1, no pads (weight (Cout,Cin,1,1))
matmul         [a] with params weight int8 (K,N), bias int32 (N), multiplier/shift (N)
               -> kernels.matmul; or [a, b] (activation x activation), multiplier/shift (1)
               -> kernels.matmul_act
lut            [x]; params lut (256 entries for 8-bit x, 65536 for int16 x; dtype of the
               output) indexed by x - in_min; attrs in_min
lut_steps      [x] (int16); params thresholds (sorted, <= 255): y = y0 + #{thresholds <= x},
               a monotone 65536-entry table kept as its steps; attrs y0
lut_interp     [x] (int16 -> int16); params knots int32: an int16-output 65536-entry table (a
               Sigmoid to an int16 disp_0) as linear interpolation between knots 2^shift
               codes apart, within 1 LSB of it (kernels.table_interp; exact under ort);
               attrs in_min, span, shift, qmin, qmax
add            [a, b] or [a] + params const (broadcast) with attrs const_zp. ort: params
               multiplier (2: float32 mantissas of s_a/s_y, s_b/s_y), shift (3: a_shift,
               b_shift, right), fixed (1): ORT's float32 QLinearAdd, emulated in integers.
               gap8, two 8-bit operands: multiplier (1: the slope of a), shift (1: n), table
               (int32 per code of b, from attrs b_min) with attrs ort_mismatch: ORT's
               QLinearAdd tabulated (kernels.add_table_gap8); else multiplier (2:
               round(2^n s_a/s_y), round(2^n s_b/s_y)), shift (1: n) (kernels.add_gap8)
mul            as add, with one multiplier/shift for s_a*s_b/s_y (both roundings)
concat         [x0, x1, ...]; attrs axis; params multiplier/shift per input. ort: an 8-bit
               input on another scale first goes through a "lut" node (ORT's float32
               Q(DQ(x))); gap8: concat requantizes it itself
upsample2x     [x]; bilinear x2, half-pixel. ort: in_mant, out_mant, exp (1): float32
               emulation (in_table int64 with attrs in_min: ELU values before the Resize).
               gap8: multiplier/shift (1) of s_x / (16 s_y) (in_table int32, on its own scale)
upsample_bilinear  [x]; attrs scale (sh, sw) other than (2, 2): bilinear x sh, x sw, half-pixel.
               gap8: multiplier/shift (1) of s_x / (4 sh sw s_y) (in_table int32 as upsample2x).
               ort (power-of-two scales): in_mant, out_mant, exp (1) as upsample2x, weights
               k / (4 sh sw)
upsample_nearest  [x]; attrs scale (sh, sw): nearest x sh, x sw (codes copied; the output keeps
               x's type, scale and zero point)
slice          [x]; attrs axis (1..3), start, end: x[start:end] on that axis (codes copied)
zero_insert    [x]; attrs stride (sh, sw), pads (t,l,b,r), value: sh - 1 rows and sw - 1 columns of
               value (x's zero-point code) between x's pixels and borders of it (a ConvTranspose's
               input to the stride-1 conv2d after it; codes kept: x's type, scale and zero point)
depth_to_space  [x]; attrs block (sh, sw): channel (ry * sw + rx) * C + c to pixel (ry, rx) of
               each block of channel c (ONNX DepthToSpace, DCR), cropped to the output's W (a
               ConvTranspose's sub-pixel phases interleaved; codes kept)
pad_reflect    [x]; attrs pads (t,l,b,r)
avgpool        [x]; attrs kernel_shape, stride, pads, count_include_pad; multiplier/shift
maxpool        [x]; attrs kernel_shape, stride, pads (padded taps ignored); the output keeps
               x's type, scale and zero point (no arithmetic)
layernorm      [x]; last axis; attrs axis. ort, a DQ -> LayerNormalization -> Q of C >= 8
               (always, from a QDQ file): attrs form "f32"; params gamma, beta (C), scales
               (3: s_x, s_y, epsilon), all int32 bit patterns of float32: ORT's float32
               DQ, LayerNorm (MLAS AVX2 kernel) and Q emulated (kernels.layernorm_f32).
               ort otherwise: attrs eps_q; params gamma int32 (2^shift gamma / s_y), beta
               int32 (2^16 beta / s_y), shift (1). gap8: attrs eps_q, q; gamma int32
               (2^(32+shift-q) gamma / s_y), beta int32 (2^shift beta / s_y), shift (1)
softmax        [x]; last axis; params exp_lut int32 (Q20), multiplier/shift; attrs axis
l2norm         [x]; last axis; params multiplier/shift; attrs axis, eps_q
transpose      [x]; attrs perm
reshape        [x]; attrs shape (also Squeeze/Unsqueeze/Flatten)
gather         [x]; attrs axis, indices, keep_axis (constant-index Gather)
requant        [x]; params multiplier/shift (1): change scale/zero point/dtype
=============  =====================================================================

Fusions (quant/fold_tables.py) add to conv2d, pointwise, dwconv2d and weight matmul nodes that
take the int8 fast kernels: params out_lut (int8, indexed by v - mid_qmin) with attrs
mid_zero_point, mid_dtype, mid_qmin, mid_qmax (the activation table applied in the output stage:
the layer requantizes into [mid_qmin, mid_qmax], the int8 range, or for an int16 pre-activation
the window outside which the table is constant, and stores the table's entry), and attrs
pad_mode "reflect" (a conv2d that reads its reflection pad itself).

``IntGraph.rounding`` says how every requantization rounds (fixedpoint.py): "gap8" (32-bit,
the default) or "ort" (ONNX Runtime's float32 rounding, bit-exact with its integer kernels). It is
chosen by the lowering (``lower_qdq(..., rounding=)``); ops that exist in both forms take the
parameters listed above for their mode, and the C is emitted for that mode.

Tensor names are the float model's tensor names (the input of each QuantizeLinear), so a
float intermediate and its integer version share a name; graph outputs keep the float
model's output names (disp_0, ...); the graph input is the uint8 image.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ddnd_deploy.intops.fixedpoint import DEFAULT_ROUNDING, check_rounding

DTYPES = {"int8": np.int8, "uint8": np.uint8, "int16": np.int16, "int32": np.int32}



def dtype_range(dtype: str) -> tuple[int, int]:
    """The (min, max) integer range of a tensor dtype name."""
    info = np.iinfo(DTYPES[dtype])
    return int(info.min), int(info.max)


@dataclass(frozen=True)
class TensorInfo:
    """An integer activation tensor: real value = scale * (q - zero_point)."""

    name: str
    shape: tuple[int, ...]
    dtype: str
    scale: float
    zero_point: int

    @property
    def numel(self) -> int:
        n = 1
        for d in self.shape:
            n *= int(d)
        return n

    @property
    def nbytes(self) -> int:
        return self.numel * np.dtype(DTYPES[self.dtype]).itemsize


@dataclass
class IntNode:
    """One integer kernel call: ``op`` names the function in kernels.py."""

    name: str
    op: str
    inputs: list[str]
    outputs: list[str]
    attrs: dict = field(default_factory=dict)
    params: dict[str, np.ndarray] = field(default_factory=dict)
    macs: int = 0

    @property
    def param_bytes(self) -> int:
        return int(sum(np.asarray(p).nbytes for p in self.params.values()))


@dataclass
class IntGraph:
    """Integer nodes in execution order plus every activation tensor's quantization."""

    nodes: list[IntNode]
    tensors: dict[str, TensorInfo]
    inputs: list[str]
    outputs: list[str]
    meta: dict = field(default_factory=dict)
    rounding: str = DEFAULT_ROUNDING

    def __post_init__(self):
        check_rounding(self.rounding)

    @property
    def param_bytes(self) -> int:
        return sum(n.param_bytes for n in self.nodes)

    @property
    def macs(self) -> int:
        return sum(n.macs for n in self.nodes)

    def op_counts(self) -> dict[str, int]:
        """How many nodes of each op the graph has."""
        counts: dict[str, int] = {}
        for n in self.nodes:
            counts[n.op] = counts.get(n.op, 0) + 1
        return counts

    def producer(self, tensor: str) -> IntNode | None:
        """The node writing ``tensor`` (None for a graph input)."""
        for n in self.nodes:
            if tensor in n.outputs:
                return n
        return None
