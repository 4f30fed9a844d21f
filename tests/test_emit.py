"""emit: the generated C of a (tiny, random) DDND network equals the oracle bit for bit on real
frames on the host, under ASan/UBSan and on rv32 under qemu, and when each layer is split over
3 or 8 sequential "cores", in the default gap8 rounding and (host, rv32) in the ort rounding;
the hot ops take the fast kernels; emitting is deterministic."""

from __future__ import annotations

import re

import numpy as np
import pytest

from ddnd_deploy.emit import build
from ddnd_deploy.emit.check import compare_with_oracle
from ddnd_deploy.emit.writer import emit
from ddnd_deploy.plan.program import build_program

pytestmark = pytest.mark.slow  # emits a student and builds its C

H, W = 32, 48


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, oakd_dir):
    """(QDQ path, IntGraph, 2 real frames) of a seeded random DDND student at 32 x 48."""
    from ddnd_deploy.quant.lower import lower_qdq
    from tests.conftest import tiny_student

    _, qdq, frames = tiny_student(tmp_path_factory.mktemp("emit_model"), oakd_dir, H, W, n_frames=6)
    return qdq, lower_qdq(qdq), [np.squeeze(f) for f in frames[4:6]]


@pytest.fixture(scope="module")
def emitted(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("emit") / "gap8"
    emit(tiny[1], out)
    return out


def test_emit_is_deterministic(tiny, emitted, tmp_path):
    again = tmp_path / "again"
    emit(tiny[1], again)
    names = sorted(p.relative_to(emitted) for p in emitted.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for n in names:
        assert (emitted / n).read_bytes() == (again / n).read_bytes(), n
    for expected in ("ddnd_network.c", "ddnd_network.h", "ddnd_weights.h", "ddnd_control_params.h",
                     "main.c", "Makefile", "ddnd_port_gap8.c", "host/Makefile", "host/host_main.c",
                     "crazyflie/Makefile", "crazyflie/src/ddnd_cf_app.c", "crazyflie/src/ddnd_link.c"):
        assert (emitted / expected).is_file(), expected


def test_inference_path_has_no_float_and_no_malloc(emitted):
    for name in ("ddnd_network.c", "ddnd_kernels.c", "ddnd_kernels_fast.h", "ddnd_dot.h", "ddnd_control.c",
                 "ddnd_app.c", "ddnd_weights.h"):
        text = re.sub(r"/\*.*?\*/", "", (emitted / name).read_text(), flags=re.S)
        assert not re.search(r"\b(float|double|malloc|free)\b", text), name
    # the ort form's float32 LayerNorm: compiled only when DDND_ROUNDING_ORT is 1
    text = re.sub(r"/\*.*?\*/", "", (emitted / "ddnd_kernels_f32.c").read_text(), flags=re.S)
    assert "#define DDND_ROUNDING_ORT 0" in (emitted / "ddnd_rounding.h").read_text()
    outside = re.sub(r"#if DDND_ROUNDING_ORT\n.*?\n#else\n", "", text, flags=re.S)
    assert "ddnd_layernorm_f32" in text and not re.search(r"\b(float|double|malloc|free)\b", outside)


def test_weights_are_static_const_with_comments(emitted, tiny):
    text = (emitted / "ddnd_weights.h").read_text()
    n_conv = sum(1 for n in tiny[1].nodes if "weight" in n.params)
    in_l2 = re.findall(r"static const int8_t n\d{3}_weight\[\d+\] DDND_L2", text)
    # the rest live in the L3 image, each at the address its layer reads it from
    from ddnd_deploy.emit.flash_image import unpack

    image = unpack((emitted / "ddnd_l3.bin").read_bytes())["payload"]
    in_l3 = [p for tl in build_program(tiny[1]).layers for p in tl.params
             if p.where == "L3" and p.key == "weight"]
    assert in_l3 and len(in_l2) + len(in_l3) == n_conv
    for p in in_l3:
        assert image[p.l3_addr:p.l3_addr + p.nbytes] == p.array.tobytes()
    assert "output scale" in text


@pytest.mark.parametrize("target", ["host", "asan", "rv32"])
def test_c_equals_oracle(emitted, tiny, target):
    if target == "rv32" and build.rv32_missing():
        pytest.skip(f"rv32 toolchain missing: {build.rv32_missing()}")
    entry = compare_with_oracle(emitted, tiny[1], tiny[2], target, count_instructions=target == "rv32")
    assert entry["bit_exact"], entry["mismatched_elements"]
    if target == "rv32":
        print({k: entry[k] for k in ("text_bytes", "data_bytes", "bss_bytes", "instructions_per_frame")})
        assert entry["text_bytes"] > tiny[1].param_bytes      # the weights are in the image
        assert entry["instructions_per_frame"] > tiny[1].macs  # at least one per MAC


def test_host_harness_prints_the_steering(emitted, tiny):
    from ddnd_deploy.emit.check import run_emitted

    res = run_emitted(emitted, tiny[1], tiny[2][:1], "host")
    assert re.search(r"yaw_rate_deg_s -?\d+\.\d{4}", res["stdout"])
    # the forward-speed setpoint beside it: the paper's law (the default) flies at the cruise speed
    assert re.search(r"forward_speed_m_s 0\.3000", res["stdout"])


def test_cli_emit_and_bad_input(cli_run, tiny, tmp_path):
    out = tmp_path / "cli"
    res = cli_run("emit", tiny[0], "-o", out, "--json")
    assert res.exit_code == 0, res.output
    assert (out / "ddnd_network.c").is_file()
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file")
    res = cli_run("emit", bad, "-o", tmp_path / "nothing")
    assert res.exit_code != 0 and res.stderr.strip().startswith("error:")
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "nothing").exists()


def test_hot_ops_take_the_fast_kernels(emitted, tiny):
    """Every int8-in, int8/int16-out conv2d (groups 1), pointwise, dwconv2d and weight matmul
    is a fast call, and they carry most of the MACs."""
    graph = tiny[1]
    t = graph.tensors
    text = (emitted / "ddnd_network.c").read_text()

    def eligible(n):
        if t[n.inputs[0]].dtype != "int8" or t[n.outputs[0]].dtype not in ("int8", "int16"):
            return False
        return (n.op in ("pointwise", "dwconv2d") or (n.op == "conv2d" and n.attrs["groups"] == 1)
                or (n.op == "matmul" and "weight" in n.params))

    hot = [i for i, n in enumerate(graph.nodes) if eligible(n)]
    # each layer's compute function (one call per distinct tile geometry) takes a fast kernel
    bodies = {int(m[1]): m[2] for m in re.finditer(r"static void L(\d{3})_compute(.*?)\n}\n", text, re.S)}
    fast = [i for i, body in bodies.items()
            if re.search(r"ddnd_(?:conv2d|dwconv2d|matmul)_s8_y(?:8|16)_run\(", body)]
    assert len(hot) > 10 and fast == hot
    hot = [graph.nodes[i] for i in hot]
    assert sum(n.macs for n in hot) > 0.9 * graph.macs
    assert "ddnd_conv2d_run(" not in text


@pytest.mark.parametrize("n_cores", [3, 8])
def test_split_over_cores_is_bit_exact(emitted, tiny, tmp_path, n_cores):
    """-DDDND_SIM_CORES=n runs each layer as n slices one after another: same output."""
    from ddnd_deploy.emit.check import HARNESS_SOURCES, write_pgm
    from ddnd_deploy.intops.intgraph import DTYPES
    from ddnd_deploy.intops.oracle import run_oracle

    graph, frame = tiny[1], tiny[2][0]
    exe = build.build_host(emitted, tmp_path / "split", HARNESS_SOURCES + ["ddnd_port_host.c"],
                           defines=[f"DDND_SIM_CORES={n_cores}"])
    write_pgm(tmp_path / "f.pgm", frame)
    res = build.run(exe, [tmp_path, tmp_path / "f.pgm"])
    assert res.returncode == 0, res.stdout + res.stderr
    env = run_oracle(graph, frame)
    for i, name in enumerate(graph.outputs):
        got = np.fromfile(tmp_path / f"frame0_out{i}.raw", dtype=DTYPES[graph.tensors[name].dtype])
        assert np.array_equal(got.reshape(env[name].shape), env[name]), name


def test_a_weights_header_symbol_names_one_array():
    from ddnd_deploy.emit.writer import Constants
    from ddnd_deploy.errors import DDNDError

    consts = Constants()
    a = np.array([1, 2, 3], np.int8)
    assert consts.add("n000_dims_0", a, "int8") == "n000_dims_0"
    assert consts.add("n000_dims_0", a.copy(), "int8") == "n000_dims_0" and len(consts) == 1
    for other, dtype in ((np.array([1, 2, 4], np.int8), "int8"), (a, "uint8"), (a.reshape(3, 1), "int8")):
        with pytest.raises(DDNDError, match="'n000_dims_0' is given two different contents"):
            consts.add("n000_dims_0", other, dtype)
    with pytest.raises(DDNDError, match="two different contents"):   # the tile constants' way in
        consts["n000_dims_0"] = (np.zeros(3, np.int8), "int8")
    assert np.array_equal(consts["n000_dims_0"][0], a)


GAP8_FORMS = ("add", "layernorm", "softmax", "l2norm")   # (upsample2x is checked above)
TYPED_OPS = ("lut", "add", "mul", "avgpool", "layernorm", "softmax", "l2norm", "concat", "pad_reflect",
             "transpose")


def test_every_layer_runs_on_every_core_through_its_typed_kernel(emitted, tiny):
    """No compute function leaves the work to core 0: every kernel call goes through its
    generated wrapper with the tile and (core, n_cores) (upsample splits its tile's plane rows by
    ddnd_share); the int8 nodes of the hot generic ops call their typed entry point, which has
    no element-type arguments, and every kernel's struct carries the spec's values."""
    from ddnd_deploy.intops.registry import spec_of

    graph = tiny[1]
    text = (emitted / "ddnd_network.c").read_text()
    bodies = {int(m[1]): m[2] for m in re.finditer(r"static void L(\d{3})_compute(.*?)\n}\n", text, re.S)}
    typed = 0
    for i, node in enumerate(graph.nodes):
        calls = re.findall(r"\b(ddnd_[a-z0-9_]+)\(([^;]*)\);", bodies.get(i, ""))
        if not calls:       # a reshape that aliases its input, a concat in place: no work at all
            assert node.op in ("reshape", "concat"), node.name
            continue
        assert "core == 0" not in bodies[i], node.name
        if node.op == "upsample2x":
            assert [n for n, _ in calls] in (["ddnd_share", "ddnd_upsample2x_rows"],
                                             ["ddnd_share", "ddnd_upsample2x_gap8_rows"]), node.name
            assert calls[0][1].endswith("core, n_cores, &u, &e"), node.name
            continue
        names = set()
        for name, args in calls:
            assert name.endswith("_run") and re.fullmatch(rf"&(L{i:03d}_a\d+|a), t, core, n_cores", args), (node.name, name)
            if args.startswith("&a,"):      # a copy of the layer's struct with the tile's descriptors on the stack
                assert re.search(rf"{name[:-4]}_args_t a = L{i:03d}_a\d+;", bodies[i]), node.name
            names.add(name[:-4])
        kernels = {k.name for k in spec_of(node.op).kernels}
        assert names <= kernels, (node.name, names)
        if graph.rounding == "gap8" and node.op in GAP8_FORMS:     # their own gap8 kernels
            assert all(name.endswith("_gap8") for name in names), node.name
            continue
        int8 = all(graph.tensors[n].dtype == "int8" for n in [*node.inputs, *node.outputs])
        if node.op in TYPED_OPS and int8:
            assert all(name.endswith(("_s8_y8", "_b8")) for name in names), (node.name, names)
            typed += 1
    assert typed > 20       # (tables after convolutions are fused; add and the row-wise ops take gap8 kernels)


def test_concat_copies_exactly_the_identity_inputs(tiny):
    """An input is copied when the oracle's concat maps every value of its type to itself: the
    lowering puts every 8-bit input of the tiny network on the output's scale; another zero
    point, another scale or another type is requantized."""
    from ddnd_deploy.intops.layouts import concat_copies
    from ddnd_deploy.intops.fixedpoint import quantize_multiplier_array
    from ddnd_deploy.intops.intgraph import TensorInfo

    graph = tiny[1]
    concats = [n for n in graph.nodes if n.op == "concat"]
    assert concats
    for n in concats:
        ins = [graph.tensors[i] for i in n.inputs]
        assert concat_copies(ins, n.params["multiplier"], n.params["shift"],
                             graph.tensors[n.outputs[0]]) == [1] * len(ins), n.name
    y = TensorInfo("y", (4,), "int8", 0.02, 3)
    xs = [TensorInfo("a", (4,), "int8", 0.02, 3), TensorInfo("b", (4,), "int8", 0.02, 4),
          TensorInfo("c", (4,), "int8", 0.0201, 3), TensorInfo("d", (4,), "int16", 0.02, 3)]
    m, s = quantize_multiplier_array([x.scale / y.scale for x in xs])
    assert concat_copies(xs, m, s, y) == [1, 0, 0, 0]


@pytest.fixture(scope="module")
def emitted_ort(tiny, tmp_path_factory):
    """The same QDQ lowered with the ort rounding (ONNX Runtime's float32 arithmetic) and emitted."""
    from ddnd_deploy.quant.lower import lower_qdq

    graph = lower_qdq(tiny[0], rounding="ort")
    out = tmp_path_factory.mktemp("emit_ort") / "gap8"
    emit(graph, out)
    return out, graph


def test_rounding_header_and_kernels_follow_the_graph(emitted, emitted_ort, tiny):
    """ddnd_rounding.h fixes DDND_ROUNDING_ORT; gap8 networks call the *_gap8 kernels and none of
    the float32-emulating ones, ort networks the reverse (their DQ -> LayerNorm -> Q: the float32
    ddnd_layernorm_f32)."""
    gap8_h = (emitted / "ddnd_rounding.h").read_text()
    ort_h = (emitted_ort[0] / "ddnd_rounding.h").read_text()
    assert "#define DDND_ROUNDING_ORT 0" in gap8_h and "#define DDND_ROUNDING_ORT 1" in ort_h
    assert '#include "ddnd_rounding.h"' in (emitted / "ddnd_network.h").read_text()
    net, net_ort = (emitted / "ddnd_network.c").read_text(), (emitted_ort[0] / "ddnd_network.c").read_text()
    ops = tiny[1].op_counts()
    assert ops.get("add") and ops.get("upsample2x") and ops.get("layernorm")
    for k in ("ddnd_add_table_gap8_run(", "ddnd_upsample2x_gap8_rows(", "ddnd_layernorm_gap8_run(",
              "ddnd_l2norm_gap8_run(", "ddnd_softmax_gap8_run("):
        assert k in net and k not in net_ort, k
    for k in (r"ddnd_add(_s8_y8)?_run\(", r"ddnd_upsample2x_rows\(", r"ddnd_layernorm_f32_run\("):
        assert re.search(k, net_ort) and not re.search(k, net), k


def test_conflicting_rounding_macro_is_refused(emitted, tmp_path):
    """A gap8 network built with -DDDND_ROUNDING_ORT=1 stops at compile time (one mode per build)."""
    from ddnd_deploy.emit.check import HARNESS_SOURCES
    from ddnd_deploy.errors import DDNDError

    with pytest.raises(DDNDError, match="rounding"):
        build.build_host(emitted, tmp_path / "mixed", HARNESS_SOURCES + ["ddnd_port_host.c"],
                         defines=["DDND_ROUNDING_ORT=1"])


@pytest.mark.parametrize("target", ["host", "rv32"])
def test_c_equals_oracle_in_the_ort_rounding(emitted_ort, tiny, target):
    if target == "rv32" and build.rv32_missing():
        pytest.skip(f"rv32 toolchain missing: {build.rv32_missing()}")
    out, graph = emitted_ort
    entry = compare_with_oracle(out, graph, tiny[2], target, count_instructions=target == "rv32")
    assert entry["bit_exact"], entry["mismatched_elements"]
    if target == "rv32":
        print("ort", {k: entry[k] for k in ("text_bytes", "instructions_per_frame")})


def test_host_harness_sends_the_flying_laws_setpoint(tiny, tmp_path):
    """Emitted with the flying law, the harness's setpoint (yaw rate, forward speed) is the Python
    law's on the oracle's disparity, step after step (the low-pass and commit state carried)."""
    from ddnd_deploy.control.arbitration import ControlConfig, steer_from_quantized
    from ddnd_deploy.control.law import command_sequence
    from ddnd_deploy.emit.check import run_emitted
    from ddnd_deploy.intops.oracle import run_oracle

    cfg = ControlConfig(hfov_deg=80.0, c_avoid=1.0, lambda_avoid=5.0, speed_law=True, tie_break=True, lowpass=True,
                        commit=True, stop_depth=0.2, slow_depth=200.0, tie_depth=3.0, release_depth=0.3,
                        cruise_speed=0.45)
    out = tmp_path / "gap8"
    emit(tiny[1], out, cfg=cfg)
    frames = [tiny[2][0], tiny[2][1], tiny[2][0]]
    res = run_emitted(out, tiny[1], frames, "host")
    yaw = [float(v) for v in re.findall(r"^yaw_rate_deg_s (-?\d+\.\d+)$", res["stdout"], re.M)]
    speed = [float(v) for v in re.findall(r"^forward_speed_m_s (-?\d+\.\d+)$", res["stdout"], re.M)]
    t = tiny[1].tensors[tiny[1].outputs[0]]
    omaps = [steer_from_quantized(run_oracle(tiny[1], f)[tiny[1].outputs[0]].reshape(t.shape[-2:]), t.scale,
                                  t.zero_point, cfg)[0] for f in frames]
    ref = command_sequence(omaps, W, cfg)
    assert len(yaw) == len(speed) == len(frames)
    # the C control's stated tolerance (tests/test_control.py): 2e-4 rad/s per unit of lambda_avoid
    assert np.allclose(yaw, [np.degrees(r.phi_dot) for r in ref], atol=np.degrees(2e-4 * cfg.lambda_avoid))
    assert np.allclose(speed, [0.45 * r.speed for r in ref], atol=2e-4)
    assert all(0.0 < r.speed < 1.0 for r in ref)   # the speed law at work, not a constant


def test_cli_emit_flying_law_writes_simulates_law(cli_run, tiny, tmp_path):
    from ddnd_deploy.control.fixedpoint import OPTION_BITS
    from ddnd_deploy.control.law import FLYING_LAW

    res = cli_run("emit", tiny[0], "-o", tmp_path / "fly", "--flying-law", "--cruise-speed", "0.5")
    assert res.exit_code == 0, res.output
    header = (tmp_path / "fly" / "ddnd_control_params.h").read_text()
    options = sum(bit for name, bit in OPTION_BITS.items() if FLYING_LAW[name])
    assert f"options {options}:" in header and "#define DDND_CRUISE_SPEED_Q16 32768" in header
    assert f"lambda_avoid {FLYING_LAW['lambda_avoid']}" in header
    paper = (tmp_path / "paper").as_posix()
    assert cli_run("emit", tiny[0], "-o", paper).exit_code == 0
    assert "options 0:" in (tmp_path / "paper" / "ddnd_control_params.h").read_text()


def test_cli_emit_camera_picks_the_preprocessing(cli_run, tiny, tmp_path):
    """--camera bayer writes DDND_CAMERA_BAYER 1 (the default grey 0) and leaves the model id
    alone: the weight image is the same; an unknown camera is a usage error, nothing written."""
    from ddnd_deploy.emit.writer import emitted_camera

    for camera in ("grey", "bayer"):
        res = cli_run("emit", tiny[0], "-o", tmp_path / camera, "--camera", camera, "--no-link")
        assert res.exit_code == 0, res.output
        assert emitted_camera(tmp_path / camera) == camera
    ids = [(tmp_path / c / "ddnd_model_id.h").read_text() for c in ("grey", "bayer")]
    assert ids[0] == ids[1]
    res = cli_run("emit", tiny[0], "-o", tmp_path / "rgb", "--camera", "rgb", "--no-link")
    assert res.exit_code == 2 and not (tmp_path / "rgb").exists(), res.output


def test_emit_link_checks_the_real_l2_and_l1(monkeypatch, tiny, tmp_path):
    """The linked image's L2 and L1 decide: too little heap left beside it, or an L1 block that
    does not fit beside its static L1 and the stacks, is DoesNotFit (exit 3) naming the memory
    and the bytes over; a linker's region overflow likewise."""
    import dataclasses

    from ddnd_deploy.emit import link
    from ddnd_deploy.errors import DoesNotFit
    from ddnd_deploy.targets import elf as target_elf
    from ddnd_deploy.targets.profile import load_target

    gap8 = load_target("gap8")
    use = {"l2_static_bytes": 500_000, "l1_static_bytes": 2_000}
    monkeypatch.setattr(target_elf, "image_use", lambda elf, profile: dict(use))
    with pytest.raises(DoesNotFit, match=r"^L2: .* 8,000 bytes over"):
        link.check_linked("x.elf", dataclasses.replace(gap8, l2_reserved={"runtime_heap": 32_288}), 1000)
    with pytest.raises(DoesNotFit, match=r"^L1: .* 1,000 bytes over"):
        link.check_linked("x.elf", dataclasses.replace(gap8, l1_reserved={"cluster_stacks": 9_000}), 55_536)
    ok = link.check_linked("x.elf", gap8, 1000)
    assert ok["kind"] == "linked" and ok["l2_free_bytes"] == 524_288 - 500_000 - gap8.l2_reserved["runtime_heap"]
    assert ok["l2_used_bytes"] == 500_000 + gap8.l2_reserved["runtime_heap"] == 524_288 - ok["l2_free_bytes"]
    assert link.OVERFLOW.search("ld: region `L2' overflowed by 385864 bytes").groups() == ("L2", "385864")


def test_a_gvsoc_build_that_does_not_link_is_does_not_fit(tmp_path):
    """verify's GVSoC build whose image overflows a region says so as emit's link check does
    (DoesNotFit, exit 3, the memory and the bytes); another failure stays a failed run."""
    import subprocess

    from ddnd_deploy.errors import DoesNotFit
    from ddnd_deploy.verify import gvsoc

    log = "ld: address 0x1c083fe0 of ddnd section `.heapl2ram' is not within region `L2'\n" \
          "ld: region `L2' overflowed by 16352 bytes\ncollect2: error: ld returned 1 exit status\n"
    err = gvsoc._failed(subprocess.CompletedProcess(["make"], 2, "", log), tmp_path, "the GAP8 application")
    assert isinstance(err, DoesNotFit) and err.exit_code == 3
    assert str(err).startswith("L2: the linked GAP8 image overflows L2 by 16,352 bytes")
    err = gvsoc._failed(subprocess.CompletedProcess(["make"], 2, "ddnd_fault 3 step 1 detail 0\n", ""), tmp_path, "x")
    assert not isinstance(err, DoesNotFit) and "x failed on GVSoC (exit 2: ddnd_fault 3 step 1 detail 0" in str(err)


@pytest.mark.gvsoc
@pytest.mark.skipif(__import__("ddnd_deploy.emit.link", fromlist=["x"]).sdk_missing() is not None,
                    reason=str(__import__("ddnd_deploy.emit.link", fromlist=["x"]).sdk_missing()))
def test_cli_emit_links_the_gap8_image_where_the_sdk_is(cli_run, tiny, tmp_path):
    import json

    out = tmp_path / "linked"
    res = cli_run("emit", tiny[0], "-o", out, "--link", "--json")
    assert res.exit_code == 0, res.output
    memory = json.loads(res.stdout)["memory"]
    assert memory["kind"] == "linked" and memory["l2_free_bytes"] > 0 and memory["l1_free_bytes"] > 0
    assert 100_000 < memory["l2_static_bytes"] < 524_288
    assert "linked GAP8 image" in res.stderr
    # budget --elf of the same image gives emit's figure: static L2 + runtime heap, and the rest free
    elf = out / memory["elf"]
    assert memory["elf"] == "ddnd.elf" and not (out / "BUILD").exists()
    b = json.loads(cli_run("budget", tiny[0], "--elf", elf, "--json", "-o", tmp_path / "rep").stdout)
    assert b["l2"]["kind"] == "linked"
    assert (b["l2_used_bytes"], b["l2"]["free"]) == (memory["l2_used_bytes"], memory["l2_free_bytes"])
    assert b["l2"]["elf"]["l1_free_bytes"] == memory["l1_free_bytes"]
    assert f"L2 {memory['l2_used_bytes']:,} B used" in res.stderr


def test_emit_without_the_sdk_says_its_l2_check_is_the_estimate(monkeypatch, tiny, tmp_path):
    from ddnd_deploy.emit import writer

    monkeypatch.setattr(writer, "sdk_missing", lambda: "no GAP SDK (test)")
    memory = {}
    emit(tiny[1], tmp_path / "est", link=memory)
    assert memory["kind"] == "estimate" and memory["why"] == "no GAP SDK (test)"
    assert memory["l2_used_bytes"] + memory["l2_free_bytes"] == 524_288
    assert not (tmp_path / "est" / "BUILD").exists()


def test_budget_without_a_linked_image_gives_emits_estimate_labelled_so(tiny, cli_run, tmp_path, monkeypatch):
    import json

    from ddnd_deploy.emit import writer

    monkeypatch.setattr(writer, "sdk_missing", lambda: "no GAP SDK (test)")
    memory = {}
    emit(tiny[1], tmp_path / "est", link=memory)
    r = cli_run("budget", tiny[0], "--json", "-o", tmp_path / "rep")
    b = json.loads(r.stdout)
    assert b["l2"]["kind"] == "estimate"
    assert (b["l2_used_bytes"], b["l2"]["free"]) == (memory["l2_used_bytes"], memory["l2_free_bytes"])
    assert "used (estimate)" in (tmp_path / "rep" / f"budget-gap8-{b['input'][0]}x{b['input'][1]}.md").read_text()
