"""The program of an IntGraph on a target: the activation arena (placement, concat slots), the
tiled layers (L1 tiles, DMA boxes, parameters in L2 or L3), the L3 image and its read schedule
through the L2 staging buffer, and the activations spilled to L3 when L2 is short.

``build_program(graph, profile)`` makes it once; ``emit`` writes it as C and ``budget`` prices
it. ``l2_use`` and ``check_fits`` say what it takes of L2 and refuse one that does not fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ddnd_deploy.errors import DDNDError, DoesNotFit
from ddnd_deploy.plan.layers import as_layer_graph
from ddnd_deploy.plan.memory import RELOAD, alias_map, align_up, plan_memory, tensor_buffers
from ddnd_deploy.plan.tiled import tiled_layers
from ddnd_deploy.targets.profile import load_target

IDENTITY_MULTIPLIER = (1 << 30, 1)     # fixedpoint.quantize_multiplier(1.0)


def concat_slots(graph) -> dict[str, tuple[str, int]]:
    """Channel concats whose every input can be written straight into its part of the output:
    input tensor -> (concat output, byte offset). An input qualifies when the concat copies it
    unchanged (multiplier 1, same zero point and type), a node writes it, and nothing else reads
    it (not a graph output, not viewed by a reshape). Such a concat does no work at all."""
    t = graph.tensors
    # a buffer others view (a reshape's input, a table run in place over it) stays where it is;
    # a table that would have run in place writes into the slot instead
    viewed = set(alias_map(as_layer_graph(graph)).values())
    producer = {o: n.op for n in graph.nodes for o in n.outputs}
    readers: dict[str, int] = {}
    for n in graph.nodes:
        for i in n.inputs:
            readers[i] = readers.get(i, 0) + 1
    slots = {}
    for n in graph.nodes:
        if n.op != "concat" or len(t[n.outputs[0]].shape) != 4 or n.attrs["axis"] % 4 != 1:
            continue
        y = t[n.outputs[0]]
        m, s = np.asarray(n.params["multiplier"]).reshape(-1), np.asarray(n.params["shift"]).reshape(-1)
        ok = y.shape[0] == 1 and len(set(n.inputs)) == len(n.inputs) and all(
            (int(m[k % m.size]), int(s[k % s.size])) == IDENTITY_MULTIPLIER
            and t[i].zero_point == y.zero_point and t[i].dtype == y.dtype
            and producer.get(i, "reshape") != "reshape"
            and readers.get(i) == 1 and i not in graph.outputs and i not in viewed
            for k, i in enumerate(n.inputs))
        if not ok:
            continue
        off = 0
        for i in n.inputs:
            slots[i] = (n.outputs[0], off)
            off += t[i].nbytes
    return slots


def _plan(graph, strategy: str, splits: dict[str, int] | None = None, resident: frozenset = frozenset()):
    """The L2 arena's plan; ``resident``: root tensors held in L3 instead (``resident_plan``)."""
    plan = plan_memory(graph, strategy=strategy, alignment=8, slots=concat_slots(graph), splits=splits,
                       exclude=set(resident))
    roots = tensor_roots(graph)
    missing = [t for t in graph.tensors if t not in plan.offsets and roots.get(t, t) not in resident]
    if missing or plan.conflicts():
        raise DDNDError(f"memory plan is unusable: missing {missing[:3]}, conflicts {plan.conflicts()[:3]}")
    return plan


def tensor_roots(graph) -> dict[str, str]:
    """tensor -> the root whose buffer holds it (a reshape's view, a table in place, a concat's part)."""
    return tensor_buffers(graph, slots=concat_slots(graph))[1]


def resident_plan(graph, strategy: str, resident: frozenset, splits: dict[str, int] | None = None):
    """The L3 plan of the root tensors held in L3 for their whole life (their views and parts
    with them): offsets from the start of their L3 region, places reused as lifetimes allow."""
    return plan_memory(graph, strategy=strategy, alignment=8, slots=concat_slots(graph), splits=splits,
                       include=set(resident))




CAMERA_BYTES = 324 * 244     # the HM01B0 frame the GAP8 application grabs (AI deck)


