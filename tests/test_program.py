"""The tiled program: the bytes the host build moves per layer are the plan's, every layer runs on
L1 tiles, tiles of every kind give the oracle's bits whatever the number of cores, and GVSoC runs
the GAP8 application on 8 cores."""

import dataclasses

import numpy as np
import pytest

from ddnd_deploy.plan.tiles import band, up2_band
from ddnd_deploy.emit import build
from ddnd_deploy.emit.writer import emit
from ddnd_deploy.plan.program import build_program
from ddnd_deploy.verify.gvsoc import compare_gvsoc_with_oracle, gvsoc_missing
from tests.test_emit import tiny  # noqa: F401  (the module fixture)

pytestmark = pytest.mark.slow  # emits tiled programs and builds their C

DUMP_MAIN = r"""
#include <stdio.h>
#include "ddnd_network.h"
int main(int argc, char **argv) {
    static uint8_t img[DDND_IN_HEIGHT * DDND_IN_WIDTH];
    FILE *f = fopen(argv[1], "rb");
    int32_t i;
    (void)argc;
    if (f == NULL || fread(img, 1, sizeof img, f) != sizeof img) return 2;
    fclose(f);
    ddnd_network_run(img, NULL);
    for (i = 0; i < DDND_N_LAYERS_TOTAL; ++i)
        printf("%d %u %u %u\n", (int)i, (unsigned)ddnd_layer_traffic[i][0],
               (unsigned)ddnd_layer_traffic[i][1], (unsigned)ddnd_layer_traffic[i][2]);
    return 0;
}
"""
SOURCES = ["ddnd_kernels.c", "ddnd_kernels_f32.c", "ddnd_network.c", "ddnd_tiles.c", "ddnd_port_mem.c", "ddnd_l3_image.c",
           "ddnd_port_host.c", "traffic_main.c"]


def test_band_matches_a_direct_count():
    """band() gives exactly the input rows a window reads, and the pads outside the image."""
    for h, stride, pad_t, keff in [(16, 1, 1, 3), (16, 2, 1, 3), (20, 1, 2, 5), (7, 1, 0, 1)]:
        ho = (h + 2 * pad_t - keff) // stride + 1
        for r0 in range(ho):
            for r1 in range(r0 + 1, ho + 1):
                rows = {y * stride - pad_t + k for y in range(r0, r1) for k in range(keff)}
                inside = sorted(r for r in rows if 0 <= r < h)
                lo, n, pt, pb = band(r0, r1, stride, pad_t, keff, h)
                assert (lo, n) == (inside[0], len(inside))
                assert pt == sum(r < 0 for r in rows) and pb == sum(r >= h for r in rows)


def test_up2_band_covers_the_taps():
    for h in (1, 2, 5, 8):
        for r0 in range(2 * h):
            for r1 in range(r0 + 1, 2 * h + 1):
                lo, n = up2_band(r0, r1, h)
                assert 0 <= lo and lo + n <= h
                for oy in range(r0, r1):      # kernels' taps: in4 = clamp(2 oy - 1, 0, 4 (h - 1))
                    i1 = min(max(2 * oy - 1, 0), 4 * (h - 1)) // 4
                    assert lo <= i1 and min(i1 + 1, h - 1) < lo + n


@pytest.fixture(scope="module")
def tight(tiny, tmp_path_factory):
    """The tiny network emitted for a 40 KB L1 (28 KB usable), so that most layers take several tiles."""
    from ddnd_deploy.targets.profile import load_target

    small = dataclasses.replace(load_target("gap8"), l1_size=40 * 1024)
    out = tmp_path_factory.mktemp("tight") / "gap8"
    emit(tiny[1], out, profile=small)
    return out, build_program(tiny[1], small), small


def test_host_moves_the_planned_bytes_per_layer(tiny, tight, tmp_path):
    out, prog, _ = tight
    (out / "traffic_main.c").write_text(DUMP_MAIN)
    exe = build.build_host(out, tmp_path / "traffic", SOURCES, sanitize=True)
    img = tmp_path / "img.raw"
    img.write_bytes(np.ascontiguousarray(tiny[2][0], np.uint8).tobytes())
    res = build.run(exe, [img])
    assert res.returncode == 0, res.stderr
    measured = {int(a): (int(b), int(c), int(d)) for a, b, c, d in
                (ln.split() for ln in res.stdout.splitlines())}
    multi = 0
    for tl in prog.layers:
        tr = tl.tiles.traffic()
        l3, l2_params = tl.param_frame_bytes("L3"), tl.param_frame_bytes("L2")
        # L2 -> L1 carries the activations of every tile and every parameter once
        assert measured[tl.tiles.index] == (l3, tr["l2_to_l1"] + l2_params + l3, tr["l1_to_l2"]), tl.tiles.name
        multi += tl.tiles.n_tiles > 1
    assert multi >= 5       # the small L1 really cuts layers into several tiles (8 here)


