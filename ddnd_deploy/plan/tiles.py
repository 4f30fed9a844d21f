"""The tiled program: per layer, its tile grid, the L1 buffers, and every DMA transfer.

This is the plan that ``emit`` writes and ``budget`` reports: the plan is the program, so
the budget prices exactly what the C runs. Every operand of a layer is seen as a 3-D box ``(c, h, wb)`` (channels, rows,
bytes per row) of its L2 (or L3) tensor. A layer's output is cut into tiles on a grid of
channel chunks x row bands; for each tile every input box follows by its modes:

    c_mode  all    every channel of the operand
            chunk  the tile's channel chunk (depthwise, pools, per-plane ops)
    r_mode  all    every row
            same   the tile's rows
            conv   the tile's rows through a window (stride, pad_t, k_eff): a halo band, with
                   the pads that fall outside the image given to the kernel
            up2    the input rows a bilinear x2 needs for the tile's output rows

A box is one 2-D DMA: ``lines = c1 - c0`` lines of ``rows * wb`` bytes, ``h * wb`` apart in
L2, packed in L1. The C executor (``templates/common/ddnd_tiles.c``) computes the same boxes
with the same integer formulas (``band``, ``up2_band``), so the bytes this module counts per
layer are the bytes the host build's port measures (``tests/test_program.py``).

Parameters (weights, biases, requantization vectors, tables) move into L1 once per layer, or
per channel chunk when the layer's output channels are chunked (rows of per-channel arrays).
L1 holds, per layer: the whole parameters once (``param_whole``: tables and per-layer arrays,
loaded with the first chunk and read by every tile), the chunked ones' rows (two buffers when
chunked), two buffers per operand when the layer has more than one tile, and the per-core
im2col scratch of the fast kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


from ddnd_deploy.errors import DoesNotFit
from ddnd_deploy.intops.spec import ITEMSIZE  # noqa: F401  (the element sizes, one table)

ALIGN = 8


def align(n: int, a: int = ALIGN) -> int:
    return (int(n) + a - 1) // a * a


def _prod(xs) -> int:
    return int(math.prod(int(x) for x in xs))


def band(r0: int, r1: int, stride: int, pad_t: int, keff: int, h: int) -> tuple[int, int, int, int]:
    """Input rows of output rows [r0, r1) through a window: (first row, rows, pad_t, pad_b)."""
    a = r0 * stride - pad_t
    b = (r1 - 1) * stride - pad_t + keff
    lo, hi = max(a, 0), min(b, h)
    return lo, max(hi - lo, 0), lo - a, b - hi


def _taps(o: int, h: int) -> tuple[int, int]:
    """The two input rows output row o of a half-pixel bilinear x2 reads (kernels' taps)."""
    in4 = min(max(2 * o - 1, 0), 4 * (h - 1))
    i1 = in4 // 4
    return i1, min(i1 + 1, h - 1)


def up2_band(r0: int, r1: int, h: int) -> tuple[int, int]:
    """Input rows [first, first + rows) that bilinear x2 output rows [r0, r1) read."""
    lo, hi = _taps(r0, h)[0], _taps(r1 - 1, h)[1] + 1
    return lo, hi - lo


@dataclass
class Operand:
    """One activation operand of a layer as a 3-D box view of its tensor."""

    tensor: str
    c: int
    h: int
    wb: int
    c_mode: str = "all"
    r_mode: str = "same"
    stride: int = 1
    pad_t: int = 0
    keff: int = 1

    def box(self, c0: int, c1: int, r0: int, r1: int) -> tuple[int, int, int, int, int]:
        """(channel first, channels, row first, rows, pad_t) of this operand for a tile."""
        cc0, cc1 = (0, self.c) if self.c_mode == "all" else (c0, c1)
        if self.r_mode == "all":
            return cc0, cc1 - cc0, 0, self.h, 0
        if self.r_mode == "same":
            return cc0, cc1 - cc0, r0, r1 - r0, 0
        if self.r_mode == "up2":
            lo, n = up2_band(r0, r1, self.h)
            return cc0, cc1 - cc0, lo, n, 0
        lo, n, pt, _ = band(r0, r1, self.stride, self.pad_t, self.keff, self.h)
        return cc0, cc1 - cc0, lo, n, pt

    def box_bytes(self, c0, c1, r0, r1) -> int:
        _, nc, _, nr, _ = self.box(c0, c1, r0, r1)
        return nc * nr * self.wb

    def max_bytes(self, cc: int, rr: int, c_total: int, r_total: int) -> int:
        return max(self.box_bytes(c0, min(c0 + cc, c_total), r0, min(r0 + rr, r_total))
                   for c0 in range(0, c_total, cc) for r0 in range(0, r_total, rr))


@dataclass
class LayerTiles:
    """One layer of the program: operands, tile grid, L1 layout and traffic."""

    index: int
    name: str
    op: str
    inputs: list[Operand]
    output: Operand
    c_total: int
    r_total: int
    c_chunk: int = 0
    r_chunk: int = 0
    param_sizes: list = field(default_factory=list)   # (bytes, chunked): bytes per channel if chunked
    chunkable: bool = False         # output channels may be split into chunks
    c_align: int = 1                # channel chunks are multiples of this (or all channels)
    bandable: bool = False          # output rows may be split into bands
    scratch_per_core: int = 0
    alias: bool = False             # a reshape over the same buffer: no work
    variant: int = 0                # which of the op's tilings (OpSpec.tilings) this is
    l1: dict = field(default_factory=dict)   # name -> (offset, bytes)
    l1_bytes: int = 0

    @property
    def n_tiles(self) -> int:
        if self.alias:
            return 0
        return -(-self.c_total // self.c_chunk) * -(-self.r_total // self.r_chunk)

    @property
    def n_chunks(self) -> int:
        return -(-self.c_total // self.c_chunk) if not self.alias else 0

    def tiles(self):
        for c0 in range(0, self.c_total, self.c_chunk):
            for r0 in range(0, self.r_total, self.r_chunk):
                yield c0, min(c0 + self.c_chunk, self.c_total), r0, min(r0 + self.r_chunk, self.r_total)

    def traffic(self) -> dict[str, int]:
        """Bytes per frame L2 -> L1 (activations and parameters) and L1 -> L2."""
        if self.alias:
            return {"l2_to_l1": 0, "l1_to_l2": 0, "param_to_l1": 0}
        act_in = out = 0
        for c0, c1, r0, r1 in self.tiles():
            act_in += sum(op.box_bytes(c0, c1, r0, r1) for op in self.inputs)
            out += self.output.box_bytes(c0, c1, r0, r1)
        # chunked arrays move one chunk at a time; whole ones once, into their own region
        params = sum(b * self.c_total if ch else b for b, ch in self.param_sizes)
        return {"l2_to_l1": act_in, "l1_to_l2": out, "param_to_l1": params}

    def param_buffer_bytes(self, cc: int) -> int:
        """The parameter buffer for a chunk of cc channels: its chunked rows (each array 8-byte aligned)."""
        return sum(align(b * cc) for b, ch in self.param_sizes if ch)

    def whole_param_bytes(self) -> int:
        """The whole parameters' region, loaded once per layer (each array 8-byte aligned)."""
        return sum(align(b) for b, ch in self.param_sizes if not ch)

    def footprint(self, cc: int, rr: int) -> tuple[int, dict]:
        """L1 bytes and layout for chunk sizes (cc, rr)."""
        n_tiles = -(-self.c_total // cc) * -(-self.r_total // rr)
        n_chunks = -(-self.c_total // cc)
        bufs = 2 if n_tiles > 1 else 1
        layout, top = {}, 0

        def put(name, nbytes):
            nonlocal top
            layout[name] = (top, int(nbytes))
            top += align(nbytes)

        put("param_whole", self.whole_param_bytes())
        pbytes = self.param_buffer_bytes(cc)
        for b in range(2 if n_chunks > 1 else 1):
            put(f"param{b}", pbytes)
        for i, op in enumerate(self.inputs):
            nb = op.max_bytes(cc, rr, self.c_total, self.r_total)
            for b in range(bufs):
                put(f"in{i}_{b}", nb)
        nb = self.output.max_bytes(cc, rr, self.c_total, self.r_total)
        for b in range(bufs):
            put(f"out_{b}", nb)
        put("scratch", self.scratch_per_core * 8)       # DDND_SCRATCH_SLOTS (ddnd_tiles.h)
        return top, layout


def choose_tiles(lt: LayerTiles, l1_usable: int) -> None:
    """The fitting (c_chunk, r_chunk) with the fewest tiles, then the least traffic."""
    if lt.alias:
        return
    best = None
    c_cands = sorted({-(-lt.c_total // k) for k in range(1, lt.c_total + 1)}
                     | set(range(lt.c_align, lt.c_total, lt.c_align) if lt.c_align > 1 else ()),
                     reverse=True) \
        if lt.chunkable else [lt.c_total]
    c_cands = [cc for cc in c_cands if cc % lt.c_align == 0 or cc == lt.c_total]
    r_cands = sorted({-(-lt.r_total // k) for k in range(1, lt.r_total + 1)}, reverse=True) \
        if lt.bandable else [lt.r_total]
    for cc in c_cands:
        for rr in r_cands:
            n = -(-lt.c_total // cc) * -(-lt.r_total // rr)
            if best is not None and n > best[0]:
                break
            need, layout = lt.footprint(cc, rr)
            if need <= l1_usable:
                lt.c_chunk, lt.r_chunk = cc, rr
                traffic = sum(lt.traffic().values())
                key = (n, traffic)
                if best is None or key < best[0:2]:
                    best = (n, traffic, cc, rr, need, layout)
                break
    if best is None:
        need, _ = lt.footprint(c_cands[-1], 1 if lt.bandable else lt.r_total)
        raise DoesNotFit(f"L1: layer {lt.name!r} ({lt.op}) needs {need} B for its smallest tile, "
                         f"{need - l1_usable} B over the {l1_usable} B usable")
    _, _, lt.c_chunk, lt.r_chunk, lt.l1_bytes, lt.l1 = best
