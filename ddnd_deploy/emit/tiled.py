"""The C of the tiled program's layers (``layer_source``): the program's plan is plan/tiled.py.

The C of a layer is a ``static const ddnd_layer_t`` (ddnd_tiles.h) and a
compute function that calls the layer's kernel on one tile's L1 buffers: one call per distinct
tile geometry, its values those of the op spec's ``c_call`` on a copy of the node whose shapes,
pads and parameters are the tile's, passed as one ``static const`` parameter struct to the
kernel's generated wrapper (emit/abi.py: ``ddnd_<kernel>_run(&L012_a0, t, core, n_cores)``). Every core runs the compute function on the tile and the kernel
computes that core's share of the tile's output (ddnd_tiles.c then waits for all cores at a
barrier before the tile goes back to L2). An op whose spec writes its tile's C itself
(``OpSpec.tiled_body``, upsample2x) has that body instead.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass, replace

import numpy as np

from ddnd_deploy.emit.abi import LocalArr, ParAt, WholeAt, args_initializer
from ddnd_deploy.emit.carray import CTYPES, c_int
from ddnd_deploy.emit.cnames import c_comment
from ddnd_deploy.intops.calls import placed, spec_call
from ddnd_deploy.intops.registry import spec_of
from ddnd_deploy.intops.spec import TileView
from ddnd_deploy.plan.tiled import Param, TiledLayer
from ddnd_deploy.plan.tiles import LayerTiles, Operand

LOCAL_DESCRIPTOR_MAX = 16      # a tile's descriptor arrays up to this many entries live on the stack


class _TileConsts:
    """The consts interface for one tile variant: a parameter is at its offset in the tile's L1
    parameter buffer (``ParAt``), a tile's shape descriptor an L2 constant of its own."""

    def __init__(self, layer: TiledLayer, extra: dict):
        self.layer, self.extra, self.blocks = layer, extra, []
        self.plain_rows = layer.plain_rows
        self.by_key = {p.key: p for p in layer.params}
        self.layer_prefix = f"n{layer.tiles.index:03d}"

    def add(self, node, key, arr, dtype, note=""):
        arr = np.ascontiguousarray(np.asarray(arr).astype(dtype))
        p = self.by_key.get(key)
        if p is None or not (np.array_equal(arr, p.array) or
                             (p.chunked and arr.shape[1:] == p.array.shape[1:]
                              and np.array_equal(arr, p.array[:arr.shape[0]]))):
            # a shape descriptor of this tile (dims, strides, inner sizes): a local array of
            # the compute function, so that the kernel reads it from the core's stack (L1 on
            # the GAP8's cluster), not from L2; a large one a constant of its own
            if arr.size <= LOCAL_DESCRIPTOR_MAX:
                local = f"d_{key}"
                vals = ", ".join(c_int(v) for v in arr.reshape(-1).tolist())
                self.blocks.append(f"const {CTYPES[dtype]} {local}[{arr.size}] = {{{vals}}};")
                return LocalArr(local)
            digest = hashlib.sha256(arr.tobytes() + str(arr.shape).encode()).hexdigest()[:8]
            name = f"{self.layer_prefix}_{key}_{digest}"
            self.extra[name] = (arr, dtype)
            return name
        return ParAt(p.l1) if p.chunked else WholeAt(p.l1)

    def need_scratch(self, nbytes):
        pass



def _sub_node(node, graph, lt: LayerTiles, tile):
    """A copy of node (and tensor infos) with the shapes, pads and parameters of one tile
    (``OpSpec.tile_node``), its tensors renamed in0.. and out."""
    c0, c1, r0, r1 = tile
    boxes = [op.box(c0, c1, r0, r1) for op in lt.inputs]
    view = TileView(c0, c1, r0, r1, list(lt.inputs), boxes, lt.c_total, lt.r_total, lt.variant)
    attrs, params, xs, y = spec_of(node.op).tile_node(node, graph, view)
    sub = copy.copy(node)
    sub.attrs, sub.params = attrs, params
    names = [f"in{i}" for i in range(len(node.inputs))]
    sub.inputs, sub.outputs = names, ["out"]
    tensors = {n: replace(x, name=n) for n, x in zip(names, xs)}
    tensors["out"] = replace(y, name="out")
    return sub, _View(tensors, graph.rounding)


@dataclass
class _View:
    tensors: dict
    rounding: str


