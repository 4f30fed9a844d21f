"""emit: the generated C of a (tiny, random) DDND network equals the oracle bit for bit on real
frames on the host, under ASan/UBSan and on rv32 under qemu, and when each layer is split over
3 or 8 sequential "cores"; the hot ops take the fast kernels; emitting is deterministic."""

from __future__ import annotations

import re

import numpy as np
import pytest

from ddnd_deploy.emit import build
from ddnd_deploy.emit.check import compare_with_oracle
from ddnd_deploy.emit.writer import build_program, emit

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
                     "main.c", "Makefile", "ddnd_port_gap8.c", "host/Makefile", "host/host_main.c"):
        assert (emitted / expected).is_file(), expected


def test_inference_path_has_no_float_and_no_malloc(emitted):
    for name in ("ddnd_network.c", "ddnd_kernels.c", "ddnd_kernels_fast.h", "ddnd_dot.h", "ddnd_control.c",
                 "ddnd_app.c", "ddnd_weights.h"):
        text = re.sub(r"/\*.*?\*/", "", (emitted / name).read_text(), flags=re.S)
        assert not re.search(r"\b(float|double|malloc|free)\b", text), name


def test_weights_are_static_const_with_comments(emitted, tiny):
    text = (emitted / "ddnd_weights.h").read_text()
    n_conv = sum(1 for n in tiny[1].nodes if "weight" in n.params)
    in_l2 = re.findall(r"static const int8_t n\d{3}_weight\[\d+\] DDND_L2", text)
    # the rest live in the L3 image, each at the address its layer reads it from
    image = (emitted / "ddnd_l3.bin").read_bytes()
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
            if re.search(r"ddnd_(?:conv2d|dwconv2d|matmul)_s8_y(?:8|16)\(", body)]
    assert len(hot) > 10 and fast == hot
    hot = [graph.nodes[i] for i in hot]
    assert sum(n.macs for n in hot) > 0.9 * graph.macs
    assert "ddnd_conv2d(" not in text


@pytest.mark.parametrize("n_cores", [3, 8])
def test_split_over_cores_is_bit_exact(emitted, tiny, tmp_path, n_cores):
    """-DDDND_SIM_CORES=n runs each layer as n slices one after another: same output."""
    from ddnd_deploy.emit.check import HARNESS_SOURCES, write_pgm
    from ddnd_deploy.quant.intgraph import DTYPES
    from ddnd_deploy.quant.oracle import run_oracle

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


def test_host_harness_sends_the_flying_laws_setpoint(tiny, tmp_path):
    """Emitted with the flying law, the harness's setpoint (yaw rate, forward speed) is the Python
    law's on the oracle's disparity, step after step (the low-pass and commit state carried)."""
    from ddnd_deploy.control.arbitration import ControlConfig, steer_from_quantized
    from ddnd_deploy.control.law import command_sequence
    from ddnd_deploy.emit.check import run_emitted
    from ddnd_deploy.quant.oracle import run_oracle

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