@dataclass
class Program:
    """The tiled program of a graph: arena plan, layers, L1 and L3 sizes (what emit writes)."""

    plan: object
    layers: list
    l1_bytes: int
    l3_bytes: int
    staging_bytes: int
    camera_offset: int
    arena_bytes: int
    l3_image: bytes
    l3_reads: list = None       # (L3 address, bytes, staging offset) in the order the program reads
    spills: list = None         # Spill: activations moved to L3 after their producer and back
    l3_act_bytes: int = 0       # HyperRAM after the L3 image that holds them (and the resident ones)
    resident: dict = None       # tensor -> L3 address: activations held in L3 for their whole life
    bounce_bytes: int = 0       # the L2 buffer their tiles' boxes pass through (L3 <-> L2 <-> L1)
    camera_free_step: int = 0   # from this layer to the end no tensor uses the camera frame's
                                # bytes (the next frame is captured meanwhile); len(layers): never

    def resident_moves(self, step: int) -> tuple[int, int, int]:
        """(L3 -> L2 bytes, L2 -> L3 bytes, HyperRAM requests) of layer ``step``'s boxes of
        tensors held in L3, as ddnd_tiles.c moves them: a box of whole channels in one request,
        else one per channel."""
        if not self.resident:
            return 0, 0, 0
        return box_moves(self.layers[step].tiles, lambda t: t in self.resident)

    def layer_offsets(self, step: int) -> dict[str, int]:
        """Arena offsets as layer ``step`` sees them: a spilled tensor at its reload buffer
        from its reload step on."""
        offs = self.plan.offsets
        moved = {s.tensor: offs[s.tensor + RELOAD] for s in self.spills or () if step >= s.reload}
        return {**offs, **moved} if moved else offs

    def spill_bytes(self, step: int) -> tuple[int, int]:
        """(L3 -> L2, L2 -> L3) activation bytes moved at layer ``step`` (before / after it)."""
        return (sum(s.nbytes for s in self.spills or () if s.reload == step),
                sum(s.nbytes for s in self.spills or () if s.producer == step))


@dataclass(frozen=True)
class Spill:
    """An activation tensor the plan keeps in L3 (HyperRAM) between its producer and its first
    consumer: written there after step ``producer``, read back into its reload buffer before
    step ``reload``."""

    tensor: str
    producer: int
    reload: int
    l3_addr: int
    nbytes: int


def l2_need(graph, profile, plan, layers, staging: int, camera_bytes: int = CAMERA_BYTES, bounce: int = 0) -> int:
    """The L2 bytes of a program (program_budget's sum): reserved entries but the camera frame
    (it lives in the arena), weights kept in L2, the arena, the staging and bounce buffers."""
    inp = graph.tensors[graph.inputs[0]]
    in_off = plan.offsets[graph.inputs[0]]
    cam_off = 0 if in_off >= camera_bytes else align_up(in_off + inp.nbytes, 8)
    reserved = sum(v for k, v in profile.l2_reserved.items() if k != "camera_frame")
    weights = sum(p.nbytes for tl in layers for p in tl.params if p.where == "L2")
    return reserved + weights + max(plan.arena_bytes, cam_off + camera_bytes, 8) + staging + bounce


def box_moves(lt, held) -> tuple[int, int, int]:
    """(L3 -> L2 bytes, L2 -> L3 bytes, HyperRAM requests) of a layer's boxes of the tensors
    ``held(name)`` says are in L3, as ddnd_tiles.c moves them: a box of whole channels in one
    request, else one per channel."""
    if lt.alias:
        return 0, 0, 0
    ops = [(0, op) for op in lt.inputs if held(op.tensor)] + ([(1, lt.output)] if held(lt.output.tensor) else [])
    moved, requests = [0, 0], 0
    if ops:
        for c0, c1, r0, r1 in lt.tiles():
            for k, op in ops:
                _, nc, _, rows, _ = op.box(c0, c1, r0, r1)
                moved[k] += nc * rows * op.wb
                requests += 1 if rows == op.h else nc
    return moved[0], moved[1], requests


def resident_cycles(layers, roots: dict[str, str], root: str, profile) -> int:
    """What holding ``root`` (its views and parts with it) in L3 costs a frame: its layers' box
    moves at the profile's HyperRAM bandwidth and latency."""
    total = 0
    for tl in layers:
        b_in, b_out, requests = box_moves(tl.tiles, lambda t: roots.get(t, t) == root)
        total += math.ceil((b_in + b_out) / profile.l3_bytes_per_cycle) + requests * profile.l3_latency_cycles
    return total


