"""Drone and edge networks other than DDND through the whole chain: quantize, budget, emit, verify.

The six architectures (bench/networks.py, seeded random weights, one grey input channel):
PULP-Dronet v2 (exported at ONNX opset 9) and v3 at 200x200, MobileNetV1 0.25 at 128x128,
MobileNetV2 0.35 at 96x96, the MLPerf Tiny ResNet-8 at 32x32 and a FastDepth-style
encoder-decoder at 128x128. Each goes through quantize, budget, emit and verify with the host and
rv32 C bit-exact with the numpy oracle; on GVSoC (where the GAP SDK kit is set up) each runs one
frame of the GAP8 application, bit-exact, with its MACs, cycles, MAC/cycle and the budget's estimate.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import onnx
import pytest

from ddnd_deploy.emit.build import rv32_missing
from ddnd_deploy.emit.link import sdk_missing

torch = pytest.importorskip("torch")
from bench.networks import ARCHS, BY_NAME, export  # noqa: E402  (needs torch)

nn = torch.nn
NAMES = [a.name for a in ARCHS]
MAC_OPS = ("conv2d", "dwconv2d", "pointwise", "matmul")


def torch_macs(arch) -> int:
    """Multiply-accumulates of one frame of ``arch`` counted on the PyTorch model (every Conv2d
    and Linear): what the integer graph must count."""
    total = 0

    def hook(module, args, out):
        nonlocal total
        if isinstance(module, nn.Conv2d):
            kh, kw = module.kernel_size
            total += out.numel() * (module.in_channels // module.groups) * kh * kw
        else:
            total += out.numel() * module.in_features

    model = arch.model().eval()
    hooks = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, (nn.Conv2d, nn.Linear))]
    with torch.no_grad():
        model(torch.zeros(*arch.shape))
    for h in hooks:
        h.remove()
    return total


def _frames(folder, n, hh, ww, seed=0):
    folder.mkdir()
    rng = np.random.default_rng(seed)
    for i in range(n):
        cv2.imwrite(str(folder / f"f{i}.png"), rng.integers(0, 256, (hh, ww)).astype(np.uint8))
    return folder


def _chain(tmp_path, cli_run, monkeypatch, arch, gvsoc_frames=0) -> dict:
    """Export ``arch`` and take it through quantize (random calibration frames of its size, nearest
    rounding), budget, emit and verify with the host and rv32 C (and the GAP8 application on GVSoC
    on ``gvsoc_frames`` frames); the verify summary, with the budget as ``_budget``."""
    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(tmp_path / "cache"))
    path = export(arch, tmp_path / "net.onnx")
    assert onnx.load(path).opset_import[0].version == arch.opset
    frames = _frames(tmp_path / "frames", 4, *arch.shape[2:])
    res = cli_run("quantize", path, "--calib", frames, "--no-adaround", "--rounding", arch.rounding, "--json")
    assert res.exit_code == 0, res.output
    qdq = tmp_path / "net.int8.onnx"
    assert [o.name for o in onnx.load(qdq).graph.output] == list(arch.outputs)

    res = cli_run("budget", qdq, "-o", tmp_path / "reports", "--json")
    assert res.exit_code == 0, res.output
    budget = json.loads(res.stdout)
    assert budget["fits"] is True
    assert set(arch.ops) <= {layer["op"] for layer in budget["layers"]}

    summary = emit_and_verify(tmp_path, cli_run, path, qdq, frames, gvsoc_frames)
    assert summary["mode"] == "outputs" and summary["rounding"] == arch.rounding
    summary["_budget"] = budget
    return summary


def tiny_chain(tmp_path, cli_run, monkeypatch, model: onnx.ModelProto, frames_u8, gvsoc_frames: int) -> dict:
    """A tiny bench network through quantize (nearest weight rounding, the frames as PNGs), budget
    (it must fit) and emit_and_verify; the summary, the budget under ``_budget``."""
    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "net.onnx"
    path.write_bytes(model.SerializeToString())
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, f in enumerate(frames_u8):
        cv2.imwrite(str(frames / f"f{i}.png"), f)
    res = cli_run("quantize", path, "--calib", frames, "--no-adaround", "--json")
    assert res.exit_code == 0, res.output
    qdq = tmp_path / "net.int8.onnx"
    res = cli_run("budget", qdq, "-o", tmp_path / "reports", "--json")
    assert res.exit_code == 0, res.output
    budget = json.loads(res.stdout)
    assert budget["fits"] is True
    summary = emit_and_verify(tmp_path, cli_run, path, qdq, frames, gvsoc_frames)
    summary["_budget"] = budget
    return summary


def emit_and_verify(tmp_path, cli_run, path, qdq, frames, gvsoc_frames: int) -> dict:
    """Emit ``qdq`` and verify it against ``path`` on the 4 ``frames``: the host C bit-exact on all
    of them, rv32 (where the toolchain is) and GVSoC (``gvsoc_frames`` > 0) too; the summary."""
    c_dir = tmp_path / "c"
    res = cli_run("emit", qdq, "-o", c_dir, "--no-link")
    assert res.exit_code == 0, res.output
    res = cli_run("verify", path, qdq, "--frames", frames, "--c", c_dir, "--no-figures", "--no-peer",
                  "--rv32-frames", "1", "--gvsoc-frames", str(gvsoc_frames), "-o", tmp_path / "verify", "--json")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["passed"] is True
    ex = summary["executors"]
    assert ex["c_host"]["bit_exact"] is True and ex["c_host"]["frames"] == 4
    if rv32_missing() is None:
        assert ex["c_rv32"]["bit_exact"] is True
    if gvsoc_frames:
        assert ex["c_gvsoc"]["bit_exact"] is True and ex["c_gvsoc"]["frames"] == gvsoc_frames
    assert summary["oracle_vs_ort_within_1lsb"] >= 0.995
    return summary


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_network_through_the_chain(tmp_path, cli_run, monkeypatch, name):
    arch = BY_NAME[name]
    summary = _chain(tmp_path, cli_run, monkeypatch, arch)
    model = arch.model()
    expected = {"steering": [1], "collision": [1], "depth": list(arch.shape),
                "logits": [1, model.fc.out_features] if hasattr(model, "fc") else None}
    assert {o: summary["outputs"][o]["shape"] for o in arch.outputs} == {o: expected[o] for o in arch.outputs}
    # the integer graph's conv and matrix products are the PyTorch model's conv and linear layers
    assert sum(r["macs"] for r in summary["_budget"]["layers"] if r["op"] in MAC_OPS) == torch_macs(arch)
    if name.startswith("pulp_dronet"):
        q = onnx.load(tmp_path / "net.int8.onnx")
        assert {"MaxPool", "Flatten", "Gather", "Sigmoid"} <= {n.op_type for n in q.graph.node}
        # every ReLU6 after a conv reads it in float (fused into the conv as a clamp): no Q between them;
        # v2's ReLU6 after the last residual add reads the add's codes (a table)
        clips = [n for n in q.graph.node if n.op_type == "Clip"]
        tables = [n for n in clips if n.input[0].endswith("_dq")]
        assert len(clips) == 10 and len(tables) == (0 if name.endswith("v3") else 1)
        # the collision probability is a sigmoid of int8 logits: close to float
        assert summary["executors"]["oracle"]["outputs"]["collision"]["max_abs_error"] < 0.02


@pytest.mark.slow
@pytest.mark.gvsoc
@pytest.mark.skipif(sdk_missing() is not None, reason=f"the GAP8 application needs GVSoC: {sdk_missing()}")
@pytest.mark.parametrize("name", NAMES)
def test_network_on_gvsoc(tmp_path, cli_run, monkeypatch, name):
    arch = BY_NAME[name]
    summary = _chain(tmp_path, cli_run, monkeypatch, arch, gvsoc_frames=1)
    gv = summary["executors"]["c_gvsoc"]
    budget = summary["_budget"]
    conv_macs = sum(r["macs"] for r in budget["layers"] if r["op"] in MAC_OPS)
    assert conv_macs == torch_macs(arch)                     # every conv and linear layer, counted once
    assert gv["macs_per_frame"] == budget["macs"] >= conv_macs  # verify counts every integer op's
    if name == "pulp_dronet_v3":       # the published figure for PULP-Dronet v3 at 200x200: 41.1 M MACs
        assert 40.5e6 < conv_macs < 41.5e6
    assert gv["cycles_per_frame"] > 0 and gv["macs_per_cycle"] == round(gv["macs_per_frame"] / gv["cycles_per_frame"], 4)
    assert gv["estimated_cycles_per_frame"] > 0 and len(gv["layers"]) > 0
    assert all(r["estimated_cycles"] is not None for r in gv["layers"] if r["cycles"] > 0)
    print(f"{arch.title} {arch.shape[2]}x{arch.shape[3]} on GVSoC: {gv['cycles_per_frame']:,} cycles, "
          f"{gv['macs_per_cycle']:.3f} MAC/cycle; budget estimate {gv['estimated_cycles_per_frame']:,} cycles")


# ---- the networks table in docs/networks.md (bench/networks_table.py) ------------------------------
def test_the_docs_table_is_the_generators_of_every_architecture():
    """docs/networks.md holds the table between the generator's markers, in its columns and cell
    forms, one row per architecture of bench/networks.py in its order, with the registry's input,
    opset and rounding and the MACs the PyTorch model counts; the command that writes it is shown."""
    from bench import networks_table as nt
    from tests.conftest import REPO

    text = (REPO / "docs" / "networks.md").read_text(encoding="utf-8")
    table = nt.section(text)
    assert table is not None, f"docs/networks.md has no {nt.BEGIN} ... {nt.END} section"
    rows = nt.parse(table)
    assert [r[0] for r in rows] == [a.title for a in ARCHS]
    for r, a in zip(rows, ARCHS):
        assert r[1:4] == [f"{a.shape[2]}x{a.shape[3]}", str(a.opset), a.rounding]
        assert r[4] == f"{torch_macs(a):,}", a.name
    assert "python3 -m bench.networks_table --docs docs/networks.md" in text


def test_the_table_parses_what_it_writes_and_refuses_another_form():
    from bench import networks_table as nt

    row = {"title": "Net", "input": "8x8", "opset": 17, "rounding": "gap8", "macs": 1234567, "graph_macs": 1300000,
           "estimated_cycles": 1000, "gvsoc_cycles": 2500, "macs_per_cycle": 493.8268, "gvsoc_seconds": 3.25,
           "bit_exact": {"c_host": True, "c_rv32": False, "c_gvsoc": None}}
    out = nt.markdown([row])
    assert nt.parse(out) == [["Net", "8x8", "17", "gap8", "1,234,567", "1,000", "2,500", "493.827", "2.50",
                              "yes / NO / -", "3.2"]]
    assert nt.with_table(f"a\n{nt.BEGIN}\nold\n{nt.END}\nb\n", out) == f"a\n{nt.BEGIN}\n{out}{nt.END}\nb\n"
    with pytest.raises(ValueError, match="not of the table's form"):
        nt.parse(out.replace("1,234,567", "1.2M"))
    with pytest.raises(ValueError, match="header"):
        nt.parse(out.replace("MACs a frame (conv, linear)", "MACs"))
