"""Cycles of the im2col convolution kernel (conv2d, pointwise) of one tiled layer, tile by tile.

The kernel (``ddnd_conv2d_*_body`` in ddnd_kernels_fast.h) cuts each tile's output pixels into
pairs and gives every core a run of pairs (``ddnd_split``; where the pairs do not divide among
the cores and the tile has 8 channels or more, every core the same run and a share of the
channels of one of the pairs left over), or, when the tile has fewer pairs
than cores, one unit a core: two pixels of a row whose 3x3 windows lie inside the image, else
one pixel (``ddnd_conv_units``; with more units than cores, or another kernel, a run of single
pixels). A lone pixel takes a pair's dot products. A tile takes as long as the busiest core,
and the layer is the sum of its tiles; of the units the busiest is a lone pixel across the edge
where there is one (its checked im2col costs more than a pair's inside, by the fitted costs),
else a pair. For each of its pixels that core

- builds the pixel's im2col column of ``k_pad`` bytes (K = cin kh kw rounded up to KALIGN):
  a window inside the image by an unrolled copy, one that crosses the image's edge (zero or
  reflected padding) by a checked walk, byte by byte;
- takes the dot products with the chunk's output channels: blocks of 4 channels by
  ``pv.sdotsp.b`` (the MAC rate of the class), the chunk's last ``channels % 4`` one at a time;
- requantizes and stores one value per channel.

So a channel-chunked layer builds every column once per chunk, and a tile of few pixels
leaves cores idle. The work is counted in MAC-equivalents of a core, with the weights of the
profile's ``[compute.im2col_cost]`` (GVSoC-fitted, see targets/gap8.toml), and taken at the
core's MAC rate ``mac_per_cycle / cores``. Without that table the class's MACs at its
throughput are the estimate (``latency.compute_cycles``).
"""

from __future__ import annotations

import math

KALIGN = 16            # DDND_KALIGN of ddnd_dot.h: im2col columns are padded to a multiple
COST_KEYS = ("im2col_byte", "border_byte", "tail_mac", "output")


def _inside(o: int, stride: int, pad: int, span: int, size: int) -> bool:
    """Whether output position o's window (span input positions) lies inside 0 .. size - 1."""
    return o * stride - pad >= 0 and o * stride - pad + span - 1 < size


def _units(r0: int, r1: int, wo: int, sh: int, sw: int, pads, hi: int, wi: int) -> list[tuple[int, bool]]:
    """ddnd_conv_units' units of output rows r0 .. r1 of a 3x3 convolution, in raster order:
    (pixels, whether its windows lie inside the image)."""
    units = []
    for oy in range(r0, r1):
        row_in = _inside(oy, sh, pads[0], 3, hi)
        ox = 0
        while ox < wo:
            if row_in and ox + 1 < wo and _inside(ox, sw, pads[1], 3, wi) and _inside(ox + 1, sw, pads[1], 3, wi):
                units.append((2, True))
                ox += 2
            else:
                units.append((1, row_in and _inside(ox, sw, pads[1], 3, wi)))
                ox += 1
    return units


def im2col_work(node, tensors, tiles, cores: int) -> dict[str, float] | None:
    """The busiest core's work over the layer's tiles: MACs in 4-channel blocks, the other
    MACs, im2col bytes inside and across the edge, outputs. None for another kernel."""
    w = node.params.get("weight")
    if node.op not in ("conv2d", "pointwise") or w is None or w.ndim != 4 or tiles.alias:
        return None
    a = node.attrs
    if node.op == "conv2d" and a.get("groups", 1) != 1:
        return None
    cout, cin, kh, kw = (int(d) for d in w.shape)
    k = cin * kh * kw
    k_pad = -(-k // KALIGN) * KALIGN
    x, y = tensors[node.inputs[0]], tensors[node.outputs[0]]
    hi, wi = int(x.shape[2]), int(x.shape[3])
    wo = int(y.shape[3])
    if node.op == "conv2d":
        (sh, sw), (dh, dw), pads = a["stride"], a.get("dilation", (1, 1)), a["pads"]
    else:
        (sh, sw), (dh, dw), pads = (1, 1), (1, 1), (0, 0, 0, 0)
    cols_in = sum(_inside(o, sw, pads[1], dw * (kw - 1) + 1, wi) for o in range(wo))
    work = dict.fromkeys(("macs", *COST_KEYS), 0.0)
    pairable = node.op == "conv2d" and (kh, kw, dh, dw) == (3, 3, 1, 1) and sw <= 2
    for c0, c1, r0, r1 in tiles.tiles():
        px = (r1 - r0) * wo
        rows_in = sum(_inside(o, sh, pads[0], dh * (kh - 1) + 1, hi) for o in range(r0, r1))
        edge = 1.0 - rows_in * cols_in / px
        ch = c1 - c0
        pairs = math.ceil(px / 2)
        units = _units(r0, r1, wo, sh, sw, pads, hi, wi) if pairable and pairs < cores else None
        if pairs >= cores and pairs % cores and ch >= 8:
            # a run of pairs a core, and a share of the channels of one left-over pair: the
            # busiest helps the smallest group, taking its ceiling share of the 4-channel blocks
            # and the channels past them
            full, rest = divmod(pairs, cores)
            n = 2 * full + 2
            segments = [(2 * full, 2 * full, ch), (2, 2, min(ch, 4 * math.ceil(ch // 4 / (cores // rest)) + ch % 4))]
        else:
            if pairs >= cores:                  # runs of pairs: the busiest core's pixels
                n = n_dot = min(2 * math.ceil(pairs / cores), px)
            elif units is not None and len(units) <= cores:   # one unit a core
                n_dot = 2
                if any(size == 1 and not inside for size, inside in units):
                    n, edge = 1, 1.0            # a lone pixel across the edge
                elif any(size == 2 for size, _ in units):
                    n, edge = 2, 0.0            # a pair inside
                else:
                    n, edge = 1, 0.0
            else:                               # single pixels; a lone one takes a pair's dot products
                n = math.ceil(px / cores)
                n_dot = 2 * math.ceil(n / 2)
            segments = [(n_dot, n, ch)]
        for dots, outs, chans in segments:      # (pixels' dot products, outputs, channels)
            blocks = chans // 4 * 4
            work["macs"] += dots * k_pad * blocks
            work["tail_mac"] += dots * k_pad * (chans - blocks)
            work["output"] += outs * chans
        work["im2col_byte"] += n * (1.0 - edge) * k_pad
        work["border_byte"] += n * edge * k
    return work


def im2col_cycles(work: dict[str, float], cost: dict[str, float], mac_per_cycle: float, cores: int) -> int:
    """Cycles of that work: MAC-equivalents at the core's share of the class's MAC rate."""
    mac_eq = work["macs"] + sum(cost.get(key, 0.0) * work[key] for key in COST_KEYS)
    return math.ceil(mac_eq * cores / mac_per_cycle)