def _geometry_key(lt: LayerTiles, tile) -> tuple:
    c0, c1, r0, r1 = tile
    key = [c1 - c0, r1 - r0]
    for op in lt.inputs:
        _, nc, lo, rows, pt = op.box(c0, c1, r0, r1)
        key += [nc, rows, pt]
        if op.r_mode == "up2":
            key += [lo - r0 // 2, r0 % 2]
    return tuple(key)



def param_pointer(p: Param) -> str:
    """C of the address of parameter p in a tile's L1 (by-hand tile bodies, ``tiled_body``)."""
    return f"((const uint8_t *)t->{'par' if p.chunked else 'whole'} + {p.l1})"


C_MODE = {"all": "DDND_C_ALL", "chunk": "DDND_C_CHUNK"}
R_MODE = {"all": "DDND_R_ALL", "same": "DDND_R_SAME", "conv": "DDND_R_CONV", "up2": "DDND_R_UP2"}


def _operand_c(op: Operand, offsets: dict[str, int], resident: dict[str, int], l1: dict, prefix: str) -> str:
    """An operand's descriptor: its arena offset, or its L3 address where it is held in L3."""
    b0 = l1[f"{prefix}_0"][0]
    b1 = l1.get(f"{prefix}_1", l1[f"{prefix}_0"])[0]
    offset, mem = (resident[op.tensor], "DDND_MEM_L3") if op.tensor in resident else (offsets[op.tensor], "DDND_MEM_L2")
    return (f"{{{offset}u, {op.c}, {op.h}, {op.wb}, {C_MODE[op.c_mode]}, {R_MODE[op.r_mode]}, "
            f"{op.stride}, {op.pad_t}, {op.keff}, {{{b0}u, {b1}u}}, {mem}}}")


def layer_source(tl: TiledLayer, graph, offsets: dict[str, int], extra: dict,
                 resident: dict[str, int] | None = None) -> str:
    """The C of one tiled layer: compute function, parameter table, layer descriptor
    (``resident``: the L3 addresses of the tensors the program holds in L3)."""
    resident = resident or {}
    lt, node = tl.tiles, tl.node
    tag = f"L{lt.index:03d}"
    head = (f"/* {lt.index:03d} {node.op}: {c_comment(node.name)}; {lt.n_tiles} tiles "
            f"(channels by {lt.c_chunk} of {lt.c_total}, rows by {lt.r_chunk} of {lt.r_total}), "
            f"L1 {lt.l1_bytes} B */\n")
    structs: list[str] = []
    body = [f"static void {tag}_compute(const ddnd_tile_t *t, int32_t core, int32_t n_cores)\n{{\n"]
    param_at = {p.key: param_pointer(p) for p in tl.params}
    by_hand = spec_of(node.op, rounding=graph.rounding).tiled_body(node, graph, param_at, lt.variant)
    if by_hand is not None:       # the spec's own C of a tile (upsample2x: its (plane, row) pairs over the cores)
        body.append(f"    {by_hand}\n}}\n")
    else:
        variants, seen = [], set()
        for tile in lt.tiles():
            key = _geometry_key(lt, tile)
            if key not in seen:
                seen.add(key)
                variants.append((key, tile))
        for k, (key, tile) in enumerate(variants):
            sub, view = _sub_node(node, graph, lt, tile)
            consts = _TileConsts(tl, extra)
            call = spec_call(sub, view, consts)
            struct = f"{tag}_a{k}"
            values = placed(call, sub, consts)
            structs.append(args_initializer(struct, call, values, lt.scratch_per_core))
            run = f"{call.kernel.name}_run(&{struct}, t, core, n_cores);"
            locals_ = [(f.name, values[f.name]) for f in call.kernel.args if isinstance(values[f.name], LocalArr)]
            if locals_:     # the tile's descriptors on the stack, in a copy of the static struct
                run = ("\n        ".join(consts.blocks) + f"\n        {call.kernel.name}_args_t a = {struct};\n        "
                       + "".join(f"a.{name} = {local};\n        " for name, local in locals_)
                       + f"{call.kernel.name}_run(&a, t, core, n_cores);")
            conds = [f"t->c1 - t->c0 == {key[0]}", f"t->r1 - t->r0 == {key[1]}"]
            for i in range(len(lt.inputs)):
                conds += [f"t->in_nc[{i}] == {key[2 + 3 * i]}", f"t->in_rows[{i}] == {key[3 + 3 * i]}",
                          f"t->in_pt[{i}] == {key[4 + 3 * i]}"]
            body.append(f"    if ({' && '.join(conds)}) {{\n        {run}\n"
                        "        return;\n    }\n")
        body.append("}\n")
    params = []
    for p in tl.params:
        src = p.name if p.where == "L2" else "NULL"
        size = p.nbytes // lt.c_total if p.chunked else p.nbytes
        params.append(f"    {{{src}, {p.l3_addr}u, {size}u, {p.l1}u, {int(p.chunked)}}}")
    ptable = (f"static const ddnd_param_t {tag}_params[{max(len(params), 1)}] = {{\n"
              + (",\n".join(params) if params else "    {NULL, 0u, 0u, 0u, 0}") + "\n};\n")
    ins = [_operand_c(op, offsets, resident, lt.l1, f"in{i}") for i, op in enumerate(lt.inputs)]
    itable = f"static const ddnd_operand_t {tag}_in[{len(ins)}] = {{\n    " + ",\n    ".join(ins) + "\n};\n"
    p0 = lt.l1["param0"][0]
    p1 = lt.l1.get("param1", lt.l1["param0"])[0]
    desc = (f"static const ddnd_layer_t {tag} = {{\n    {len(lt.inputs)},\n    {tag}_in,\n"
            f"    {_operand_c(lt.output, offsets, resident, lt.l1, 'out')},\n"
            f"    {lt.c_total}, {lt.c_chunk}, {lt.r_total}, {lt.r_chunk},\n"
            f"    {len(tl.params)}, {tag}_params, {lt.l1['param_whole'][0]}u, {{{p0}u, {p1}u}}, {lt.l1['scratch'][0]}u, "
            f"{lt.scratch_per_core}u, {tag}_compute\n}};\n")
    return head + "".join(structs) + "".join(body) + ptable + itable + desc