def bounce_bytes(layers, roots: dict[str, str], resident) -> int:
    """The largest box of a tile that reads or writes a tensor held in L3 (it passes through L2)."""
    most = 0
    for tl in layers:
        lt = tl.tiles
        if lt.alias:
            continue
        for op in (*lt.inputs, lt.output):
            if roots.get(op.tensor, op.tensor) in resident:
                most = max(most, op.max_bytes(lt.c_chunk, lt.r_chunk, lt.c_total, lt.r_total))
    return align_up(most, 8)


def choose_residents(graph, profile, plan, layers, staging: int, strategy: str,
                     splits: dict[str, int]) -> tuple[object, frozenset, int]:
    """When L2 is short even with the spills: hold in L3, one at a time, the root tensor live at
    the arena's peak step (not the graph's input or outputs, not spilled) whose box moves cost
    the fewest cycles per byte (``resident_cycles``), its layers' tiles moving their boxes
    L3 <-> L2 <-> L1 through one bounce buffer, until the program fits or none is left.
    (the plan, the resident roots, the bounce buffer's bytes)."""
    resident: frozenset = frozenset()
    bounce = 0
    need = l2_need(graph, profile, plan, layers, staging)
    if need <= profile.l2_size:
        return plan, resident, bounce
    roots = tensor_roots(graph)
    fixed = {roots.get(t, t) for t in (*graph.inputs, *graph.outputs)} | set(splits)
    tried: set[str] = set()
    cost: dict[str, int] = {}
    while need > profile.l2_size:
        peak = plan.peak_step
        live = [r for r, (first, last) in plan.lifetimes.items()
                if r not in plan.aliases and r in graph.tensors and r not in fixed and r not in tried
                and first <= peak <= last]
        if not live:
            break
        for n in live:
            if n not in cost:
                cost[n] = resident_cycles(layers, roots, n, profile)
        r = min(live, key=lambda n: (cost[n] / graph.tensors[n].nbytes, -graph.tensors[n].nbytes, n))
        tried.add(r)
        trial_res = resident | {r}
        trial = _plan(graph, strategy, splits, trial_res)
        trial_bounce = bounce_bytes(layers, roots, trial_res)
        trial_need = l2_need(graph, profile, trial, layers, staging, bounce=trial_bounce)
        if trial_need <= need:      # a plateau moves the peak: the next step may then help
            if trial_need < need:   # (and one that did not help alone may once others are in L3)
                tried.clear()
            plan, resident, bounce, need = trial, trial_res, trial_bounce, trial_need
    return plan, resident, bounce


def choose_spills(graph, profile, plan, layers, staging: int, strategy: str) -> tuple[object, dict[str, int]]:
    """When L2 is short: spill, one at a time, the largest tensor that is live but idle (written
    before, first read after) at the arena's peak step, until the program fits or none is left.
    The plan and {tensor: reload step}."""
    splits: dict[str, int] = {}
    if l2_need(graph, profile, plan, layers, staging) <= profile.l2_size:
        return plan, splits
    g = as_layer_graph(graph)
    aliased = set(plan.aliases) | set(plan.aliases.values()) | set(concat_slots(graph))
    aliased |= {root for root, _ in concat_slots(graph).values()}
    fixed = set(graph.inputs) | set(graph.outputs) | aliased
    readers: dict[str, list[int]] = {}
    writer: dict[str, int] = {}
    for step, layer in enumerate(g.layers):
        for t in layer.inputs:
            readers.setdefault(t, []).append(step)
        for t in layer.outputs:
            writer.setdefault(t, step)
    need, tried = l2_need(graph, profile, plan, layers, staging), set()
    while need > profile.l2_size:
        peak = plan.peak_step
        idle = [t for t, p in writer.items() if t not in fixed and t not in splits and t not in tried
                and t in readers and not layers[p].tiles.alias and p < peak < min(readers[t])]
        if not idle:
            break
        t = max(idle, key=lambda n: (graph.tensors[n].nbytes, n))
        tried.add(t)
        trial = _plan(graph, strategy, {**splits, t: min(readers[t])})
        trial_need = l2_need(graph, profile, trial, layers, staging)
        if trial_need < need:        # (the camera frame may hold the arena up: then it does not help)
            splits[t], plan, need = min(readers[t]), trial, trial_need
    return plan, splits


