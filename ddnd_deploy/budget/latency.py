"""The latency model's arithmetic: a layer's compute cycles at the profile's throughput, the
compute roofline, cycles as milliseconds and frames per second (the program's per-layer
latency, with its DMA and L3 reads, is budget/program_budget.py).

compute: MAC kernels take macs / (MAC per cycle of their class), plus output elements x the
class's cycles per output where the profile gives them (``[compute.output_cycles]``); the others
take output elements / (elements per cycle of their op); which table and key is the op spec's
``throughput``.
"""

from __future__ import annotations

import math

from ddnd_deploy.plan.layers import Layer, LayerGraph
from ddnd_deploy.intops.registry import spec_of


def compute_cycles(layer: Layer, g: LayerGraph, profile) -> int:
    """Cycles of the kernel's arithmetic alone at the profile's throughput."""
    if layer.is_alias:
        return 0
    table, key = spec_of(layer.op, f"budget: layer {layer.name!r}: ").throughput_of(layer.kind)
    out_elems = sum(g.tensors[t].numel for t in layer.outputs)
    if table == "mac_per_cycle" and layer.macs > 0:
        return math.ceil(layer.macs / profile.macs_per_cycle(key) + out_elems * profile.cycles_per_output(key))
    if layer.kind == "pool" and layer.conv is not None:
        out_elems *= layer.conv.kh * layer.conv.kw / 9.0        # the avgpool figure is for 3x3 windows
    return math.ceil(out_elems / profile.elems_per_cycle(layer.op if table == "mac_per_cycle" else key))


def roofline_cycles(g: LayerGraph, profile) -> int:
    """All MACs at the profile's peak MAC/cycle: the compute roofline."""
    return math.ceil(g.macs / profile.peak_mac_per_cycle)


def cycles_to_ms(cycles: int, profile) -> float:
    return cycles / profile.cluster_hz * 1000.0


def fps(cycles: int, profile) -> float:
    return profile.cluster_hz / cycles if cycles else 0.0
