"""Target profiles as data: load a TOML (shipped name or path) into a frozen ``TargetProfile``."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.fileio import read_input_text

TARGETS_DIR = Path(__file__).resolve().parent
KERNEL_CLASSES = ("conv", "pointwise", "depthwise", "matmul")
# MAC classes a profile may leave out, priced then as the class named here
KERNEL_FALLBACK = {"matmul_act": "matmul"}


@dataclass(frozen=True)
class TargetProfile:
    """One chip: clocks, memory levels with their reserved entries, bandwidths, throughputs.

    All throughputs are per cluster cycle on all cores together; ``compute_scale`` (from the
    profile's ``[calibration]``) multiplies every throughput.
    """

    name: str
    description: str
    fc_hz: float
    cluster_hz: float
    cores: int
    l1_size: int
    l1_reserved: dict[str, int]
    l2_size: int
    l2_reserved: dict[str, int]
    l3_size: int
    flash_size: int
    l2_l1_bytes_per_cycle: float
    l3_l2_bytes_per_s: float
    l3_latency_cycles: int
    peak_mac_per_cycle: float
    mac_per_cycle: dict[str, float]
    elements_per_cycle: dict[str, float]
    tile_cycles: int
    layer_cycles: int
    compute_scale: float = 1.0
    im2col_cost: dict[str, float] = field(default_factory=dict)   # budget/conv_cost.py
    output_cycles: dict[str, float] = field(default_factory=dict)  # a MAC class's cycles per output
    l1_base: int | None = None      # the memory map: where L1 and L2 start in the linked image
    l2_base: int | None = None      # (None: not given; a linked image cannot be measured)
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def l1_usable(self) -> int:
        """L1 bytes left for tiles after the reserved entries."""
        return self.l1_size - sum(self.l1_reserved.values())

    @property
    def l2_usable(self) -> int:
        """L2 bytes left for weights and activations after stacks, code, camera frame, runtime."""
        return self.l2_size - sum(self.l2_reserved.values())

    def macs_per_cycle(self, kernel: str) -> float:
        """Throughput of a MAC kernel class ('conv', 'pointwise', 'depthwise', 'matmul',
        'matmul_act'; one the profile leaves out is priced as its KERNEL_FALLBACK)."""
        if kernel not in self.mac_per_cycle and kernel in KERNEL_FALLBACK:
            kernel = KERNEL_FALLBACK[kernel]
        return self.mac_per_cycle[kernel] * self.compute_scale

    def cycles_per_output(self, kernel: str) -> float:
        """Cycles per output element a MAC kernel class takes beyond its MACs (0 unless the
        profile's [compute.output_cycles] names it)."""
        return self.output_cycles.get(kernel, 0.0) / self.compute_scale

    def elems_per_cycle(self, op: str) -> float:
        """Throughput of an elementwise / data-movement kernel, output elements per cycle."""
        return self.elements_per_cycle.get(op, self.elements_per_cycle["default"]) * self.compute_scale

    @property
    def l3_bytes_per_cycle(self) -> float:
        """L3->L2 bandwidth expressed per cluster cycle."""
        return self.l3_l2_bytes_per_s / self.cluster_hz

    def with_code_bytes(self, code_bytes: int) -> "TargetProfile":
        """The same profile with the L2 'code' reservation replaced by a measured size."""
        reserved = dict(self.l2_reserved)
        reserved["code"] = int(code_bytes)
        return replace(self, l2_reserved=reserved)

    def summary(self) -> dict:
        """Plain-data view for reports (deterministic key order)."""
        return {
            "name": self.name,
            "fc_hz": self.fc_hz,
            "cluster_hz": self.cluster_hz,
            "cores": self.cores,
            "l1_size": self.l1_size,
            "l1_usable": self.l1_usable,
            "l2_size": self.l2_size,
            "l2_reserved": dict(sorted(self.l2_reserved.items())),
            "l2_usable": self.l2_usable,
            "l3_size": self.l3_size,
            "flash_size": self.flash_size,
            "peak_mac_per_cycle": self.peak_mac_per_cycle,
            "compute_scale": self.compute_scale,
        }


def list_targets() -> list[str]:
    """Names of the shipped profiles."""
    return sorted(p.stem for p in TARGETS_DIR.glob("*.toml"))


def load_target(name_or_path: str | Path) -> TargetProfile:
    """Load a shipped profile by name ('gap8') or any TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = TARGETS_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise DDNDError(f"unknown target '{name_or_path}': choose one of {', '.join(list_targets())} or give a .toml path")
    if not path.is_file():
        raise DDNDError(f"target profile {path} not found: give a shipped name ({', '.join(list_targets())}) or a .toml path")
    try:
        data = tomllib.loads(read_input_text(path, "target profile", 1 << 20))
    except tomllib.TOMLDecodeError as exc:
        raise DDNDError(f"target profile {path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise DDNDError(f"target profile {path} is not UTF-8 text; give a TOML file") from None
    return profile_from_dict(data, source=str(path))


# The profile schema: dotted key -> (kind, low, required). kind "int" takes TOML integers only,
# "num" integers or floats, "str" strings; low is the smallest value allowed ("pos": > 0).
# Tables of named numbers ("table") take the kind and bound of their values after the colon.
MAX_CORES = 64
SCHEMA: dict[str, tuple[str, object, bool]] = {
    "name": ("str", None, True),
    "description": ("str", None, False),
    "clocks.fc_hz": ("num", "pos", True),
    "clocks.cluster_hz": ("num", "pos", True),
    "clocks.cores": ("int", 1, True),
    "memory.l1.size": ("int", 1, True),
    "memory.l1.base": ("int", 0, False),
    "memory.l1.reserved": ("table:int", 0, False),
    "memory.l2.size": ("int", 1, True),
    "memory.l2.base": ("int", 0, False),
    "memory.l2.reserved": ("table:int", 0, False),
    "memory.l3.size": ("int", 0, True),
    "memory.l3.flash_size": ("int", 0, False),
    "bandwidth.l2_l1_bytes_per_cycle": ("num", "pos", True),
    "bandwidth.l3_l2_bytes_per_s": ("num", "pos", True),
    "bandwidth.l3_latency_cycles": ("int", 0, False),
    "compute.peak_mac_per_cycle": ("num", "pos", True),
    "compute.mac_per_cycle": ("table:num", "pos", True),
    "compute.elements_per_cycle": ("table:num", "pos", True),
    "compute.im2col_cost": ("table:num", 0, False),
    "compute.output_cycles": ("table:num", 0, False),
    "overhead.tile_cycles": ("int", 1, True),
    "overhead.layer_cycles": ("int", 1, True),
    "calibration.compute_scale": ("num", "pos", False),
}


# Sense bounds (inclusive) of the numbers above: a throughput of 1e-300 per cycle or a clock of
# 1e300 Hz is a typo, and its cycle counts would not be finite. Keys not named keep SCHEMA's low.
RATE = (1e-4, 1e6)           # MACs or elements or bytes per cycle
BOUNDS: dict[str, tuple[float, float]] = {
    "clocks.fc_hz": (1e3, 1e12),
    "clocks.cluster_hz": (1e3, 1e12),
    "memory.l1.size": (1, 1 << 40),
    "memory.l1.reserved": (0, 1 << 40),
    "memory.l2.size": (1, 1 << 40),
    "memory.l2.reserved": (0, 1 << 40),
    "memory.l3.size": (0, 1 << 44),
    "memory.l3.flash_size": (0, 1 << 44),
    "bandwidth.l2_l1_bytes_per_cycle": RATE,
    "bandwidth.l3_l2_bytes_per_s": (1.0, 1e15),
    "bandwidth.l3_latency_cycles": (0, 1e9),
    "compute.peak_mac_per_cycle": RATE,
    "compute.mac_per_cycle": RATE,
    "compute.elements_per_cycle": RATE,
    "compute.im2col_cost": (0, 1e6),
    "compute.output_cycles": (0, 1e6),
    "overhead.tile_cycles": (1, 1e9),
    "overhead.layer_cycles": (1, 1e9),
    "calibration.compute_scale": (1e-4, 1e4),
}


def _lookup(data: dict, key: str):
    """The value at a dotted key, or KeyError naming the first missing table or entry."""
    node = data
    for i, part in enumerate(key.split(".")):
        if not isinstance(node, dict):
            raise DDNDError(f"'{'.'.join(key.split('.')[:i])}' must be a table")
        if part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def _check_value(where: str, key: str, value, kind: str, low) -> None:
    """Raise a DDNDError naming the key unless value has the kind and lies in range."""
    if kind == "str":
        if not isinstance(value, str):
            raise DDNDError(f"target profile {where}: '{key}' must be a string, not {type(value).__name__}")
        return
    is_int = isinstance(value, int) and not isinstance(value, bool)
    if kind == "int" and not is_int:
        raise DDNDError(f"target profile {where}: '{key}' must be an integer, not {value!r}")
    if kind == "num" and not (is_int or isinstance(value, float)):
        raise DDNDError(f"target profile {where}: '{key}' must be a number, not {value!r}")
    if not math.isfinite(value):
        raise DDNDError(f"target profile {where}: '{key}' = {value} is not a finite number")
    if low == "pos" and not value > 0:
        raise DDNDError(f"target profile {where}: '{key}' = {value} must be positive")
    if isinstance(low, int) and value < low:
        raise DDNDError(f"target profile {where}: '{key}' = {value} must be at least {low}")
    bounds = BOUNDS.get(key) or BOUNDS.get(key.rpartition(".")[0])
    if bounds is not None and not bounds[0] <= value <= bounds[1]:
        raise DDNDError(f"target profile {where}: '{key}' = {value:g} is out of range: it must lie in "
                        f"[{bounds[0]:g}, {bounds[1]:g}]")


def validate_profile(data: dict, where: str = "<dict>") -> None:
    """Check parsed TOML tables against SCHEMA (types, ranges, required entries), naming the
    first bad key in one DDNDError line."""
    if not isinstance(data, dict):
        raise DDNDError(f"target profile {where} is not a table of entries")
    for key, (kind, low, required) in SCHEMA.items():
        try:
            value = _lookup(data, key)
        except KeyError:
            if required:
                raise DDNDError(f"target profile {where} lacks the entry '{key}': copy targets/gap8.toml "
                                "and edit it") from None
            continue
        except DDNDError as exc:
            raise DDNDError(f"target profile {where}: {exc}") from None
        if kind.startswith("table:"):
            if not isinstance(value, dict):
                raise DDNDError(f"target profile {where}: '{key}' must be a table of numbers")
            for name, v in value.items():
                _check_value(where, f"{key}.{name}", v, kind[len("table:"):], low)
        else:
            _check_value(where, key, value, kind, low)
    cores = data["clocks"]["cores"]
    if cores > MAX_CORES:
        raise DDNDError(f"target profile {where}: 'clocks.cores' = {cores} must be at most {MAX_CORES}")
    macs, elems = data["compute"]["mac_per_cycle"], data["compute"]["elements_per_cycle"]
    missing = [k for k in KERNEL_CLASSES if k not in macs]
    if missing or "default" not in elems:
        raise DDNDError(f"target profile {where}: [compute.mac_per_cycle] needs {', '.join(KERNEL_CLASSES)} "
                        "and [compute.elements_per_cycle] needs 'default'")


def profile_from_dict(data: dict, source: str = "") -> TargetProfile:
    """Build a profile from the parsed TOML tables, validated against SCHEMA first."""
    validate_profile(data, source or "<dict>")
    mem, bw, comp, ovh = data["memory"], data["bandwidth"], data["compute"], data["overhead"]
    prof = TargetProfile(
        name=data["name"],
        description=str(data.get("description", "")),
        fc_hz=float(data["clocks"]["fc_hz"]),
        cluster_hz=float(data["clocks"]["cluster_hz"]),
        cores=int(data["clocks"]["cores"]),
        l1_size=int(mem["l1"]["size"]),
        l1_reserved={k: int(v) for k, v in mem["l1"].get("reserved", {}).items()},
        l2_size=int(mem["l2"]["size"]),
        l2_reserved={k: int(v) for k, v in mem["l2"].get("reserved", {}).items()},
        l3_size=int(mem["l3"]["size"]),
        flash_size=int(mem["l3"].get("flash_size", 0)),
        l2_l1_bytes_per_cycle=float(bw["l2_l1_bytes_per_cycle"]),
        l3_l2_bytes_per_s=float(bw["l3_l2_bytes_per_s"]),
        l3_latency_cycles=int(bw.get("l3_latency_cycles", 0)),
        peak_mac_per_cycle=float(comp["peak_mac_per_cycle"]),
        mac_per_cycle={k: float(v) for k, v in comp["mac_per_cycle"].items()},
        elements_per_cycle={k: float(v) for k, v in comp["elements_per_cycle"].items()},
        tile_cycles=int(ovh["tile_cycles"]),
        layer_cycles=int(ovh["layer_cycles"]),
        compute_scale=float(data.get("calibration", {}).get("compute_scale", 1.0)),
        im2col_cost={k: float(v) for k, v in comp.get("im2col_cost", {}).items()},
        output_cycles={k: float(v) for k, v in comp.get("output_cycles", {}).items()},
        l1_base=int(mem["l1"]["base"]) if "base" in mem["l1"] else None,
        l2_base=int(mem["l2"]["base"]) if "base" in mem["l2"] else None,
        source=source,
        raw=data,
    )
    if prof.l1_usable <= 0 or prof.l2_usable <= 0:
        raise DDNDError(f"target profile {source}: reserved entries exceed L1 or L2 size")
    return prof