def l3_reads(layers) -> list[tuple[int, int]]:
    """Every L3 -> L2 read of a frame in program order (ddnd_tiles.c params_in): per layer and
    channel chunk, its L3 parameters in order, the chunked ones' rows of the chunk and, with the
    first chunk, the whole ones (into the layer's whole region)."""
    reads = []
    for tl in layers:
        lt = tl.tiles
        if lt.alias:
            continue
        for chunk, c0 in enumerate(range(0, lt.c_total, lt.c_chunk)):
            nc = min(lt.c_chunk, lt.c_total - c0)
            for p in tl.params:
                if p.where != "L3" or (not p.chunked and chunk >= 1):
                    continue
                per = p.nbytes // lt.c_total
                reads.append((p.l3_addr + per * c0, per * nc) if p.chunked else (p.l3_addr, p.nbytes))
    return reads


def staging_layout(reads: list[tuple[int, int]]) -> tuple[list[int], int]:
    """Staging offsets of the reads and the staging size: read k + 1 (started as soon as read k
    arrived, while k moves on to L1 and the cores compute) never overlaps read k; it goes to
    the start when it fits below read k, else right after it."""
    offsets, top, prev_off, prev_end = [], 8, 0, 0
    for _, nbytes in reads:
        size = align_up(nbytes, 8)
        off = 0 if size <= prev_off or not offsets else prev_end
        offsets.append(off)
        prev_off, prev_end = off, off + size
        top = max(top, prev_end)
    return offsets, top


L3_PARAM_THRESHOLD = 64      # layers with more parameter bytes keep them in L3 (HyperRAM)


def default_placement(graph) -> dict[str, str]:
    """Where each layer's parameters live: L3 for every layer with more than 64 bytes of them.

    The activation arena (about 340 KB for the shipped model at 128x160) and the code leave
    no room in the GAP8's 512 KB L2 for the 330 KB of weights, so they stream from HyperRAM
    through the L2 staging buffer, layer by layer. ``emit`` and ``pipeline`` both use this.
    """
    return {n.name: "L3" for n in graph.nodes if n.param_bytes > L3_PARAM_THRESHOLD}


def build_program(graph, profile=None, plan_strategy: str = "greedy",
                  placement: dict[str, str] | None = None, camera_bytes: int = CAMERA_BYTES) -> Program:
    """Plan the arena, tile every layer for the profile's L1 and lay out the L3 image."""
    profile = profile or load_target("gap8")
    plan = _plan(graph, plan_strategy)
    placement = default_placement(graph) if placement is None else placement
    layers = tiled_layers(graph, profile.l1_usable, placement, plan.aliases)
    l3 = bytearray()
    for tl in layers:
        for p in tl.params:
            if p.where == "L3":
                p.l3_addr = len(l3)
                l3 += p.array.tobytes()
                l3 += bytes(-len(l3) % 8)
    reads = l3_reads(layers)
    offsets, staging = staging_layout(reads)
    plan, splits = choose_spills(graph, profile, plan, layers, staging, plan_strategy)
    plan, resident, bounce = choose_residents(graph, profile, plan, layers, staging, plan_strategy, splits)
    spills, act = [], 0
    for t, step in sorted(splits.items(), key=lambda kv: (kv[1], kv[0])):
        producer = plan.lifetimes[t][0]
        nbytes = graph.tensors[t].nbytes
        spills.append(Spill(t, producer, step, align_up(len(l3), 8) + act, nbytes))
        act += align_up(nbytes, 8)
    at = {}
    if resident:
        base = align_up(len(l3), 8) + act
        rplan = resident_plan(graph, plan_strategy, resident, splits)
        roots = tensor_roots(graph)
        at = {t: base + off for t, off in rplan.offsets.items() if roots.get(t, t) in resident}
        act += align_up(rplan.arena_bytes, 8)
    inp = graph.tensors[graph.inputs[0]]
    in_off = plan.offsets[graph.inputs[0]]
    # the frame after the input at the latest; within the arena that makes, where the plan leaves
    # a window free to the end
    cam_off = 0 if in_off >= camera_bytes else align_up(in_off + inp.nbytes, 8)
    arena = max(plan.arena_bytes, cam_off + camera_bytes, 8)
    window = camera_window(plan, len(graph.nodes), in_off, inp.nbytes, camera_bytes, arena)
    cam_off, free_step = window if window is not None else (cam_off, len(graph.nodes))
    l1 = max([tl.tiles.l1_bytes for tl in layers] + [8])
    return Program(plan, layers, l1, len(l3), staging, cam_off, arena, bytes(l3),
                   [(a, n, o) for (a, n), o in zip(reads, offsets)], spills, act, at, bounce, free_step)


