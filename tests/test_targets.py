"""Target profiles: shipped TOMLs load, every figure has a source, bad profiles fail clearly."""

import re

import pytest

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.targets import list_targets, load_target
from ddnd_deploy.targets.profile import TARGETS_DIR


def test_gap8_figures():
    p = load_target("gap8")
    assert (p.fc_hz, p.cluster_hz, p.cores) == (250e6, 175e6, 8)
    assert (p.l1_size, p.l2_size, p.l3_size, p.flash_size) == (65536, 524288, 8 << 20, 64 << 20)
    assert p.l2_reserved["camera_frame"] == 324 * 244
    assert p.l2_usable == 524288 - sum(p.l2_reserved.values())
    assert p.peak_mac_per_cycle == 32.0
    assert all(p.macs_per_cycle(k) <= p.peak_mac_per_cycle for k in ("conv", "pointwise", "depthwise", "matmul"))
    assert p.l3_bytes_per_cycle == pytest.approx(p.l3_l2_bytes_per_s / 175e6)


def test_other_chip_uses_the_same_format():
    assert {"gap8", "gap9"} <= set(list_targets())
    p = load_target("gap9")
    assert p.l2_usable > load_target("gap8").l2_usable


def test_every_figure_in_gap8_cites_a_source():
    number = re.compile(r"^\s*[a-z0-9_]+\s*=\s*[0-9]")
    for line in (TARGETS_DIR / "gap8.toml").read_text().splitlines():
        if number.match(line) and not line.strip().startswith("compute_scale"):
            assert re.search(r"#.*\[(DS|AIDECK|PULPNN|DORY|PAPER|EST|GVSOC|SDK)\]", line), line


def test_the_memory_map_is_the_profiles(tmp_path):
    """Where L2 and L1 start (GAP8.ld) comes from the profile; a profile without it cannot measure
    a linked image, and a negative address is refused."""
    from ddnd_deploy.errors import DDNDError
    from ddnd_deploy.targets.elf import image_use

    gap8 = load_target("gap8")
    assert (gap8.l2_base, gap8.l2_size, gap8.l1_base, gap8.l1_size) == (0x1C000000, 0x80000, 0x10000000, 0x10000)
    gap9 = load_target("gap9")
    assert gap9.l2_base is None
    with pytest.raises(DDNDError, match="no memory map"):
        image_use(str(tmp_path / "x.elf"), gap9)
    path = tmp_path / "bad.toml"
    path.write_text((TARGETS_DIR / "gap8.toml").read_text().replace("base = 0x1C00_0000", "base = -1"))
    with pytest.raises(DDNDError, match="memory.l2.base"):
        load_target(path)


def test_profile_by_path_and_compute_scale(tmp_path):
    text = (TARGETS_DIR / "gap8.toml").read_text().replace("compute_scale = 1.0", "compute_scale = 0.5")
    path = tmp_path / "mine.toml"
    path.write_text(text)
    p = load_target(path)
    base = load_target("gap8")
    assert p.macs_per_cycle("conv") == pytest.approx(base.macs_per_cycle("conv") * 0.5)
    assert p.elems_per_cycle("not-an-op") == pytest.approx(base.elems_per_cycle("not-an-op") * 0.5)


def test_bad_profiles(tmp_path):
    with pytest.raises(DDNDError, match="unknown target"):
        load_target("gap42")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n')
    with pytest.raises(DDNDError, match="lacks the entry"):
        load_target(bad)
    broken = tmp_path / "broken.toml"
    text, n = re.subn(r"(?m)^conv = [0-9.]+ ", "conv = -1.0 ", (TARGETS_DIR / "gap8.toml").read_text())
    assert n == 1
    broken.write_text(text)
    with pytest.raises(DDNDError, match="positive"):
        load_target(broken)


def test_products_of_two_activations_are_priced_by_macs_and_outputs():
    """An activation product's compute is its MACs at matmul_act's rate plus its outputs at the
    class's cycles per output; a profile without a matmul_act entry prices the products as
    matmul."""
    from dataclasses import replace

    from ddnd_deploy.budget.latency import compute_cycles
    from ddnd_deploy.intops.intgraph import IntGraph, IntNode, TensorInfo
    from ddnd_deploy.plan.layers import layers_from_intgraph

    t = {"a": TensorInfo("a", (1, 4, 8, 1280), "int8", 0.1, 0), "b": TensorInfo("b", (1, 4, 1280, 8), "int8", 0.1, 7),
         "y": TensorInfo("y", (1, 4, 8, 8), "int8", 0.5, 0)}
    node = IntNode("qk", "matmul", ["a", "b"], ["y"], {}, {"multiplier": [1 << 30], "shift": [-9]},
                   macs=4 * 8 * 8 * 1280)
    g = layers_from_intgraph(IntGraph([node], t, ["a", "b"], ["y"]))
    layer = g.layers[0]
    p = load_target("gap8")
    assert layer.kind == "matmul_act" and layer.macs == 4 * 8 * 8 * 1280
    want = layer.macs / p.mac_per_cycle["matmul_act"] + 256 * p.output_cycles["matmul_act"]
    assert compute_cycles(layer, g, p) == pytest.approx(want, abs=1)
    bare = replace(p, mac_per_cycle={k: v for k, v in p.mac_per_cycle.items() if k != "matmul_act"},
                   output_cycles={})
    assert compute_cycles(layer, g, bare) == pytest.approx(layer.macs / p.mac_per_cycle["matmul"], abs=1)
