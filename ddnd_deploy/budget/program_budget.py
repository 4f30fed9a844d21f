"""The budget of the tiled program ``emit`` writes: its L1 tiles, DMA traffic, placement and the
latency of its schedule.

Per layer, from the program (plan/program.py, made once per run): the cluster DMA moves the tiles'
input boxes and parameters L2 -> L1 and the output boxes L1 -> L2, double-buffered, so
``max(compute, dma)`` plus the per-tile and per-layer overheads; parameters placed in L3 come
through the L2 staging buffer by HyperRAM reads, each started when the one before it is taken,
so that a read's time adds only where the compute before it does not cover it. compute is the
layer's MACs (or output elements) at the profile's throughput of its class; for the im2col
convolutions (conv2d, pointwise) the busiest core's work tile by tile (budget/conv_cost.py).
"""

from __future__ import annotations

import math
from pathlib import Path

from ddnd_deploy.budget.codesize import code_size_estimate, code_size_from_elf
from ddnd_deploy.budget.conv_cost import im2col_cycles, im2col_work
from ddnd_deploy.budget.latency import compute_cycles, cycles_to_ms, fps, roofline_cycles
from ddnd_deploy.plan.layers import layers_from_intgraph, param_bytes
from ddnd_deploy.plan.program import check_fits, l2_use
from ddnd_deploy.targets.elf import linked_memory


def tile_dict(lt) -> dict:
    """A layer's tile grid as the report shows it."""
    if lt.alias:
        return {"dims": {}, "label": "view", "n_tiles": 0, "l1_bytes": 0}
    return {"dims": {"c": lt.c_chunk, "rows": lt.r_chunk}, "label": f"c{lt.c_chunk}xr{lt.r_chunk}",
            "n_tiles": lt.n_tiles, "l1_bytes": lt.l1_bytes, "grid": [lt.c_total, lt.r_total]}