def camera_window(plan, n_steps: int, in_off: int, in_bytes: int, camera_bytes: int,
                  arena_bytes: int) -> tuple[int, int] | None:
    """(offset, step) of the camera frame in an arena of arena_bytes: the camera_bytes window,
    clear of the model input, that the plan's tensors leave alone from the earliest step to the end (the
    GAP8 application captures the next frame into it from that layer on, while the network
    finishes); the lowest such offset. None when every window is in use at the last step.
    A buffer the plan gives no lifetime counts as live to the end, one with no size as reaching
    the arena's end."""
    busy = []
    for t, off in plan.offsets.items():
        last = plan.lifetimes[t][1] if t in plan.lifetimes else n_steps
        size = plan.sizes.get(t)
        busy.append((off, plan.arena_bytes if size is None else off + size, last))
    starts = {0, align_up(plan.arena_bytes, 8)}
    for a, b, _ in busy:
        starts.add(align_up(b, 8))
        if a - camera_bytes >= 0:
            starts.add((a - camera_bytes) // 8 * 8)
    best = None
    for start in sorted(starts):
        end = start + camera_bytes
        if end > arena_bytes or (start < in_off + in_bytes and end > in_off):
            continue
        free = max([last + 1 for a, b, last in busy if a < end and b > start], default=0)
        if free < n_steps and (best is None or free < best[1]):
            best = (start, free)
    return best


@dataclass(frozen=True)
class L2Use:
    """What a program takes of L2: the profile's reserved entries but the camera frame (it lives
    in the arena; ``code`` the measured size where one is given), the weights kept in L2, the
    arena, the staging buffer and the bounce buffer of the activations held in L3."""

    reserved: dict = field(default_factory=dict)
    weights: int = 0
    arena: int = 0
    staging: int = 0
    bounce: int = 0

    @property
    def used(self) -> int:
        return sum(self.reserved.values()) + self.weights + self.arena + self.staging + self.bounce


def l2_use(prog: Program, profile, code_bytes: int | None = None) -> L2Use:
    """The L2 the program ``prog`` takes on ``profile``; ``code_bytes``: a measured code size that
    replaces the profile's code reservation."""
    reserved = dict(sorted(profile.l2_reserved.items()))
    reserved.pop("camera_frame", None)          # the camera frame lives in the arena
    if code_bytes is not None:
        reserved["code"] = int(code_bytes)
    weights = sum(p.nbytes for tl in prog.layers for p in tl.params if p.where == "L2")
    return L2Use(reserved, weights, prog.arena_bytes, prog.staging_bytes, prog.bounce_bytes)


def check_fits(prog: Program, profile, l2_used: int) -> None:
    """DoesNotFit (exit 3) when the L3 image and spilled activations overflow L3, or ``l2_used``
    (``l2_use(...).used``) overflows L2."""
    weights_l3 = prog.l3_bytes
    if weights_l3 + prog.l3_act_bytes > profile.l3_size:
        biggest = max(prog.layers, key=lambda tl: sum(p.nbytes for p in tl.params if p.where == "L3"))
        raise DoesNotFit(f"L3: the weights placed in L3 take {weights_l3:,} B of {profile.l3_size:,} B "
                         f"({weights_l3 - profile.l3_size:,} bytes over; the largest is layer {biggest.node.name!r})")
    if l2_used > profile.l2_size:
        weights_l2 = sum(p.nbytes for tl in prog.layers for p in tl.params if p.where == "L2")
        raise DoesNotFit(f"L2: the program needs {l2_used:,} B of {profile.l2_size:,} B "
                         f"({l2_used - profile.l2_size:,} bytes over; arena {prog.arena_bytes:,} B peaks at layer "
                         f"{prog.plan.peak_layer!r}, weights in L2 {weights_l2:,} B, staging {prog.staging_bytes:,} B)")