def test_whole_parameters_sit_once_in_l1_and_move_once(tight):
    """A channel-chunked layer's whole parameters (its table, per-layer arrays) have one L1 region
    of their own, loaded with the first chunk: the two chunk buffers hold only chunked rows, and
    each whole array moves once per frame (the host measures that in the test above)."""
    from ddnd_deploy.plan.tiles import align

    _, prog, _ = tight
    seen = 0
    for tl in prog.layers:
        lt = tl.tiles
        whole = [p for p in tl.params if not p.chunked]
        if lt.alias or lt.n_chunks < 2 or not whole:
            continue
        seen += 1
        assert lt.l1["param_whole"][1] == sum(align(p.nbytes) for p in whole)
        chunk_rows = sum(align(p.nbytes // lt.c_total * lt.c_chunk) for p in tl.params if p.chunked)
        assert lt.l1["param0"][1] == lt.l1["param1"][1] == chunk_rows
        assert lt.traffic()["param_to_l1"] == sum(p.nbytes for p in tl.params)
        assert all(p.l1 + p.nbytes <= lt.l1["param_whole"][1] for p in whole)
    assert seen >= 1


def test_l3_reads_stream_through_a_double_buffered_staging(tight):
    """The frame's L3 reads (one started while the one before it is used) are every L3 byte the
    plan moves, each inside the staging buffer and never over the read before it."""
    _, prog, _ = tight
    reads = prog.l3_reads
    assert len(reads) > 2
    assert sum(n for _, n, _ in reads) == sum(tl.param_frame_bytes("L3") for tl in prog.layers)
    assert all(o % 8 == 0 and o + n <= prog.staging_bytes for _, n, o in reads)
    for (_, n0, o0), (_, n1, o1) in zip(reads, reads[1:]):
        assert o1 + n1 <= o0 or o0 + n0 <= o1
    assert prog.staging_bytes <= 2 * max(n for _, n, _ in reads) + 16


def test_tiled_program_is_bit_exact_with_small_l1(tiny, tight):
    from ddnd_deploy.emit.check import compare_with_oracle

    out, _, _ = tight
    entry = compare_with_oracle(out, tiny[1], tiny[2], "asan")
    assert entry["bit_exact"], entry["mismatched_elements"]


def test_tiled_bits_do_not_depend_on_the_core_count(tiny, tight, tmp_path):
    """Every kernel computes its core's share of each tile: the multi-tile program built for
    1, 2, 5 and 8 host "cores" (DDND_SIM_CORES, run one after another; the 8 last to first and
    under ASan/UBSan, so a core that read another's share of an output would show) writes the
    same bytes, the oracle's."""
    from ddnd_deploy.emit.check import HARNESS_SOURCES, write_pgm
    from ddnd_deploy.intops.intgraph import DTYPES
    from ddnd_deploy.intops.oracle import run_oracle

    out, _, _ = tight
    graph, frame = tiny[1], tiny[2][1]
    write_pgm(tmp_path / "f.pgm", frame)
    env = run_oracle(graph, frame)
    runs = {}
    for n, extra, sanitize in ((1, [], False), (2, [], False), (5, [], False),
                               (8, ["DDND_SIM_REVERSE"], True)):
        d = tmp_path / f"cores{n}"
        d.mkdir()
        exe = build.build_host(out, d / "exe", HARNESS_SOURCES + ["ddnd_port_host.c"],
                               defines=[f"DDND_SIM_CORES={n}", *extra], sanitize=sanitize)
        res = build.run(exe, [d, tmp_path / "f.pgm"])
        assert res.returncode == 0, res.stdout + res.stderr
        runs[n] = [(d / f"frame0_out{i}.raw").read_bytes() for i in range(len(graph.outputs))]
    assert all(r == runs[1] for r in runs.values())
    for i, name in enumerate(graph.outputs):
        got = np.frombuffer(runs[1][i], dtype=DTYPES[graph.tensors[name].dtype])
        assert np.array_equal(got.reshape(env[name].shape), env[name]), name


@pytest.mark.gvsoc
@pytest.mark.skipif(gvsoc_missing() is not None, reason=str(gvsoc_missing()))
def test_gvsoc_runs_the_gap8_application_bit_exact(tiny, tmp_path):
    """The GAP8 application (PMSIS/FreeRTOS, 8 cluster cores, cluster DMA, HyperRAM) on GVSoC
    gives the oracle's outputs on 2 frames and measures cycles per layer; the element-wise and
    data-movement layers run on all 8 cores (one core took 46 cycles per LUT output and over
    500 per concat output)."""
    from ddnd_deploy.pricing import layer_cycles

    out = tmp_path / "gap8"
    emit(tiny[1], out)
    estimated = layer_cycles(tiny[1])
    entry = compare_gvsoc_with_oracle(out, tiny[1], tiny[2], tmp_path / "gvsoc", estimated)
    assert entry["bit_exact"], entry["mismatched_elements"]
    # the budget's estimate beside every layer, and the frame's within 30% of GVSoC's (issue 12)
    assert [r["estimated_cycles"] for r in entry["layers"]] == [estimated[n.name] for n in tiny[1].nodes]
    assert abs(sum(estimated.values()) / entry["cycles_per_frame"] - 1) < 0.30, \
        (sum(estimated.values()), entry["cycles_per_frame"])
    assert entry["frames"] == 2 and entry["cluster_hz"] == 175_000_000
    assert len(entry["layers"]) == len(tiny[1].nodes)
    assert entry["cycles_per_frame"] > sum(1 for _ in tiny[1].nodes)
    assert sum(r["cycles"] for r in entry["layers"]) <= entry["cycles_per_frame"]
    # cycles per output of the layers with at least 2,000 outputs, all DMA and overheads in
    per_output = {}
    for node, row in zip(tiny[1].nodes, entry["layers"]):
        n = tiny[1].tensors[node.outputs[0]].numel
        if node.op in ("lut", "concat", "pad_reflect", "transpose") and n >= 2000:
            per_output.setdefault(node.op, []).append(row["cycles"] / n)
    # (the reflection pads are fused into their convolutions: no pad_reflect layer is left)
    assert set(per_output) == {"lut", "concat", "transpose"}, per_output
    assert max(max(v) for v in per_output.values()) < 8, per_output
    # the cluster DMA and the HyperRAM reads moved exactly the plan's bytes, layer by layer
    for tl, row in zip(build_program(tiny[1]).layers, entry["layers"]):
        tr = tl.tiles.traffic()
        l3 = tl.param_frame_bytes("L3")
        params = l3 + tl.param_frame_bytes("L2")
        assert (row["l3_to_l2"], row["l2_to_l1"], row["l1_to_l2"]) == \
            (l3, tr["l2_to_l1"] + params, tr["l1_to_l2"]), tl.tiles.name


def test_concat_inputs_are_written_in_place(tiny):
    """A channel concat that copies its inputs unchanged, each read by it alone, does no work:
    their producers write straight into their part of its output, and no buffers collide. One
    of the student's concats has an input another layer reads too: it stays a copy."""
    from ddnd_deploy.plan.program import concat_slots

    graph = tiny[1]
    prog = build_program(graph)
    slots = concat_slots(graph)
    readers = {}
    for n in graph.nodes:
        for i in n.inputs:
            readers[i] = readers.get(i, 0) + 1
    concats = {n.name: n for n in graph.nodes if n.op == "concat"}
    alone = [n for n in concats.values() if all(readers[i] == 1 for i in n.inputs)]
    shared = [n for n in concats.values() if n not in alone]
    assert len(alone) >= 3 and shared
    for n in alone:
        out, off = n.outputs[0], 0
        for i in n.inputs:
            assert slots[i] == (out, off) and prog.plan.offsets[i] == prog.plan.offsets[out] + off
            off += graph.tensors[i].nbytes
    assert not any(i in slots for n in shared for i in n.inputs)
    assert {tl.node.name for tl in prog.layers if tl.node.op == "concat" and tl.tiles.alias} == \
        {n.name for n in alone}
    assert prog.plan.conflicts() == []


@pytest.fixture(scope="module")
def spilled(tmp_path_factory, oakd_dir):
    """The seeded student at 64x80 emitted for a target TOML whose L2 is 40 B short of what the
    program needs without spills: the plan spills activations to L3."""
    from ddnd_deploy.plan.program import l2_need
    from ddnd_deploy.quant.lower import lower_qdq
    from ddnd_deploy.targets.profile import TARGETS_DIR, load_target
    from tests.conftest import tiny_student

    d = tmp_path_factory.mktemp("spill")
    _, qdq, frames = tiny_student(d, oakd_dir, 64, 80, n_frames=6)
    graph = lower_qdq(qdq)
    gap8 = load_target("gap8")
    whole = build_program(graph, gap8)
    need = l2_need(graph, gap8, whole.plan, whole.layers, whole.staging_bytes)
    toml = d / "small_l2.toml"
    toml.write_text((TARGETS_DIR / "gap8.toml").read_text().replace("size = 524_288 ", f"size = {need - 40} ", 1))
    small = load_target(toml)
    assert small.l2_size == need - 40 and not whole.spills
    out = d / "gap8"
    emit(graph, out, profile=small)
    return graph, [np.squeeze(f) for f in frames[4:6]], out, build_program(graph, small), small


def test_a_short_l2_spills_activations_to_l3(spilled):
    from ddnd_deploy.budget.budget import compute_budget
    from ddnd_deploy.plan.memory import RELOAD

    graph, _, _, prog, small = spilled
    assert prog.spills and prog.l3_act_bytes >= sum(s.nbytes for s in prog.spills)
    b = compute_budget(graph, small, program=prog)          # fits (it raised before the spill)
    assert b["l2_used_bytes"] <= small.l2_size
    assert b["l3"]["activation_tensors"] == [s.tensor for s in prog.spills]
    assert b["traffic"]["l2_to_l3"] == sum(s.nbytes for s in prog.spills)
    for s in prog.spills:       # out after its producer, back before its first reader
        assert s.producer + 1 < s.reload and s.l3_addr >= prog.l3_bytes
        first, last = prog.plan.lifetimes[s.tensor]
        assert first == last == s.producer and prog.plan.lifetimes[s.tensor + RELOAD][0] == s.reload
    assert not prog.plan.conflicts()


def test_spilled_program_is_bit_exact_and_moves_the_planned_bytes(spilled, tmp_path):
    from ddnd_deploy.emit.check import compare_with_oracle

    graph, frames, out, prog, _ = spilled
    entry = compare_with_oracle(out, graph, frames, "asan")
    assert entry["bit_exact"], entry["mismatched_elements"]
    (out / "traffic_main.c").write_text(DUMP_MAIN)
    exe = build.build_host(out, tmp_path / "traffic", SOURCES, sanitize=True)
    img = tmp_path / "img.raw"
    img.write_bytes(np.ascontiguousarray(frames[0], np.uint8).tobytes())
    res = build.run(exe, [img])
    assert res.returncode == 0, res.stderr
    measured = {int(a): (int(b), int(c), int(d)) for a, b, c, d in
                (ln.split() for ln in res.stdout.splitlines())}
    for tl in prog.layers:
        tr = tl.tiles.traffic()
        l3 = tl.param_frame_bytes("L3")
        back, _ = prog.spill_bytes(tl.tiles.index)
        assert measured[tl.tiles.index] == (l3 + back, tr["l2_to_l1"] + tl.param_frame_bytes("L2") + l3,
                                            tr["l1_to_l2"]), tl.tiles.name


def test_camera_window_is_the_one_free_earliest_to_the_end():
    """camera_window: of the windows clear of the input inside the arena, the one no tensor
    uses from the earliest step to the end; none when every window is in use at the last step."""
    from ddnd_deploy.plan.memory import MemoryPlan
    from ddnd_deploy.plan.program import camera_window

    # in 8-byte units: input [0, 100) step 0; a [100, 300) to step 2; b [300, 500) to step 5
    # (the end, an output); c [500, 700) to step 3; d [700, 900) to step 1
    tensors = {"in": (0, 100, (0, 0)), "a": (100, 200, (0, 2)), "b": (300, 200, (1, 5)),
               "c": (500, 200, (2, 3)), "d": (700, 200, (0, 1))}
    plan = MemoryPlan("test", 8, 7200, {t: 8 * o for t, (o, _, _) in tensors.items()},
                      {t: 8 * n for t, (_, n, _) in tensors.items()}, {t: lt for t, (_, _, lt) in tensors.items()})
    # 400 units: [500, 900) is free from step 4 (c ends at 3, d at 1); [100, 500) holds b to the end
    assert camera_window(plan, 6, 0, 800, 3200, 7200) == (4000, 4)
    # 200 units: [700, 900) is free from step 2
    assert camera_window(plan, 6, 0, 800, 1600, 7200) == (5600, 2)
    # 600 units fit only over b (in use at the last step), or past the arena
    assert camera_window(plan, 6, 0, 800, 4800, 7200) is None
    # a larger arena: past the plan's end, free from step 0
    assert camera_window(plan, 6, 0, 800, 4800, 12000) == (7200, 0)
    # a buffer without a lifetime is live to the end: d's place is taken, a's is free from step 3
    plan.offsets["reload"], plan.sizes["reload"] = 5600, 1600
    assert camera_window(plan, 6, 0, 800, 1600, 7200) == (800, 3)