def l3_wait_cycles(tl, comp: int, before: int, profile) -> tuple[int, int]:
    """The cycles the layer waits for its L3 reads, and the compute since its last read.

    The reads form one stream (ddnd_tiles.c): each starts when the one before it is taken, so
    the first read of a channel chunk runs while the cores compute what came before it (the
    previous chunk, or the layers since the previous read: ``before`` cycles), and the other
    reads of the chunk, taken one after another, are waited for in full."""
    lt = tl.tiles
    l3 = [p for p in tl.params if p.where == "L3"]
    if not l3 or lt.alias:
        return 0, before + comp
    per_chunk = comp / max(lt.n_chunks, 1)
    wait, hide = 0, before
    for chunk, c0 in enumerate(range(0, lt.c_total, lt.c_chunk)):
        nc = min(lt.c_chunk, lt.c_total - c0)
        times = [math.ceil((p.nbytes // lt.c_total * nc if p.chunked else p.nbytes) / profile.l3_bytes_per_cycle)
                 + profile.l3_latency_cycles for p in l3 if p.chunked or chunk < 2]
        if times:
            wait += max(times[0] - int(hide), 0) + sum(times[1:])
            hide = 0
        hide += per_chunk
    return wait, int(hide)


def layer_latency(layer, g, tl, tr: dict, profile, before: int = 0) -> dict:
    """Cycles of one layer of the program (``tr``: its traffic) and their parts; ``before``: the
    compute cycles since the program's last L3 read (l3_wait_cycles), which the result carries
    on as "since_l3"."""
    lt = tl.tiles
    if lt.alias:
        return {"compute": 0, "dma": 0, "l3": 0, "overhead": 0, "total": 0, "bound": "-", "since_l3": before}
    work = im2col_work(tl.node, g.tensors, lt, profile.cores) if profile.im2col_cost else None
    comp = compute_cycles(layer, g, profile) if work is None else \
        im2col_cycles(work, profile.im2col_cost, profile.macs_per_cycle(layer.kind), profile.cores)
    dma = math.ceil((tr["l2_to_l1"] + tr["l1_to_l2"] + tr["param_to_l1"]) / profile.l2_l1_bytes_per_cycle)
    l3, since = l3_wait_cycles(tl, max(comp, dma), before, profile)
    overhead = lt.n_tiles * profile.tile_cycles + profile.layer_cycles
    return {"compute": comp, "dma": dma, "l3": l3, "overhead": overhead,
            "total": max(comp, dma) + l3 + overhead, "bound": "compute" if comp >= dma else "dma",
            "since_l3": since}


def program_budget(graph, profile, prog, elf: str | None = None, gap8_elf: str | None = None) -> dict:
    """The budget of ``graph`` (an IntGraph) as the tiled program ``prog`` on ``profile`` (the
    program plan/program.py made for them). Raises DoesNotFit (exit 3) when L2
    or L3 cannot hold it."""
    g = layers_from_intgraph(graph)
    code = code_size_from_elf(elf) if elf else code_size_estimate(g)
    rows, total = [], 0
    traffic = {"l3_to_l2": 0, "l2_to_l1": 0, "l1_to_l2": 0}
    since_l3 = 0
    for layer, tl in zip(g.layers, prog.layers):
        lt = tl.tiles
        tr = lt.traffic()
        cyc = layer_latency(layer, g, tl, tr, profile, since_l3)
        since_l3 = cyc.pop("since_l3")
        back, out_l3 = prog.spill_bytes(lt.index) if prog.spills else (0, 0)
        if back or out_l3:      # spilled activations, moved between layers (blocking)
            moves = sum(math.ceil(b / profile.l3_bytes_per_cycle) + profile.l3_latency_cycles
                        for b in (back, out_l3) if b)
            cyc["l3"] += moves
            cyc["total"] += moves
        res_in, res_out, requests = prog.resident_moves(lt.index)
        if requests:            # boxes of activations held in L3, moved tile by tile (blocking)
            moves = math.ceil((res_in + res_out) / profile.l3_bytes_per_cycle) + requests * profile.l3_latency_cycles
            cyc["l3"] += moves
            cyc["total"] += moves
            back, out_l3 = back + res_in, out_l3 + res_out
        if out_l3:
            traffic["l2_to_l3"] = traffic.get("l2_to_l3", 0) + out_l3
        total += cyc["total"]
        l3b = tl.param_frame_bytes("L3") + back
        traffic["l3_to_l2"] += l3b
        traffic["l2_to_l1"] += tr["l2_to_l1"] + tr["param_to_l1"]
        traffic["l1_to_l2"] += tr["l1_to_l2"]
        out = g.tensors[layer.outputs[0]]
        w_where = {p.where for p in tl.params}
        rows.append({
            "name": layer.name, "op": layer.op, "kind": layer.kind, "output_shape": list(out.shape),
            "macs": layer.macs, "weight_bytes": layer.int8_bytes, "float32_bytes": layer.float32_bytes,
            "activation_bytes": sum(g.tensors[x].nbytes for x in (*layer.inputs, *layer.outputs)),
            "placement": {"weights": "/".join(sorted(w_where)) if w_where else "-",
                          "activations": "L3" if requests else "L2"},
            "tile": tile_dict(lt), "l3_bytes": l3b,
            "traffic": {"l3_to_l2": l3b, "l2_to_l1": tr["l2_to_l1"] + tr["param_to_l1"], "l1_to_l2": tr["l1_to_l2"],
                        **({"l2_to_l3": out_l3} if out_l3 else {})},
            "cycles": cyc,
        })
    use = l2_use(prog, profile, None if code["estimated"] else code["text"])
    weights_l2, weights_l3, reserved, l2_used = use.weights, prog.l3_bytes, use.reserved, use.used
    plan = prog.plan
    budget = {
        "target": profile.name,
        "target_source": profile.name,
        "model": graph.meta.get("model", ""),
        "layer_source": "integer graph (lower_qdq), tiled program (emit)"
                        + (f"; QDQ model: {graph.meta['derived_from']}" if graph.meta.get("derived_from") else ""),
        "input": [int(d) for d in graph.tensors[graph.inputs[0]].shape[-2:]],
        "input_channels": int(graph.tensors[graph.inputs[0]].shape[1]),
        "input_bytes": int(graph.tensors[graph.inputs[0]].nbytes),
        "fits": True,
        "param_bytes": param_bytes(g),
        "macs": g.macs,
        "peak_activation_bytes": plan.lower_bound_bytes,
        "arena_bytes": prog.arena_bytes,
        "memory": {"planner": plan.strategy, "alignment": plan.alignment, "arena_bytes": prog.arena_bytes,
                   "naive_bytes": plan.naive_bytes, "lower_bound_bytes": plan.lower_bound_bytes,
                   "peak_layer": plan.peak_layer, "peak_step": plan.peak_step,
                   "inplace_or_view": len(plan.aliases), "camera_offset": prog.camera_offset},
        "l2_used_bytes": l2_used,
        "l2": {"size": profile.l2_size, "reserved": reserved, "usable": profile.l2_size - sum(reserved.values()),
               "weights": weights_l2, "arena": prog.arena_bytes, "staging": prog.staging_bytes,
               "bounce": prog.bounce_bytes,
               "free": profile.l2_size - l2_used, "kind": "estimate"},
        "l3_bytes": weights_l3,
        "l3": {"size": profile.l3_size, "weights": weights_l3, "activations": prog.l3_act_bytes,
               "weights_layers": [tl.node.name for tl in prog.layers if any(p.where == "L3" for p in tl.params)],
               "activation_tensors": [sp.tensor for sp in prog.spills or ()],
               "resident_tensors": sorted(prog.resident or ()),
               "traffic_bytes_per_inference": traffic["l3_to_l2"] + traffic.get("l2_to_l3", 0)},
        "l1": {"size": profile.l1_size, "usable": profile.l1_usable, "max_tile_bytes": prog.l1_bytes,
               "tiles": sum(tl.tiles.n_tiles for tl in prog.layers)},
        "traffic": traffic,
        "latency": {"cycles": total, "ms": round(cycles_to_ms(total, profile), 3),
                    "fps": round(fps(total, profile), 3), "roofline_cycles": roofline_cycles(g, profile),
                    "roofline_fps": round(fps(roofline_cycles(g, profile), profile), 3),
                    "cluster_hz": profile.cluster_hz, "kind": "estimate"},
        "code_size": code,
        "layers": rows,
        "plan": plan.to_dict(),
        "l3_plan": None,
    }
    if gap8_elf:                          # what the linked application really takes
        linked = {"elf": Path(gap8_elf).name, **linked_memory(gap8_elf, profile, prog.l1_bytes)}
        budget["l2"]["elf"] = linked
        budget["l1"]["elf"] = {"static_bytes": linked["l1_static_bytes"], "block_bytes": prog.l1_bytes,
                               "stacks_bytes": linked["l1_stacks_bytes"], "free": linked["l1_free_bytes"]}
        # the linked image is the truth: its static L2 and the runtime heap beside it are what is
        # used (the figure emit's link check gives), the rest is free
        budget["l2"]["kind"] = "linked"
        budget["l2_used_bytes"] = linked["l2_used_bytes"]
        budget["l2"]["free"] = linked["l2_free_bytes"]
    check_fits(prog, profile, l2_used)
    return budget
